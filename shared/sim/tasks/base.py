"""The task layer: what a task adds to a scene, how its subtasks are detected, and its expert plan.

A task is a `Task` subclass plus a `TaskSpec` (its registry entry). Per episode the env calls
`sample` (draw objects and placements for the split), `build` (add them to the scene spec), then,
once compiled, `bind` and each step `conditions` (one raw bool per subtask; the env latches them in
order) and, for the expert, `plan`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import mujoco
import numpy as np
from numpy.typing import NDArray

from shared.sim.physics import Sim
from shared.sim.plan import Segment
from shared.sim.variation import ObjectLook, Placement, SplitSpec, Variation, episode_rng, sample_look

F64 = NDArray[np.float64]
Category = Literal["pnp_easy", "pnp_hard", "long_horizon"]
JOINT_JITTER = 0.03
"""Half-width (rad) of the uniform offset added to the home joints at every reset."""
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


def draw_variation(task: Task, split: SplitSpec, seed: int, sides: tuple[str, ...]) -> Variation:
    """Everything random of one episode, a pure function of (task, split, seed, sides): no scene is built,
    so the language of a split can be read without MuJoCo (`shared.sim.language`)."""
    rng = episode_rng(seed, split.name, task.spec.name)
    sampled = task.sample(rng, split, sides)
    look = sample_look(rng, split)
    offsets = tuple(float(v) for v in rng.uniform(-JOINT_JITTER, JOINT_JITTER, 7))
    return Variation(
        split=split.name,
        seed=seed,
        look=look,
        objects=sampled.objects,
        placements=sampled.placements,
        params=sampled.params,
        joint_offsets=offsets,
    )
