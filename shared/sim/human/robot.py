"""The human egocentric source as a sim_env embodiment: a floating right hand and a moving head camera.

`HumanRobot` plugs into `shared.sim.robots` like the arms do, so the tasks, their scripted
experts (tool poses + gripper opening), the variation splits and the env are shared with the robots.

- The hand is kinematic: a mocap wrist body and five mocap fingertip bodies, placed every control
  step from the native action (wrist pose in the head-camera frame, fingertips in the wrist frame).
  Its geoms do not push anything. The thumb and index tips are the "pads" the tasks' grasp checks
  look at: they report contacts within 1 cm of an object but exert no force unless 6 cm deep (MuJoCo
  margin/gap).
- Grasping is a simple attachment: once the fingers are closed (closure >= 0.8) with the grasp point
  within 3.5 cm of a free object's centre, the object follows the wrist rigidly (its weight cancelled)
  until the fingers open (closure < 0.5); then it falls under physics.
- The head camera moves during the clip (`head.HeadMotion`: walk, bob, turn). As for the arms, a
  native action is expressed in the head-camera frame of the step that issues it; the head then moves
  on to the next step's pose.
- Two states. `state` (the env observation) is the true hand pose, with the absent left hand's block
  at 0 so that observations stay inside the gymnasium space. `pose_estimate` is what the recordings
  keep: the output of a simulated pose-recovery pipeline (`estimator.PoseEstimator`), noisy, NaN
  where missing (the left hand always), with a per-frame `pose_confidence`.
- Actions: the left-hand block is ignored (the expert writes 0 there; the env rejects NaN actions).
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import mujoco
import numpy as np
from numpy.typing import NDArray

from shared.core.canonical import FINGER_ORDER
from shared.core.embodiments import Embodiment, get_embodiment
from shared.core.geometry import make_pose, matrix_to_pose6, pose6_to_matrix, se3_inverse
from shared.sim.human.estimator import (
    EstimatorConfig,
    PoseEstimator,
    PoseQuality,
    active_config,
    draw_quality,
)
from shared.sim.human.hand import (
    CLOSED_TIPS,
    GRASP_POINT,
    OPEN_TIPS,
    PALM_HALF_SIZE,
    TIP_RADIUS,
    closure_of,
    fingertips,
)
from shared.sim.human.head import HeadMotion, head_pose

F64 = NDArray[np.float64]

HEAD_CAMERA = "head"
SIDE = "right"
HEAD_FOVY = 62.0
SKIN = (0.86, 0.68, 0.57, 1.0)

# The tasks' tool frame (+z approach, fingers close along y) -> the wrist frame (x fingers, z back of
# the hand): a half turn about y, and the tool point is the hand's grasp point.
_R_TOOL_WRIST = np.diag([-1.0, 1.0, -1.0])
T_TOOL_WRIST: F64 = make_pose(_R_TOOL_WRIST, -_R_TOOL_WRIST @ GRASP_POINT)
T_WRIST_TOOL: F64 = se3_inverse(T_TOOL_WRIST)

ATTACH_CLOSURE = 0.8
RELEASE_CLOSURE = 0.5
ATTACH_RADIUS = 0.035
CLOSURE_RATE = 0.34
"""Largest change of the hand closure per control step (a human hand closes in about 3 steps)."""
PAD_MARGIN, PAD_GAP = 0.01, 0.07
REST_TOOL_POS = (0.30, -0.12, 0.16)
# Knuckles in the wrist frame: each fingertip's capsule points back towards its knuckle.
_KNUCKLES = np.array([[0.0, 0.035, -0.012], [0.045, 0.026, 0.0], [0.048, 0.008, 0.0], [0.046, -0.01, 0.0]])
_KNUCKLES = np.vstack([_KNUCKLES, [0.040, -0.026, 0.0]])
_PHALANX = 0.035


@dataclass(frozen=True)
class HumanRobot:
    """Registry entry of the ``human`` embodiment (see `shared.sim.robots.RobotSpec`)."""

    name: str = "human"
    estimator: EstimatorConfig | None = None
    """Pose-recovery simulation; None = the process-wide `estimator.configure` setting."""
    control_dt: float = 0.1
    """Seconds per control step that time the head motion (`TandemEnv`'s default control period)."""

    @property
    def embodiment(self) -> Embodiment:
        return get_embodiment(self.name)

    @property
    def sides(self) -> tuple[str, ...]:
        return (SIDE,)

    @property
    def views(self) -> Mapping[str, str | None]:
        return MappingProxyType({"head": HEAD_CAMERA, "left": None, "right": None})

    def build(self, spec: mujoco.MjSpec) -> None:
        # The scene's fixed head camera becomes a camera on a moving (mocap) head.
        for cam in list(spec.cameras):
            if cam.name == HEAD_CAMERA:
                spec.delete(cam)
        head = spec.worldbody.add_body(name="human/head", mocap=True, pos=[-0.3, 0.0, 0.5])
        head.add_camera(name=HEAD_CAMERA, fovy=HEAD_FOVY)
        visual = {"contype": 0, "conaffinity": 0, "rgba": list(SKIN), "group": 1}
        wrist = spec.worldbody.add_body(name=f"{SIDE}/wrist", mocap=True, pos=[0.2, -0.1, 0.3])
        wrist.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=list(PALM_HALF_SIZE), pos=[0.03, 0.0, 0.0], **visual)
        wrist.add_geom(
            type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[-0.07, 0, 0, -0.015, 0, 0], size=[0.022, 0, 0], **visual
        )
        tcp_quat = _quat(T_WRIST_TOOL[:3, :3])
        wrist.add_site(name=f"{SIDE}/tcp", pos=list(GRASP_POINT), quat=list(tcp_quat), size=[0.005, 0, 0], group=4)
        for i, finger in enumerate(FINGER_ORDER):
            tip = spec.worldbody.add_body(name=f"{SIDE}/tip_{finger}", mocap=True, pos=[0.2, -0.1, 0.3])
            geom = {**visual}
            if i < 2:  # thumb and index: the "pads" of the tasks' grasp checks (contacts, no force)
                geom = {**visual, "contype": 2, "conaffinity": 1, "margin": PAD_MARGIN, "gap": PAD_GAP}
                geom["name"] = f"{SIDE}/pad_{'ab'[i]}"
            tip.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[TIP_RADIUS, 0, 0], **geom)
            tip.add_geom(
                type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[0, 0, 0, 0, 0, _PHALANX], size=[0.0075, 0, 0], **visual
            )

    def bind(self, model: mujoco.MjModel, data: mujoco.MjData) -> BoundHuman:
        return BoundHuman(self, model, data)

    def action_bounds(self) -> tuple[F64, F64]:
        hand_lo = np.concatenate([np.full(3, -2.0), np.full(3, -2 * np.pi), np.full(15, -0.2)])
        lo = np.tile(hand_lo, 2)
        return lo, -lo

    def state_bounds(self) -> tuple[F64, F64]:
        hand_lo = np.concatenate([np.full(3, -3.0), np.full(3, -3.2), np.full(15, -0.5)])
        lo = np.tile(hand_lo, 2)
        return lo, -lo


