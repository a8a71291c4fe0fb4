"""The robot layer: which bodies an embodiment adds to a scene and how its native vectors map to MuJoCo.

`ROBOTS` maps an embodiment name (see `shared.core.embodiments`) to a `RobotSpec`: it adds its bodies and
cameras to a scene (`build`) and, once compiled, gives a `BoundRobot` that reads the native state and
executes native actions. Tasks never see joints: their experts command every "side" (an arm, or a
hand) with a world-frame tool pose and a gripper opening, and `BoundRobot.action_from_targets` turns
that into the embodiment's native action.

How to add an embodiment (e.g. the human source in `shared/sim/human/`): write a class that
satisfies `RobotSpec` (its `bind` returns a `BoundRobot`), call ``register_robot(MyRobot())`` at import
time of your module, add its name to the `embodiments` of the tasks it supports with
``shared.sim.tasks.add_embodiment(task_name, "human")``, and call
``shared.sim.registration.register_envs()`` so that `gymnasium.make` and `ENV_IDS` know it.

Native layouts (`shared.core.embodiments`): arm7 = [right joints 7, right ee pose 6, right gripper 1];
biarm = left block then right block. ee poses are position + axis-angle of the `tcp` site in the
head-camera frame (MuJoCo camera convention: x right, y up, looking along -z).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Protocol

import mujoco
import numpy as np
from numpy.typing import NDArray

from shared.core.embodiments import Embodiment, get_embodiment
from shared.core.geometry import make_pose, se3_inverse
from shared.sim.ik import ARM_XML, N_ARM_JOINTS, ArmIK
from shared.sim.poses import pose6, pose_matrix, rotvec_quat

F64 = NDArray[np.float64]

HOME_JOINTS: F64 = np.array([-1.433, 1.368, 1.828, 2.26, -1.251, 1.636, 0.864])
"""Joint home of a right arm: tcp at (0.30, -0.10, 0.25) in its base frame, pointing down (yaw pi),
elbow out to the right. A left arm uses the mirror image (`mirror_joints`)."""
ELBOW_OUT: F64 = np.array([0.1, -0.35, 0.35])
"""Where the IK pulls a right arm's elbow, in its base frame (mirrored in y for a left arm)."""
_MIRROR = np.array([-1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0])


def mirror_joints(q: F64) -> F64:
    """Joints of the arm mirrored through the base's xz plane (z-axis joints change sign)."""
    return _MIRROR * q


def home_joints(side: str) -> F64:
    return HOME_JOINTS if side == "right" else mirror_joints(HOME_JOINTS)


def elbow_target(side: str) -> F64:
    return ELBOW_OUT * (1.0 if side == "right" else np.array([1.0, -1.0, 1.0]))


FINGER_TRAVEL = 0.045
"""Per-finger travel (m): gripper opening fraction 1 = both fingers at 0.045 m, a 9 cm gap."""
HEAD_CAMERA = "head"


class BoundRobot(Protocol):
    """A robot attached to one compiled scene (one episode)."""

    def reset(self, joint_offsets: tuple[float, ...]) -> None:
        """Put the robot in its initial configuration (writes qpos and ctrl; no mj_forward)."""
        ...

    def state(self) -> F64:
        """(d_e,) native state at the current time."""
        ...

    def apply(self, action: F64) -> F64:
        """Write the controls for one native action; returns the action as executed (d_e,)."""
        ...

    def ee_world(self) -> dict[str, F64]:
        """Side -> (4, 4) tool pose in the world."""
        ...

    def action_from_targets(self, targets: Mapping[str, tuple[F64, float]]) -> F64:
        """Side -> (world tool pose (4, 4), gripper opening in [0, 1]) -> (d_e,) native action."""
        ...


class RobotSpec(Protocol):
    """Registry entry: adds the embodiment to a scene and binds it once the scene is compiled."""

    name: str
    sides: tuple[str, ...]
    """Which tools the expert can command ("right", or "left" and "right")."""
    views: Mapping[str, str | None]
    """View name (head, left, right) -> camera name in the compiled model, None if the view is absent."""

    @property
    def embodiment(self) -> Embodiment: ...

    def build(self, spec: mujoco.MjSpec) -> None: ...

    def bind(self, model: mujoco.MjModel, data: mujoco.MjData) -> BoundRobot: ...

    def action_bounds(self) -> tuple[F64, F64]:
        """(low, high) of the native action space."""
        ...

    def state_bounds(self) -> tuple[F64, F64]:
        """(low, high) of the native state."""
        ...


