"""`TandemEnv`: one task on one embodiment as a `gymnasium.Env`.

Actions are single native steps (not chunks; `shared.sim.execute_chunk` plays a canonical chunk
through them). A native action of an arm is [joint targets 7, ee target pose 6, gripper 1]: the env
executes the ee target pose (position + axis-angle of the tool in the head-camera frame) through
differential IK and the gripper opening command; the joint slots are ignored on input and replaced, in
``info["action"]``, by the IK solution, so that recorded actions carry meaningful joint targets.
One step lasts `control_dt` (default 0.1 s) of physics (`control_dt / physics_dt` substeps).

Observations: ``{"head", "left", "right"}`` uint8 (S, S, 3) views (a view the embodiment lacks is a
zero image), ``"state"`` float32 (d_e,) native state, ``"instruction"`` the language instruction.
`reset` and `step` infos carry depth, camera and tool poses, subtask progress, the task score and the
episode's variation (see `TandemEnv.step`).

Episodes: every `reset` draws a variation seed from the env's generator (or takes
``options={"variation_seed": k}``), samples the split's variation from it and compiles a fresh scene.
An episode terminates when every subtask is done and truncates after the task's `max_steps`.
"""

from __future__ import annotations

import string
from typing import Any, SupportsFloat

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from shared.core.views import VIEW_ORDER, composite
from shared.sim.expert import Expert
from shared.sim.physics import Sim
from shared.sim.render import MultiViewRenderer
from shared.sim.robots import BoundRobot, camera_world, get_robot
from shared.sim.scene import build_scene
from shared.sim.tasks import get_task
from shared.sim.tasks.base import draw_variation
from shared.sim.variation import get_split

INSTRUCTION_CHARSET = string.ascii_letters + string.digits + " ,.'-"
INSTRUCTION_MAX_LEN = 200
MOVED_THRESHOLD = 0.01
"""An object counts as moved once it is this far (m) from where it started."""
SETTLE_STEPS = 10
"""Physics steps at reset that let objects come to rest on the table before the first observation."""