class BoundHuman:
    """The hand of one compiled scene: estimated state, kinematic execution, grasp attachment."""

    def __init__(self, robot: HumanRobot, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self.robot, self.model, self.data = robot, model, data
        self.emb = robot.embodiment
        self.block = self.emb.native_slices[f"{SIDE}.ee_pose"].start
        self._head = model.body("human/head").mocapid[0]
        self._wrist = model.body(f"{SIDE}/wrist").mocapid[0]
        self._tips = [model.body(f"{SIDE}/tip_{f}").mocapid[0] for f in FINGER_ORDER]
        self._cam_fov = np.tan(np.deg2rad(model.cam_fovy[model.camera(HEAD_CAMERA).id]) / 2)
        # Free bodies the hand can pick up: (body id, qpos address, dof address).
        self._free = [
            (int(model.jnt_bodyid[j]), int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j]))
            for j in range(model.njnt)
            if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE
        ]
        self.motion = HeadMotion()
        self.quality: PoseQuality = "good"
        self._estimator = PoseEstimator(EstimatorConfig(), "good", np.random.default_rng(0))
        self.t = 0
        self.wrist_world = np.eye(4)
        self.tips = OPEN_TIPS.copy()
        self._closure_cmd = 0.0
        self._attached: tuple[int, int, int, F64] | None = None
        self._estimate: tuple[int, F64, float] | None = None
        self._cam: tuple[int, F64, F64] | None = None

    # -------------------------------------------------------------------------------------- episode

    def reset(self, joint_offsets: tuple[float, ...]) -> None:
        # The hand has no joints; its per-episode randomness (head motion, pose quality, estimator
        # noise) is seeded from the episode's drawn offsets, which are a function of the episode seed.
        rng = np.random.default_rng(zlib.crc32(np.asarray(joint_offsets, dtype=np.float64).tobytes()))
        self.motion = HeadMotion.sample(rng)
        config = self.robot.estimator or active_config()
        self.quality = draw_quality(config, rng)
        self._estimator = PoseEstimator(config, self.quality, rng)
        self.t = 0
        self._closure_cmd = 0.0
        self._attached = None
        self._estimate = None
        self._cam = None
        self._place_head()
        tool = make_pose(np.diag([-1.0, 1.0, -1.0]), REST_TOOL_POS)  # top-down, fingers forward
        self._place_hand(tool @ T_TOOL_WRIST, OPEN_TIPS)

    def cam_world(self) -> F64:
        """(4, 4) head camera pose now (computed once per step)."""
        if self._cam is None or self._cam[0] != self.t:
            T = head_pose(self.motion, self.t * self.robot.control_dt)
            self._cam = (self.t, T, se3_inverse(T))
        return self._cam[1]

    def _cam_inv(self) -> F64:
        self.cam_world()
        assert self._cam is not None
        return self._cam[2]

    def _place_head(self) -> None:
        T = self.cam_world()
        self.data.mocap_pos[self._head] = T[:3, 3]
        self.data.mocap_quat[self._head] = _quat(T[:3, :3])

    def _place_hand(self, wrist_world: F64, tips: F64) -> None:
        self.wrist_world, self.tips = wrist_world, tips
        self.data.mocap_pos[self._wrist] = wrist_world[:3, 3]
        self.data.mocap_quat[self._wrist] = _quat(wrist_world[:3, :3])
        R, p = wrist_world[:3, :3], wrist_world[:3, 3]
        for mocap, tip, knuckle in zip(self._tips, tips, _KNUCKLES, strict=True):
            self.data.mocap_pos[mocap] = p + R @ tip
            self.data.mocap_quat[mocap] = _quat(_z_towards(R @ (knuckle - tip)))

    # -------------------------------------------------------------------------------------- state

    def true_state(self) -> F64:
        """(42,) true hand pose now: wrist in the current head-camera frame, tips in the wrist frame; the
        left-hand block is 0 (there is no left hand)."""
        out = np.zeros(self.emb.native_dim)
        wrist_cam = self._cam_inv() @ self.wrist_world
        out[self.block : self.block + 6] = matrix_to_pose6(wrist_cam)
        out[self.block + 6 : self.block + 21] = self.tips.ravel()
        return out

    def visible(self) -> bool:
        """Is the wrist inside the head camera's image (and in front of it)?"""
        p = (self._cam_inv() @ np.append(self.wrist_world[:3, 3], 1.0))[:3]
        depth = -p[2]
        return bool(depth > 0.05 and max(abs(p[0]), abs(p[1])) / depth <= self._cam_fov)

    def _estimated(self) -> tuple[F64, float]:
        if self._estimate is None or self._estimate[0] != self.t:
            wrist_cam = self._cam_inv() @ self.wrist_world
            hand, conf = self._estimator.estimate(wrist_cam, self.tips, self.visible())
            out = np.full(self.emb.native_dim, np.nan)
            out[self.block : self.block + 21] = hand
            self._estimate = (self.t, out, conf)
        return self._estimate[1].copy(), self._estimate[2]

    def state(self) -> F64:
        return self.true_state()

    def pose_estimate(self) -> F64:
        """(42,) the *estimated* hand pose now (what pose recovery would give from the video); NaN where
        not measured (the left hand, and every frame of a clip whose pose is missing)."""
        return self._estimated()[0]

    def pose_confidence(self) -> float:
        return self._estimated()[1]

    def ee_world(self) -> dict[str, F64]:
        """The hand's tool frame (grasp point; the frame the tasks' experts command) in the world."""
        return {SIDE: self.wrist_world @ T_WRIST_TOOL}

    # -------------------------------------------------------------------------------------- control

    def apply(self, action: F64) -> F64:
        """Place the hand from the native action (wrist in the current head-camera frame), carry an
        attached object, then move the head on to the next step's pose."""
        executed = np.array(action, dtype=np.float64)
        hand = executed[self.block : self.block + 21]
        wrist_world = self.cam_world() @ pose6_to_matrix(hand[:6])
        self._place_hand(wrist_world, hand[6:].reshape(5, 3))
        self._grasp(closure_of(self.tips))
        self.t += 1
        self._place_head()
        return executed

    def _grasp(self, closure: float) -> None:
        d, m = self.data, self.model
        if self._attached is not None and closure < RELEASE_CLOSURE:
            d.xfrc_applied[self._attached[0]] = 0.0
            self._attached = None
        if self._attached is None and closure >= ATTACH_CLOSURE:
            point = self.wrist_world[:3, :3] @ GRASP_POINT + self.wrist_world[:3, 3]
            near = [(np.linalg.norm(d.xpos[b] - point), b, q, v) for b, q, v in self._free]
            near = [n for n in near if n[0] <= ATTACH_RADIUS]
            if near:
                _, body, qadr, vadr = min(near)
                obj = make_pose(d.xmat[body].reshape(3, 3), d.xpos[body])
                self._attached = (body, qadr, vadr, se3_inverse(self.wrist_world) @ obj)
        if self._attached is not None:
            body, qadr, vadr, rel = self._attached
            obj = self.wrist_world @ rel
            d.qpos[qadr : qadr + 3] = obj[:3, 3]
            d.qpos[qadr + 3 : qadr + 7] = _quat(obj[:3, :3])
            d.qvel[vadr : vadr + 6] = 0.0
            # Cancel the object's weight while it is held, so it does not sag between control steps.
            d.xfrc_applied[body, :3] = -m.body_subtreemass[body] * m.opt.gravity

    @property
    def holding(self) -> str | None:
        return None if self._attached is None else self.model.body(self._attached[0]).name

    def action_from_targets(self, targets: Mapping[str, tuple[F64, float]]) -> F64:
        """Tool pose (world) and gripper opening -> native action: wrist pose in the current head-camera
        frame, fingertips of a closure that follows the command at `CLOSURE_RATE` per step."""
        tool, opening = targets[SIDE]
        goal = 1.0 - float(np.clip(opening, 0.0, 1.0))
        self._closure_cmd += float(np.clip(goal - self._closure_cmd, -CLOSURE_RATE, CLOSURE_RATE))
        out = np.zeros(self.emb.native_dim)
        wrist_cam = self._cam_inv() @ np.asarray(tool) @ T_TOOL_WRIST
        out[self.block : self.block + 6] = matrix_to_pose6(wrist_cam)
        out[self.block + 6 : self.block + 21] = fingertips(self._closure_cmd).ravel()
        return out


def _quat(R: F64) -> F64:
    """wxyz of one rotation matrix (MuJoCo's C routine: this runs for seven bodies every step)."""
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).ravel())
    return q


def _cross(a: F64, b: F64) -> F64:
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _z_towards(direction: F64) -> F64:
    """A rotation whose z axis points along ``direction``."""
    z = direction / max(float(np.sqrt(direction @ direction)), 1e-9)
    helper = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = _cross(helper, z)
    x /= np.sqrt(x @ x)
    return np.stack([x, _cross(z, x), z], axis=1)


assert CLOSED_TIPS.shape == OPEN_TIPS.shape == _KNUCKLES.shape
