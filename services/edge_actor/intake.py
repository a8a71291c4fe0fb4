"""What the rollout workers stream in: transitions and episode summaries over Zenoh, checked and queued.

`Subscription` (shared.wire.transport) already drops payloads that are oversized, not msgpack or not a
`Transition` / `EpisodeSummary`, and counts them. Here a transition is also checked against the
residual's shapes (embedding size, horizon, executed prefix) and turned into a replay `Row`; one that
does not fit is dropped and counted (``dropped_shape``), never raised on Zenoh's thread. Accepted
messages go to `sink` callbacks, which must be quick (the learner queues them).
"""

from __future__ import annotations

import logging
import threading
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np
import zenoh

from services.edge_actor.gating import PhaseGate
from services.edge_actor.replay import Row
from shared.core.canonical import CANONICAL_DIM
from shared.core.chunks import canonicalize_state
from shared.core.embodiments import get_embodiment
from shared.vlwa.residual import ResidualConfig
from shared.wire import keys
from shared.wire.schemas.transition import EpisodeSummary, Transition
from shared.wire.transport import Subscription

log = logging.getLogger(__name__)


class ShapeError(ValueError):
    """A transition whose arrays do not fit the residual's configuration."""


def _check(name: str, a: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    if a.shape != shape:
        raise ShapeError(f"{name} has shape {a.shape}, expected {shape}")
    if not np.isfinite(a).all():
        raise ShapeError(f"{name} has non-finite values")
    return a.astype(np.float32)


def row_from_transition(t: Transition, cfg: ResidualConfig, gate: PhaseGate, recordings_dir: Path | None) -> Row:
    """A replay row from a rollout transition (raises `ShapeError` or KeyError for an unknown embodiment)."""
    emb = get_embodiment(t.embodiment)
    H, E, dims = cfg.horizon, cfg.embedding_dim, list(cfg.dims)
    state = _check("state", np.asarray(t.state, dtype=np.float64), (emb.native_dim,))
    embedding = _check("embedding", t.embedding, (E,))
    reference = _check("reference_action", t.reference_action, (H, CANONICAL_DIM))
    executed = np.asarray(t.executed_action)
    if executed.ndim != 2 or not 1 <= len(executed) <= H:
        raise ShapeError(
            f"executed_action has shape {executed.shape}, expected (K, {CANONICAL_DIM}) with 1 <= K <= {H}"
        )
    executed = _check("executed_action", executed, (len(executed), CANONICAL_DIM))
    has_next = t.next_state is not None and t.next_embedding is not None and t.next_reference_action is not None
    if not t.done and not has_next:
        raise ShapeError("a transition that is not done needs next_state, next_embedding and next_reference_action")
    if has_next and not t.done:
        next_state = _check("next_state", np.asarray(t.next_state, dtype=np.float64), (emb.native_dim,))
        next_embedding = _check("next_embedding", t.next_embedding, (E,))
        next_reference = _check("next_reference_action", t.next_reference_action, (H, CANONICAL_DIM))
    else:  # terminal: the bootstrap term is zeroed, the values only need a valid shape
        next_state, next_embedding, next_reference = state, embedding, reference
    recording = t.obs_ref.recording
    return Row(
        state=canonicalize_state(emb, state)[0],
        embedding=embedding,
        reference=reference[:, dims],
        executed=executed[:, dims],
        reward=float(t.reward),
        done=t.done,
        next_state=canonicalize_state(emb, next_state)[0],
        next_embedding=next_embedding,
        next_reference=next_reference[:, dims],
        gated=gate.active(t.phase),
        next_gated=not t.done and gate.active(t.next_phase),
        source="intervention" if t.intervention else "online",
        model_version=t.model_version,
        episode_id=t.episode_id,
        recording=str(recordings_dir / recording) if recordings_dir is not None else recording,
        obs_step=t.obs_ref.step,
        next_obs_step=t.obs_ref.step + len(executed),
    )


class Intake:
    """Subscribes to this edge's transitions and episode summaries."""

    def __init__(
        self,
        session: zenoh.Session,
        edge_id: str,
        cfg: ResidualConfig,
        gate: PhaseGate,
        recordings_dir: Path | None,
        *,
        on_transition: Callable[[Transition, Row], None],
        on_summary: Callable[[EpisodeSummary], None],
    ) -> None:
        self.edge_id = edge_id
        self._cfg = cfg
        self._gate = gate
        self._recordings_dir = recordings_dir
        self._on_transition = on_transition
        self._on_summary = on_summary
        self._lock = threading.Lock()
        self.rejected: Counter[str] = Counter()
        self.transitions = Subscription(
            session, keys.transitions_of_edge(edge_id), Transition, self._transition, name=f"{edge_id}-transitions"
        )
        self.summaries = Subscription(
            session, keys.episodes_of_edge(edge_id), EpisodeSummary, self._summary, name=f"{edge_id}-episodes"
        )

    @property
    def dropped(self) -> int:
        """Messages dropped: malformed or oversized (by the subscriptions), or of the wrong shape or edge."""
        with self._lock:
            rejected = sum(self.rejected.values())
        return self.transitions.dropped + self.summaries.dropped + rejected

    def _reject(self, reason: str, what: str) -> None:
        log.warning("%s: dropped %s", self.edge_id, what)
        with self._lock:
            self.rejected[reason] += 1

    def _transition(self, t: Transition, key: str) -> None:
        if t.edge_id != self.edge_id or key != keys.transitions(self.edge_id, t.env_id):
            self._reject("dropped_wrong_key", f"transition of {t.edge_id}/{t.env_id} on {key}")
            return
        try:
            row = row_from_transition(t, self._cfg, self._gate, self._recordings_dir)
        except (ShapeError, KeyError) as exc:
            self._reject("dropped_shape", f"transition {t.episode_id}#{t.step} on {key}: {exc}")
            return
        self._on_transition(t, row)

    def _summary(self, s: EpisodeSummary, key: str) -> None:
        if s.edge_id != self.edge_id or key != keys.episodes(self.edge_id, s.env_id):
            self._reject("dropped_wrong_key", f"summary of {s.edge_id}/{s.env_id} on {key}")
            return
        self._on_summary(s)

    def close(self) -> None:
        self.transitions.close()
        self.summaries.close()
