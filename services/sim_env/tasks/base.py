"""The task layer: what a task adds to a scene, how its subtasks are detected, and its expert plan.

A task is a `Task` subclass plus a `TaskSpec` (its registry entry). Per episode the env calls
`sample` (draw objects and placements for the split), `build` (add them to the scene spec), then,
once compiled, `bind` and each step `conditions` (one raw bool per subtask; the env latches them in
order) and, for the expert, `plan`.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import mujoco
import numpy as np
from numpy.typing import NDArray

from services.sim_env.expert import Segment
from services.sim_env.poses import pose_matrix
from services.sim_env.variation import ObjectLook, Placement, SplitSpec, Variation

F64 = NDArray[np.float64]
Category = Literal["pnp_easy", "pnp_hard", "long_horizon"]
CATEGORIES: tuple[Category, ...] = ("pnp_easy", "pnp_hard", "long_horizon")


@dataclass(frozen=True)
class TaskSpec:
    """Registry entry of a task."""

    name: str
    category: Category
    subtasks: tuple[str, ...]
    embodiments: tuple[str, ...]
    max_steps: int
    """Control steps before truncation (the expert needs well under this)."""
    description: str
    factory: Callable[[], Task] = field(repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.category not in CATEGORIES:
            raise ValueError(f"task {self.name}: category must be one of {CATEGORIES}, got {self.category!r}")
        if not self.subtasks:
            raise ValueError(f"task {self.name}: needs at least one subtask")


@dataclass(frozen=True)
class Sampled:
    """What a task draws for one episode (merged into the `Variation`)."""

    objects: dict[str, ObjectLook]
    placements: dict[str, Placement]
    params: dict[str, float] = field(default_factory=dict)


class Sim:
    """Named accessors on a compiled scene, so that subtask code reads like the condition it checks."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self.model = model
        self.data = data
        self._finger_geoms = {
            side: {model.geom(f"{side}/pad_a").id, model.geom(f"{side}/pad_b").id}
            for side in ("left", "right")
            if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{side}/pad_a") >= 0
        }
        self.sides = tuple(self._finger_geoms)
        self._body_ids: dict[str, int] = {}
        self._qpos_adrs: dict[str, int] = {}

    def _body(self, name: str) -> int:
        # Name lookups through MuJoCo's named accessors cost microseconds; ids are cached per scene.
        bid = self._body_ids.get(name)
        if bid is None:
            bid = self._body_ids[name] = self.model.body(name).id
        return bid

    def _qpos_adr(self, joint: str) -> int:
        adr = self._qpos_adrs.get(joint)
        if adr is None:
            adr = self._qpos_adrs[joint] = int(self.model.joint(joint).qposadr[0])
        return adr

    def body_pos(self, name: str) -> F64:
        return self.data.xpos[self._body(name)].copy()

    def in_body_frame(self, name: str, point: F64) -> F64:
        """World `point` (3,) in the frame of body `name`."""
        b = self._body(name)
        # (p - x) @ R is R^T (p - x); xmat is R row-major.
        return (point - self.data.xpos[b]) @ self.data.xmat[b].reshape(3, 3)

    def body_yaw(self, name: str) -> float:
        R = self.data.xmat[self._body(name)]
        return math.atan2(R[3], R[0])

    def tilt(self, name: str) -> float:
        """Angle (rad) between the body's z axis and the world's."""
        return math.acos(min(1.0, max(-1.0, float(self.data.xmat[self._body(name)][8]))))

    def tcp(self, side: str) -> F64:
        s = self.model.site(f"{side}/tcp").id
        return pose_matrix(self.data.site_xmat[s], self.data.site_xpos[s])

    def joint_qpos(self, name: str) -> float:
        return float(self.data.qpos[self._qpos_adr(name)])

    def gripper_opening(self, side: str) -> float:
        q = self.data.qpos[self._qpos_adr(f"{side}/finger_a")] + self.data.qpos[self._qpos_adr(f"{side}/finger_b")]
        return float(q / 0.09)

    def _touching(self, body: str) -> set[int]:
        """Ids of the geoms in contact with any geom of `body`."""
        n = self.data.ncon
        if n == 0:
            return set()
        pairs = self.data.contact.geom[:n]
        owner = self.model.geom_bodyid[pairs]
        bid = self._body(body)
        return set(pairs[:, 1][owner[:, 0] == bid].tolist()) | set(pairs[:, 0][owner[:, 1] == bid].tolist())

    def finger_contacts(self, body: str) -> set[str]:
        """Sides whose finger pads touch any geom of `body`."""
        touched = self._touching(body)
        return {side for side, pads in self._finger_geoms.items() if pads & touched}

    def grasped(self, body: str, side: str | None = None) -> bool:
        """Both pads of one hand (or of `side`) touch `body`."""
        touched = self._touching(body)
        sides = (side,) if side else tuple(self._finger_geoms)
        return any(self._finger_geoms[s] <= touched for s in sides)


class Task(ABC):
    """One task's scene content, subtask detection and expert plan."""

    spec: TaskSpec

    @abstractmethod
    def sample(self, rng: np.random.Generator, split: SplitSpec, sides: tuple[str, ...]) -> Sampled:
        """Draw this episode's objects and placements for `split` (robot `sides` for layout choices)."""

    @abstractmethod
    def build(self, spec: mujoco.MjSpec, variation: Variation) -> None:
        """Add the task's bodies to the scene spec."""

    @abstractmethod
    def instruction(self, variation: Variation) -> str: ...

    @abstractmethod
    def conditions(self, sim: Sim) -> tuple[bool, ...]:
        """One bool per subtask: does its completion condition hold now."""

    @abstractmethod
    def plan(self, sim: Sim, sides: tuple[str, ...]) -> dict[str, list[Segment]]:
        """The scripted expert's segments per side (built from the current state; absent sides hold)."""

    def active_side(self, sim: Sim, sides: tuple[str, ...]) -> str:
        """The arm that performs a one-arm task: the one on the side of the first object."""
        if len(sides) == 1:
            return sides[0]
        y = sim.body_pos(self.objects[0])[1]
        return "left" if y > 0 else "right"

    @property
    @abstractmethod
    def objects(self) -> tuple[str, ...]:
        """Names of the movable bodies (for `moved_object`), the manipulated one first."""
