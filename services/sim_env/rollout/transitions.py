"""Building the `Transition`s a rollout worker streams: one per decision, sent once the next one is known.

Field meanings (see `shared.wire.schemas.transition.Transition`): ``state``, ``embedding``,
``reference_action`` (the VLWA chunk before any residual), ``subtask`` and ``phase`` describe the
decision's start; ``executed_action`` is the canonical chunk actually executed (at most K rows: fewer
when the episode ended or an operator command cut the chunk short), chunk-relative to that start;
``reward``, ``progress`` and ``done`` describe what followed. Transition k is sent when decision k + 1
has its `/act` answer (its state, embedding, reference chunk and phase become k's ``next_*``); the last
transition of an episode has ``done=True`` and no ``next_*`` (``truncated=True`` if the step limit
ended it rather than success). A decision of an episode that was cut short is recorded but not sent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shared.core.canonical import slot
from shared.core.chunks import canonicalize_chunk
from shared.core.embodiments import Embodiment
from shared.wire.schemas.transition import Transition

F32 = NDArray[np.float32]

DEFAULT_RESIDUAL_DIMS: tuple[int, ...] = (
    *range(slot("right.ee_pose").start, slot("right.ee_pose").start + 3),
    slot("right.gripper").start,
)
"""Canonical dims the edge's residual acts on by default (right ee translation and gripper, as
`shared.vlwa.residual.ResidualConfig`), used to report the residual's low-dimensional action."""


def knot_interpolation(horizon: int, knots: int) -> NDArray[np.float64]:
    """(H, knots): chunk step i as the linear interpolation of knots spread evenly over the chunk
    (the interpolation `shared.vlwa.residual.ResidualActor.expand` applies)."""
    if knots == 1:
        return np.ones((horizon, 1))
    t = np.linspace(0.0, knots - 1, horizon)
    return np.stack([np.interp(t, np.arange(knots), np.eye(knots)[j]) for j in range(knots)], axis=1)


def knot_residual(refined: ArrayLike, base: ArrayLike, dims: tuple[int, ...], knots: int) -> F32:
    """The low-dimensional residual (knots, len(dims)) that turned `base` (H, 130) into `refined` (H, 130).

    The inference service returns both chunks but not the residual itself; the residual is linear in its
    knots, so least squares recovers it exactly (up to float error) when `dims` and `knots` match the
    adapter's configuration.
    """
    delta = np.asarray(refined, dtype=np.float64)[:, dims] - np.asarray(base, dtype=np.float64)[:, dims]
    low, *_ = np.linalg.lstsq(knot_interpolation(len(delta), knots), delta, rcond=None)
    return low.astype(np.float32)


def canonical_of_native(
    embodiment: Embodiment,
    actions: ArrayLike,
    state: ArrayLike,
    cam_world_t: ArrayLike,
    cam_world_steps: ArrayLike,
) -> F32:
    """Native actions (k, d_e) executed from `state` -> the canonical chunk (k, 130) relative to its start."""
    canon, _ = canonicalize_chunk(embodiment, actions, state, cam_world_t, cam_world_steps)
    return canon.astype(np.float32)


@dataclass(frozen=True)
class DecisionStart:
    """What a decision knows at its start (its `/act` answered): also the previous transition's ``next_*``."""

    state: F32
    embedding: F32
    reference_action: F32
    phase: str


class TransitionQueue:
    """Holds the transition of the last decision until the next decision's start completes it."""

    def __init__(self) -> None:
        self._pending: Transition | None = None

    @property
    def pending(self) -> Transition | None:
        return self._pending

    def complete(self, nxt: DecisionStart) -> Transition | None:
        """The pending transition with its ``next_*`` filled in (and removed), or None if none waits."""
        t, self._pending = self._pending, None
        if t is None:
            return None
        return replace_next(t, nxt)

    def hold(self, transition: Transition) -> Transition | None:
        """Queue `transition`; an episode's last one (``done``) is returned at once, to be sent as is."""
        if self._pending is not None:
            raise RuntimeError("a transition is already pending: complete() it first")
        if transition.done:
            return transition
        self._pending = transition
        return None

    def drop(self) -> Transition | None:
        """Forget the pending transition (its episode was cut short); returns it."""
        t, self._pending = self._pending, None
        return t


def replace_next(t: Transition, nxt: DecisionStart) -> Transition:
    return t.model_copy(
        update={
            "next_state": nxt.state,
            "next_embedding": nxt.embedding,
            "next_reference_action": nxt.reference_action,
            "next_phase": nxt.phase,
        }
    )
