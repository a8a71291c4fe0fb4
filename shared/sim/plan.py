"""An expert plan: per side, a list of tool-pose segments that the scripted expert plays back.

A `Move` goes from the current commanded tool pose to a target (a world pose, or a function of the
simulator state evaluated when the segment starts, so grasps aim at where the object is then); a `Hold`
keeps the pose for a few steps while the gripper acts; a `Wait` holds until a condition on the state.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from shared.sim.physics import Sim

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Move:
    """Move the tool to `target` (world (4, 4), or a function of the state at segment start)."""

    target: F64 | Callable[[Sim], F64]
    grip: float
    speed: float = 0.25
    """Average tool speed (m/s) over the move."""
    precise: bool = False
    min_steps: int = 3


@dataclass(frozen=True)
class Hold:
    """Keep the current tool pose for `steps` control steps with gripper command `grip`."""

    grip: float
    steps: int


@dataclass(frozen=True)
class Wait:
    """Keep the current tool pose until `until(sim)` holds (at most `max_steps`): for two arms that take
    turns, e.g. the second waits until the first has left the bin."""

    grip: float
    until: Callable[[Sim], bool]
    max_steps: int = 60


Segment = Move | Hold | Wait