def _rigid(T: F64) -> tuple[F64, F64, F64]:
    """(4, 4) -> its rotation (3, 3), translation (3,) and rotation as a unit quaternion (4,)."""
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(T[:3, :3]).ravel())
    return T[:3, :3].copy(), T[:3, 3].copy(), quat


def camera_world(data: mujoco.MjData, cam_id: int) -> F64:
    """(4, 4) pose of camera `cam_id` in the world."""
    return pose_matrix(data.cam_xmat[cam_id], data.cam_xpos[cam_id])


@dataclass(frozen=True)
class ArmMount:
    side: str
    pos: tuple[float, float, float]


@dataclass(frozen=True)
class ArmRobot:
    """One or more copies of `assets/arm.xml`, each with a wrist camera, plus the scene's head camera."""

    name: str
    mounts: tuple[ArmMount, ...]

    @property
    def embodiment(self) -> Embodiment:
        return get_embodiment(self.name)

    @property
    def sides(self) -> tuple[str, ...]:
        return tuple(m.side for m in self.mounts)

    @property
    def views(self) -> Mapping[str, str | None]:
        out: dict[str, str | None] = {"head": HEAD_CAMERA, "left": None, "right": None}
        for m in self.mounts:
            out[m.side] = f"{m.side}/wrist"
        return MappingProxyType(out)

    def build(self, spec: mujoco.MjSpec) -> None:
        for m in self.mounts:
            frame = spec.worldbody.add_frame(pos=list(m.pos))
            spec.attach(mujoco.MjSpec.from_file(str(ARM_XML)), prefix=f"{m.side}/", frame=frame)

    def bind(self, model: mujoco.MjModel, data: mujoco.MjData) -> BoundArms:
        return BoundArms(self, model, data)

    def action_bounds(self) -> tuple[F64, F64]:
        rng = _arm_joint_ranges()
        lo = np.concatenate([rng[:, 0], np.full(3, -2.0), np.full(3, -2 * np.pi), [0.0]])
        hi = np.concatenate([rng[:, 1], np.full(3, 2.0), np.full(3, 2 * np.pi), [1.0]])
        return np.tile(lo, len(self.mounts)), np.tile(hi, len(self.mounts))

    def state_bounds(self) -> tuple[F64, F64]:
        # Joints can overshoot their soft limits slightly; rotations are axis-angle with angle <= pi.
        rng = _arm_joint_ranges()
        lo = np.concatenate([rng[:, 0] - 0.2, np.full(3, -3.0), np.full(3, -3.2), [0.0]])
        hi = np.concatenate([rng[:, 1] + 0.2, np.full(3, 3.0), np.full(3, 3.2), [1.0]])
        return np.tile(lo, len(self.mounts)), np.tile(hi, len(self.mounts))


@functools.cache
def _arm_joint_ranges() -> F64:
    """(7, 2) joint limits of `assets/arm.xml`."""
    model = mujoco.MjModel.from_xml_path(str(ARM_XML))
    return model.jnt_range[:N_ARM_JOINTS].copy()


@dataclass
class _ArmHandles:
    side: str
    base: F64  # (4, 4) base pose in the world
    qpos: NDArray[np.int64]  # qpos addresses of the 7 joints
    finger_qpos: NDArray[np.int64]
    ctrl: NDArray[np.int64]  # actuator ids of the 7 joints
    finger_ctrl: NDArray[np.int64]
    tcp_site: int
    base_inv: F64
    ik: ArmIK
    native: slice  # this arm's block in the native vector


