"""Real-time chunk execution: the schedule that lets a robot ask for its next chunk while the current one runs.

A robot at a fixed control rate executes chunk c from index `start` on. With asynchronous execution it
sends the next request once `trigger` of chunk c's actions have run after `start`, keeps executing chunk c
while the request is in flight, and switches to the answer when it arrives: if the flight took d control
steps, the answer's index d is the next action (its indices 0..d-1 belong to steps that already ran).
With real-time chunking (RTC) the request carries chunk c's not-yet-executed rest (the prefix) and an
estimate of d, so the answer's first d actions are the prefix's own and the rest is inpainted onto it.

Pure functions of that schedule; the loop that runs it against an inference service is
`shared.evaluation.realtime`.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable
from typing import Literal

import numpy as np
from numpy.typing import NDArray

Execution = Literal["sync", "async", "rtc"]
"""sync: ask after the chunk's steps and wait; async: ask ahead and keep executing; rtc: async with the prefix"""
EXECUTIONS: tuple[Execution, ...] = ("sync", "async", "rtc")


def steps_in_flight(latency_s: float, control_dt: float) -> int:
    """Control steps that pass while a request of `latency_s` is in flight (a step that has begun counts)."""
    if latency_s < 0 or control_dt <= 0:
        raise ValueError(f"need latency >= 0 and control_dt > 0, got {latency_s}, {control_dt}")
    return math.ceil(latency_s / control_dt - 1e-9)


def trigger_index(execute_steps: int, delay_estimate: int) -> int:
    """Actions of a chunk to run before asking for the next one, so that the answer lands after about
    `execute_steps`: the request leaves `delay_estimate` steps early, but never before one step has run."""
    if execute_steps < 1 or delay_estimate < 0:
        raise ValueError(f"need execute_steps >= 1 and delay_estimate >= 0, got {execute_steps}, {delay_estimate}")
    return max(1, execute_steps - delay_estimate)


class DelayEstimate:
    """The delay to send with a prefix, in control steps, counted from the actions the robot consumed while
    recent requests were in flight (not from wall time, which a first request's warm-up would inflate).

    The estimate is the largest of the last `window` observed delays: a delay under-estimated by one step
    leaves one step of the answer unfrozen where the robot has already moved on, an over-estimate only
    freezes one step more of the previous plan."""

    def __init__(self, window: int = 5, initial: int = 0) -> None:
        if window < 1 or initial < 0:
            raise ValueError(f"need window >= 1 and initial >= 0, got {window}, {initial}")
        self._seen: deque[int] = deque(maxlen=window)
        self._initial = initial

    def observe(self, consumed: int) -> None:
        if consumed < 0:
            raise ValueError(f"consumed actions cannot be negative, got {consumed}")
        self._seen.append(consumed)

    @property
    def steps(self) -> int:
        return max(self._seen) if self._seen else self._initial


def boundary_jumps(commands: NDArray[np.floating], boundaries: Iterable[int], control_dt: float) -> NDArray[np.float64]:
    """(B, 2): at each boundary b (the first command of a new chunk is `commands[b]`), the jump in commanded
    position ||p_b - p_{b-1}|| and in commanded velocity ||(p_b - p_{b-1}) - (p_{b-1} - p_{b-2})|| / dt.

    `commands` (T, 3) are the positions the robot was commanded at each control step, in one fixed frame
    (the world). A boundary needs two commands before it; earlier ones are skipped."""
    p = np.asarray(commands, dtype=np.float64)
    if p.ndim != 2:
        raise ValueError(f"commands must be (T, k), got {p.shape}")
    out = []
    for b in boundaries:
        if 2 <= b < len(p):
            step, before = p[b] - p[b - 1], p[b - 1] - p[b - 2]
            out.append((np.linalg.norm(step), np.linalg.norm(step - before) / control_dt))
    return np.asarray(out, dtype=np.float64).reshape(-1, 2)
