"""Task stages: what each subtask of a task is, the task phase (for gating the residual) and where the
scripted expert's plan for a subtask starts (for a takeover part-way through a task).

A subtask is one of three kinds:

- ``pick``: bring the tool to an object and grasp it. Phase ``approach`` while the tool centre is
  farther than `NEAR_M` from the object, ``grasp`` once it is within.
- ``carry``: take the held object to a target. Phase ``transport`` while the object is farther than
  `NEAR_M` (in the table plane) from the target, ``place`` once it is within.
- ``articulate``: work a mechanism (a drawer by its handle). Phase ``approach`` while the tool is
  farther than `NEAR_M` from the handle, ``manipulate`` once it is within.

After the last subtask the phase is ``done``. The phase describes the state at a decision (so a
transition's ``phase`` belongs to its ``state``).
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING, Literal

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from shared.sim.env import TandemEnv
    from shared.sim.physics import Sim

F64 = NDArray[np.float64]
Kind = Literal["pick", "carry", "articulate"]
PHASES: tuple[str, ...] = ("approach", "grasp", "transport", "place", "manipulate", "done")
NEAR_M = 0.06
"""Distance (m) under which the tool is at its object, or the object at its target."""


@dataclass(frozen=True)
class Stage:
    """One subtask: its kind, the body (or geom, for a handle) it is about, and its expert segments."""

    kind: Kind
    focus: str
    """pick: the object; carry: the target body; articulate: the handle geom."""
    segments: int
    """How many segments of the task's expert plan (`Task.plan`) perform this subtask."""
    obj: str = ""
    """carry: the object being carried."""


TASK_STAGES = MappingProxyType(
    {
        "cube_in_bin": (Stage("pick", "cube", 4), Stage("carry", "bin", 4, obj="cube")),
        "block_on_mat": (Stage("pick", "block", 4), Stage("carry", "mat", 4, obj="block")),
        "peg_in_hole": (
            Stage("pick", "peg", 4),
            Stage("carry", "fixture", 3, obj="peg"),
            Stage("carry", "fixture", 3, obj="peg"),
        ),
        "drawer_stow": (
            Stage("articulate", "handle", 6),
            Stage("pick", "item", 4),
            Stage("carry", "drawer", 4, obj="item"),
            Stage("articulate", "handle", 6),
        ),
    }
)


def stages(task: str) -> tuple[Stage, ...]:
    try:
        return TASK_STAGES[task]
    except KeyError:
        raise KeyError(f"no rollout stages for task {task!r}; known: {', '.join(TASK_STAGES)}") from None


def focus_point(sim: Sim, stage: Stage) -> F64:
    """World position the stage is about: the object to pick, the target to carry to, the handle."""
    if stage.kind == "articulate":
        return np.array(sim.data.geom(stage.focus).xpos, dtype=np.float64)
    return sim.body_pos(stage.focus)


def tool_distance(sim: Sim, point: F64) -> float:
    """Distance from the nearest tool centre (any arm) to `point`."""
    return min(float(np.linalg.norm(sim.tcp(side)[:3, 3] - point)) for side in sim.sides)


def phase_of(kind: Kind | None, near: bool) -> str:
    """The phase name of a stage kind (None: every subtask done) given whether the tool/object is near."""
    if kind is None:
        return "done"
    return {"pick": ("approach", "grasp"), "carry": ("transport", "place"), "articulate": ("approach", "manipulate")}[
        kind
    ][int(near)]


def current_phase(env: TandemEnv) -> str:
    """The task phase of `env` now (see the module docstring)."""
    info = env.last_info
    assert info is not None, "current_phase needs an env that has been reset"
    if info["success"]:
        return "done"
    stage = stages(env.task.name)[int(info["subtask"])]
    sim = env.sim
    target = focus_point(sim, stage)
    if stage.kind == "carry":
        near = float(np.linalg.norm(sim.body_pos(stage.obj)[:2] - target[:2])) < NEAR_M
    else:
        near = tool_distance(sim, target) < NEAR_M
    return phase_of(stage.kind, near)


def resume_segment(env: TandemEnv) -> int:
    """Index of the expert plan segment to start from now: the current subtask's first segment, except
    that a carry whose object is not held goes back to the pick before it (the object must be re-grasped)."""
    info = env.last_info
    assert info is not None, "resume_segment needs an env that has been reset"
    todo = stages(env.task.name)
    k = min(int(info["subtask"]), len(todo) - 1)
    if todo[k].kind == "carry" and not env.sim.grasped(todo[k].obj):
        while k > 0 and todo[k].kind != "pick":
            k -= 1
    return sum(s.segments for s in todo[:k])