class TandemEnv(gymnasium.Env[dict[str, Any], NDArray[np.float32]]):
    """A Tandem manipulation task on one embodiment (see the module docstring for the contract)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012 (gymnasium convention)

    def __init__(
        self,
        embodiment: str = "arm7",
        task: str = "cube_in_bin",
        split: str = "seen",
        *,
        seed: int | None = None,
        image_size: int = 64,
        control_dt: float = 0.1,
        physics_dt: float = 0.004,
        max_steps: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        self.robot = get_robot(embodiment)
        self.embodiment = self.robot.embodiment
        self.task = get_task(task)
        if embodiment not in self.task.embodiments:
            raise ValueError(f"task {task!r} has no {embodiment!r} version; it supports {self.task.embodiments}")
        self.split = get_split(split)
        if image_size < 8:
            raise ValueError(f"image_size must be >= 8, got {image_size}")
        self.image_size = image_size
        substeps = round(control_dt / physics_dt)
        if substeps < 1 or abs(substeps * physics_dt - control_dt) > 1e-9:
            raise ValueError(f"control_dt {control_dt} must be a whole multiple of physics_dt {physics_dt}")
        self.n_substeps = substeps
        self.physics_dt = physics_dt
        self.control_dt = control_dt
        self.max_steps = max_steps or self.task.max_steps
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self._present = [v for v in VIEW_ORDER if self.robot.views[v] is not None]
        self._renderer = MultiViewRenderer(image_size, len(self._present))
        self.task_impl = self.task.factory()

        lo, hi = self.robot.action_bounds()
        self.action_space = spaces.Box(lo.astype(np.float32), hi.astype(np.float32), dtype=np.float32)
        slo, shi = self.robot.state_bounds()
        self._state_lo, self._state_hi = (
            slo.astype(np.float32).astype(np.float64),
            shi.astype(np.float32).astype(np.float64),
        )
        image = spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
        self.observation_space = spaces.Dict(
            {
                **{v: image for v in VIEW_ORDER},
                "state": spaces.Box(slo.astype(np.float32), shi.astype(np.float32), dtype=np.float32),
                "instruction": spaces.Text(INSTRUCTION_MAX_LEN, min_length=1, charset=INSTRUCTION_CHARSET),
            }
        )
        self._init_seed = seed
        self.episode = 0
        self.model: mujoco.MjModel | None = None
        self.data: mujoco.MjData | None = None
        self.last_obs: dict[str, Any] | None = None
        self.last_info: dict[str, Any] | None = None

    # ---- episode ---------------------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        if seed is None and self._init_seed is not None:
            seed, self._init_seed = self._init_seed, None
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"variation_seed"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; known: variation_seed")
        vseed = options.get("variation_seed")
        vseed = int(self.np_random.integers(2**31 - 1)) if vseed is None else int(vseed)
        self.variation = draw_variation(self.task_impl, self.split, vseed, self.robot.sides)

        spec = build_scene(self.robot, self.task_impl, self.variation, self.image_size, len(self._present))
        self.model = spec.compile()
        self.model.opt.timestep = self.physics_dt
        self.data = mujoco.MjData(self.model)
        self._cam_ids = {v: self.model.camera(self.robot.views[v]).id for v in self._present}
        # Cameras fixed to the world (the robots' head camera) keep one pose for the whole episode.
        self._fixed_cams = {v: c for v, c in self._cam_ids.items() if self.model.cam_bodyid[c] == 0}
        self._renderer.bind(self.model, [self._cam_ids[v] for v in self._present])
        self.bound_robot: BoundRobot = self.robot.bind(self.model, self.data)
        self.bound_robot.reset(self.variation.joint_offsets)
        mujoco.mj_forward(self.model, self.data)
        mujoco.mj_step(self.model, self.data, SETTLE_STEPS)
        self.sim = Sim(self.model, self.data)
        self._fixed_cam_world = {v: camera_world(self.data, c) for v, c in self._fixed_cams.items()}
        self._objects = tuple(self.task_impl.objects)
        self._object_ids = np.array([self.model.body(name).id for name in self._objects], dtype=np.int64)
        self._object_start = self.data.xpos[self._object_ids].copy()
        self._done = [False] * len(self.task.subtasks)
        self.steps = 0
        self.episode += 1
        self.instruction = self.task_impl.instruction(self.variation)
        self._update_progress()
        obs, info = self._observe(None)
        self.last_obs, self.last_info = obs, info
        return obs, info

    def step(self, action: NDArray[np.floating]) -> tuple[dict[str, Any], SupportsFloat, bool, bool, dict[str, Any]]:
        """One control step. Info keys (reset too): depth, cam_world, ee_world (side -> (4, 4)), subtask
        (index of the first unfinished subtask), subtasks_done, progress, task_score (0..100), success,
        moved_object, object_attributes, variation, action (executed native action, None at reset)."""
        if self.data is None:
            raise RuntimeError("step() called before reset()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self.embodiment.native_dim,):
            raise ValueError(f"action must have shape ({self.embodiment.native_dim},), got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"action has non-finite entries at {np.flatnonzero(~np.isfinite(a)).tolist()}")
        executed = self.bound_robot.apply(a)
        mujoco.mj_step(self.model, self.data, self.n_substeps)
        self.steps += 1
        before = sum(self._done)
        self._update_progress()
        reward = (sum(self._done) - before) / len(self._done)
        terminated = all(self._done)
        truncated = not terminated and self.steps >= self.max_steps
        obs, info = self._observe(executed.astype(np.float32))
        self.last_obs, self.last_info = obs, info
        return obs, reward, terminated, truncated, info

    def _update_progress(self) -> None:
        """Latch subtasks in order: subtask k completes only once 0..k-1 have."""
        k = sum(self._done)
        if k == len(self._done):
            return
        conds = self.task_impl.conditions(self.sim)
        while k < len(self._done) and conds[k]:
            self._done[k] = True
            k += 1

    def _observe(self, executed: NDArray[np.float32] | None) -> tuple[dict[str, Any], dict[str, Any]]:
        rgb, depth = self._renderer.render(self.data)
        s = self.image_size
        obs: dict[str, Any] = {}
        depths: dict[str, NDArray[np.float32] | None] = {}
        cams: dict[str, NDArray[np.float64] | None] = {}
        for v in VIEW_ORDER:
            if v in self._cam_ids:
                i = self._present.index(v)
                obs[v] = rgb[i]
                depths[v] = depth[i]
                fixed = self._fixed_cam_world.get(v)
                cams[v] = fixed.copy() if fixed is not None else camera_world(self.data, self._cam_ids[v])
            else:
                obs[v] = np.zeros((s, s, 3), np.uint8)
                depths[v] = None
                cams[v] = None
        state = self.bound_robot.state()
        obs["state"] = np.clip(state, self._state_lo, self._state_hi, out=state).astype(np.float32)
        obs["instruction"] = self.instruction
        n_done = sum(self._done)
        info = {
            "depth": depths,
            "cam_world": cams,
            "ee_world": self.bound_robot.ee_world(),
            "subtask": min(n_done, len(self._done) - 1),
            "subtasks_done": tuple(self._done),
            "progress": n_done / len(self._done),
            "task_score": 100.0 * n_done / len(self._done),
            "success": n_done == len(self._done),
            "moved_object": self._moved_object(),
            # Fresh containers every call: gymnasium requires that no two infos share an object.
            "object_attributes": {k: v.as_dict() for k, v in self.variation.objects.items()},
            "variation": self.variation.as_dict(),
            "action": executed,
        }
        return obs, info

    def _moved_object(self) -> str | None:
        if not self._objects:
            return None
        d = np.linalg.norm(self.data.xpos[self._object_ids] - self._object_start, axis=1)
        k = int(d.argmax())
        return self._objects[k] if d[k] > MOVED_THRESHOLD else None

    # ---- helpers ---------------------------------------------------------------------------------

    def make_expert(self, noise: float = 0.0, seed: int | None = None) -> Expert:
        """The task's scripted expert for this env (see `shared.sim.expert`)."""
        return Expert(self, noise=noise, seed=seed)

    def render(self) -> NDArray[np.uint8] | None:
        """rgb_array: the three views side by side, (S, 3S, 3)."""
        if self.render_mode != "rgb_array" or self.last_obs is None:
            return None
        return composite({v: self.last_obs[v] for v in VIEW_ORDER}, self.image_size)

    def close(self) -> None:
        self._renderer.close()
        super().close()
