"""Operator control of one environment: takeover, corrections, release, pause, resume, emergency stop.

The edge actor forwards validated `OperatorCommand`s on ``keys.control(edge_id, env_id)`` (and
Pause/Resume/EmergencyStop for every environment on ``keys.control(edge_id, "all")``). Each env slot
owns a `ControlState`; the Zenoh callback thread applies commands, the slot's thread reads them between
env steps, so a stop takes effect before the next step and a takeover cuts the policy's chunk short.

Semantics: an emergency stop halts all motion at once and holds (no env step runs) until a Resume; a
Pause does the same, as a non-emergency. Under a takeover the robot executes queued `Correction`s (one
per decision) and, with none queued, holds its pose (no env step runs). Release hands back to the policy
and drops queued corrections. A Correction without a takeover, or of the wrong shape, is refused.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydantic import RootModel

from shared.core.canonical import CANONICAL_DIM
from shared.wire.schemas.operator import (
    Correction,
    EmergencyStop,
    Label,
    OperatorCommand,
    Pause,
    Release,
    Resume,
    Takeover,
)

log = logging.getLogger(__name__)

MAX_QUEUED_CORRECTIONS = 64


class ControlMessage(RootModel[OperatorCommand]):
    """Decodes any `OperatorCommand` from a control key (the edge publishes the concrete command)."""


@dataclass(frozen=True)
class ControlView:
    """A consistent snapshot of a `ControlState`."""

    takeover: str | None
    paused: bool
    estopped: bool
    queued: int
    epoch: int

    @property
    def halted(self) -> bool:
        return self.paused or self.estopped


class ControlState:
    """The operator state of one environment (thread-safe)."""

    def __init__(self, env_id: str, native_dim: int) -> None:
        self.env_id = env_id
        self.native_dim = native_dim
        self._cond = threading.Condition()
        self._takeover: str | None = None
        self._paused = False
        self._estopped = False
        self._corrections: deque[Correction] = deque()
        self._epoch = 0
        self.counts: Counter[str] = Counter()

    def view(self) -> ControlView:
        with self._cond:
            return self._view_locked()

    def _view_locked(self) -> ControlView:
        return ControlView(self._takeover, self._paused, self._estopped, len(self._corrections), self._epoch)

    def apply(self, cmd: OperatorCommand) -> str:
        """Apply one command; returns what happened ("takeover", "refused_...", ...), also counted."""
        with self._cond:
            outcome = self._apply(cmd)
            if not outcome.startswith(("refused", "ignored")):
                self._epoch += 1
                self._cond.notify_all()
        self.counts[outcome] += 1
        level = logging.WARNING if outcome.startswith("refused") else logging.INFO
        log.log(level, "%s: %s from %s -> %s", self.env_id, cmd.kind, cmd.operator, outcome)
        return outcome

    def _apply(self, cmd: OperatorCommand) -> str:
        match cmd:
            case EmergencyStop():
                self._estopped = True
            case Pause():
                self._paused = True
            case Resume():
                self._paused = self._estopped = False
            case Takeover():
                self._takeover = cmd.operator
                self._corrections.clear()
            case Release():
                if self._takeover is None:
                    return "ignored_release_without_takeover"
                self._takeover = None
                self._corrections.clear()
            case Correction():
                return self._queue(cmd)
            case Label():
                return "ignored_label"  # labels are the edge's business (it owns the episode records)
        return cmd.kind

    def _queue(self, cmd: Correction) -> str:
        if self._takeover is None:
            return "refused_correction_without_takeover"
        problem = correction_problem(cmd, self.native_dim)
        if problem is not None:
            log.warning("%s: correction refused: %s", self.env_id, problem)
            return "refused_bad_correction"
        if len(self._corrections) >= MAX_QUEUED_CORRECTIONS:
            return "refused_queue_full"
        self._corrections.append(cmd)
        return "correction"

    def pop_correction(self) -> Correction | None:
        with self._cond:
            return self._corrections.popleft() if self._corrections else None

    def wait_for(self, predicate: Callable[[ControlView], bool], timeout_s: float) -> ControlView:
        """Block until `predicate(view)` holds or `timeout_s` passes; returns the last view."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                view = self._view_locked()
                left = deadline - time.monotonic()
                if predicate(view) or left <= 0:
                    return view
                self._cond.wait(left)


def correction_problem(cmd: Correction, native_dim: int) -> str | None:
    """Why a correction cannot be executed by this env, or None."""
    try:
        actions = np.asarray(cmd.actions, dtype=np.float64)
    except ValueError:
        return "actions must be a rectangular list of rows"
    width = CANONICAL_DIM if cmd.space == "canonical" else native_dim
    if actions.ndim != 2 or actions.shape[1] != width:
        return f"{cmd.space} actions must be (K, {width}), got {list(actions.shape)}"
    if not np.isfinite(actions).all():
        return "actions must be finite"
    return None
