"""The task registry: name -> `TaskSpec` (category, ordered subtasks, embodiments, episode limit).

To add a task: subclass `Task` and call ``register_task(TaskSpec(..., factory=MyTask))``. To make an
existing task available to another embodiment (e.g. "human"), call
``add_embodiment(task_name, "human")`` and then ``shared.sim.registration.register_envs()``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from types import MappingProxyType

from shared.sim.physics import Sim
from shared.sim.tasks.base import CATEGORIES, Sampled, Task, TaskSpec
from shared.sim.tasks.bimanual import CubesInBin
from shared.sim.tasks.drawer import DrawerStow
from shared.sim.tasks.peg import PegInHole
from shared.sim.tasks.pick_place import BlockOnMat, CubeInBin

_TASKS: dict[str, TaskSpec] = {}
TASKS: Mapping[str, TaskSpec] = MappingProxyType(_TASKS)


def register_task(spec: TaskSpec) -> None:
    if spec.name in _TASKS:
        raise ValueError(f"task {spec.name!r} is already registered")
    _TASKS[spec.name] = spec


def add_embodiment(task: str, embodiment: str) -> None:
    """Declare that `task` also runs on `embodiment` (the robot layer must know it)."""
    spec = get_task(task)
    if embodiment not in spec.embodiments:
        _TASKS[task] = dataclasses.replace(spec, embodiments=(*spec.embodiments, embodiment))


def get_task(name: str) -> TaskSpec:
    try:
        return TASKS[name]
    except KeyError:
        raise KeyError(f"unknown task {name!r}; known: {', '.join(TASKS)}") from None


def _spec(task_cls: type[Task], spec: TaskSpec) -> TaskSpec:
    task_cls.spec = spec
    return spec


register_task(
    _spec(
        CubeInBin,
        TaskSpec(
            name="cube_in_bin",
            category="pnp_easy",
            subtasks=("pick up the cube", "put the cube in the bin"),
            embodiments=("arm7", "biarm"),
            max_steps=100,
            description="Pick a coloured cube and drop it into an open bin.",
            factory=CubeInBin,
        ),
    )
)
register_task(
    _spec(
        BlockOnMat,
        TaskSpec(
            name="block_on_mat",
            category="pnp_easy",
            subtasks=("pick up the block", "put the block on the mat"),
            embodiments=("arm7", "biarm"),
            max_steps=100,
            description="Pick a mouse-sized block and lay it flat on a mat.",
            factory=BlockOnMat,
        ),
    )
)
register_task(
    _spec(
        CubesInBin,
        TaskSpec(
            name="cubes_in_bin",
            category="pnp_easy",
            subtasks=(
                "pick up the left cube",
                "pick up the right cube",
                "put the left cube in the bin",
                "put the right cube in the bin",
            ),
            embodiments=("biarm",),
            max_steps=140,
            description="Two arms each put the cube on their side into a shared bin, taking turns at the bin.",
            factory=CubesInBin,
        ),
    )
)
register_task(
    _spec(
        PegInHole,
        TaskSpec(
            name="peg_in_hole",
            category="pnp_hard",
            subtasks=("pick up the peg", "align the peg above the hole", "insert the peg into the hole"),
            embodiments=("arm7",),
            max_steps=130,
            description="Pick a thin peg and insert it into a hole with a few millimetres of clearance.",
            factory=PegInHole,
        ),
    )
)
register_task(
    _spec(
        DrawerStow,
        TaskSpec(
            name="drawer_stow",
            category="long_horizon",
            subtasks=("open the drawer", "pick up the object", "put the object in the drawer", "close the drawer"),
            embodiments=("arm7",),
            max_steps=260,
            description="Open a drawer, put an object inside, close the drawer.",
            factory=DrawerStow,
        ),
    )
)

__all__ = ["CATEGORIES", "TASKS", "Sampled", "Sim", "Task", "TaskSpec", "add_embodiment", "get_task", "register_task"]