class BoundArms:
    """Arms of one compiled scene: native state, IK execution of ee targets, action bounds."""

    def __init__(self, robot: ArmRobot, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self.robot = robot
        self.model = model
        self.data = data
        self.head_cam = model.camera(HEAD_CAMERA).id
        # The head camera hangs on the world body: its pose is fixed for the episode.
        self._cam: F64 | None = None
        self._cam_inv: F64 | None = None
        self.arms: list[_ArmHandles] = []
        emb = robot.embodiment
        for i, m in enumerate(robot.mounts):
            p = f"{m.side}/"
            joints = [model.joint(f"{p}j{k}") for k in range(1, N_ARM_JOINTS + 1)]
            fingers = [model.joint(f"{p}finger_a"), model.joint(f"{p}finger_b")]
            start = emb.native_slices[f"{m.side}.arm_joints"].start
            assert start == i * 14, (emb.name, m.side)
            self.arms.append(
                _ArmHandles(
                    side=m.side,
                    base=make_pose(np.eye(3), m.pos),
                    qpos=np.array([j.qposadr[0] for j in joints]),
                    finger_qpos=np.array([j.qposadr[0] for j in fingers]),
                    ctrl=np.array([model.actuator(f"{p}j{k}").id for k in range(1, N_ARM_JOINTS + 1)]),
                    finger_ctrl=np.array([model.actuator(f"{p}finger_a").id, model.actuator(f"{p}finger_b").id]),
                    tcp_site=model.site(f"{p}tcp").id,
                    base_inv=se3_inverse(make_pose(np.eye(3), m.pos)),
                    ik=ArmIK(home_joints(m.side), elbow_target(m.side)),
                    native=slice(start, start + 14),
                )
            )

    def reset(self, joint_offsets: tuple[float, ...]) -> None:
        offsets = np.asarray(joint_offsets) if joint_offsets else np.zeros(N_ARM_JOINTS)
        for arm in self.arms:
            q0 = home_joints(arm.side) + offsets
            self.data.qpos[arm.qpos] = q0
            self.data.qpos[arm.finger_qpos] = FINGER_TRAVEL
            self.data.ctrl[arm.ctrl] = q0
            self.data.ctrl[arm.finger_ctrl] = FINGER_TRAVEL
            arm.ik.reset(q0)
        self._cam = None

    def _cam_world(self) -> F64:
        if self._cam is None:
            self._cam = camera_world(self.data, self.head_cam)
            self._cam_inv = se3_inverse(self._cam)
            self._base_from_cam = {arm.side: _rigid(arm.base_inv @ self._cam) for arm in self.arms}
        return self._cam

    def _tcp_world(self, arm: _ArmHandles) -> F64:
        return pose_matrix(self.data.site_xmat[arm.tcp_site], self.data.site_xpos[arm.tcp_site])

    def state(self) -> F64:
        self._cam_world()
        out = np.empty(14 * len(self.arms))
        for arm in self.arms:
            block = out[arm.native]
            block[:7] = self.data.qpos[arm.qpos]
            block[7:13] = pose6(self._cam_inv @ self._tcp_world(arm))
            opening = float(self.data.qpos[arm.finger_qpos].sum()) / (2 * FINGER_TRAVEL)
            block[13] = min(1.0, max(0.0, opening))
        return out

    def apply(self, action: F64) -> F64:
        self._cam_world()
        executed = np.array(action, dtype=np.float64)
        for arm in self.arms:
            block = executed[arm.native]
            # The target in the arm's base frame, composed as rotation + quaternion (the per-step path).
            R, t, q_bc = self._base_from_cam[arm.side]
            quat = np.empty(4)
            mujoco.mju_mulQuat(quat, q_bc, rotvec_quat(block[10:13]))
            q = arm.ik.solve_pos_quat(R @ block[7:10] + t, quat)
            block[:7] = q
            self.data.ctrl[arm.ctrl] = q
            self.data.ctrl[arm.finger_ctrl] = min(1.0, max(0.0, float(block[13]))) * FINGER_TRAVEL
        return executed

    def ee_world(self) -> dict[str, F64]:
        return {arm.side: self._tcp_world(arm) for arm in self.arms}

    def action_from_targets(self, targets: Mapping[str, tuple[F64, float]]) -> F64:
        self._cam_world()
        out = np.empty(14 * len(self.arms))
        for arm in self.arms:
            pose, grip = targets[arm.side]
            block = out[arm.native]
            # Joint slots carry the last IK solution; the env replaces them by this step's solution.
            block[:7] = arm.ik.q
            block[7:13] = pose6(self._cam_inv @ pose)
            block[13] = grip
        return out


ARM_Y = 0.18
"""Lateral offset of an arm base from the head camera's plane of symmetry (like a torso's shoulders)."""

_ROBOTS: dict[str, RobotSpec] = {}
ROBOTS: Mapping[str, RobotSpec] = MappingProxyType(_ROBOTS)


def register_robot(robot: RobotSpec) -> None:
    """Add an embodiment driver; its name must be a registered `shared.core.embodiments` name."""
    get_embodiment(robot.name)
    if robot.name in _ROBOTS:
        raise ValueError(f"robot {robot.name!r} is already registered")
    _ROBOTS[robot.name] = robot


def get_robot(name: str) -> RobotSpec:
    try:
        return ROBOTS[name]
    except KeyError:
        raise KeyError(f"unknown embodiment {name!r} for sim_env; known: {', '.join(ROBOTS)}") from None


register_robot(ArmRobot("arm7", (ArmMount("right", (0.0, -ARM_Y, 0.0)),)))
register_robot(ArmRobot("biarm", (ArmMount("left", (0.0, ARM_Y, 0.0)), ArmMount("right", (0.0, -ARM_Y, 0.0)))))
