"""The inner loop's learner: one thread that owns the replay buffers and the actor-critic.

Each turn (`run_once`) it takes the rows the intake queued, loads the demonstrations once (labelled
through the inference service), refreshes the buffers when the VLWA version changed, runs gradient
updates, publishes the adapter and writes checkpoints. Other threads only queue rows and refresh
requests and read `status()`, so the buffers and networks need no locks.

Schedule. Every new rollout row adds `utd_ratio` updates to a budget, spent in bursts. Before the actor
moves, the critic warms up for `warmup_updates` updates (at start and after every VLWA refresh); those
run as soon as there is data (demonstrations count) and do not use the budget. A batch is RLPD's:
`prior_fraction` from demonstrations and interventions, the rest from rollouts (all from whichever
buffer is non-empty when the other is empty). The adapter is published after every `publish_every`
actor updates. Rows labelled by a VLWA other than the one the adapter trains against (in flight during
a switch) are dropped.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import BaseModel

from services.edge_actor.adapters import AdapterPublication
from services.edge_actor.audit import AuditLog
from services.edge_actor.checkpoint import (
    CheckpointError,
    Snapshot,
    latest_checkpoint,
    load_checkpoint,
    save_checkpoint,
)
from services.edge_actor.demos import load_demonstrations
from services.edge_actor.gating import PhaseGate
from services.edge_actor.labels import Labeler, StaleModelError
from services.edge_actor.metrics import Metrics
from services.edge_actor.refresh import Refresher
from services.edge_actor.replay import ReplayBuffer, Row
from services.edge_actor.td3 import TD3, TD3Config, to_batch
from shared.vlwa.config import from_dict, to_dict
from shared.vlwa.residual import ResidualConfig
from shared.wire.inference_client import InferenceError
from shared.wire.schemas.manifest import DataSummary

log = logging.getLogger(__name__)

BUFFERS = ("online", "prior")
_MAX_BUDGET = 10_000.0


@dataclass(frozen=True)
class LoopConfig:
    edge_id: str
    residual: ResidualConfig
    td3: TD3Config
    gate: PhaseGate
    online_capacity: int = 100_000
    prior_capacity: int = 100_000
    publish_every: int = 100
    """actor updates between adapter publications"""
    checkpoint_interval_s: float = 60.0
    demos_dir: Path | None = None
    demo_stride: int = 8
    max_demo_episodes: int | None = None
    burst: int = 32
    """most updates per turn, so intake, publishing and checkpoints stay responsive"""
    seed: int = 0


class LoopState(BaseModel):
    """What the learner counts (saved in checkpoints)."""

    trained_against: int | None = None
    adapter_version: int | None = None
    warmup_left: int = 0
    budget: float = 0.0
    rollout_rows: int = 0
    demos_loaded: bool = False
    demo_rows: int = 0
    input_stats_set: bool = False
    refreshes: int = 0
    last_refresh: dict[str, Any] | None = None
    published_at_actor_update: int = 0
    dropped_stale: int = 0


class InnerLoop:
    def __init__(
        self,
        config: LoopConfig,
        *,
        publication: AdapterPublication,
        labeler: Labeler | None,
        refresher: Refresher | None,
        audit: AuditLog,
        metrics: Metrics,
        checkpoint_dir: Path,
    ) -> None:
        self.config = config
        self.publication = publication
        self.labeler = labeler
        self.refresher = refresher
        self.audit = audit
        self.metrics = metrics
        self.checkpoint_dir = checkpoint_dir
        self.td3 = TD3(config.residual, config.td3, seed=config.seed)
        self.online = ReplayBuffer(config.residual, config.online_capacity, "online")
        self.prior = ReplayBuffer(config.residual, config.prior_capacity, "prior")
        self.state = LoopState(warmup_left=config.td3.warmup_updates)
        self.last_losses: dict[str, float] = {}
        self._rng = np.random.default_rng(config.seed)
        self._rows: queue.Queue[Row] = queue.Queue(maxsize=100_000)
        self._refresh_to: int | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._dirty = False
        self._last_checkpoint = time.monotonic()
        self._demo_retry_at = 0.0
        self.error: str | None = None
        self.last_checkpoint: dict[str, Any] | None = None

    # ----- other threads -------------------------------------------------------------------------

    def submit(self, row: Row) -> bool:
        """Queue a rollout row (False, and counted, if the queue is full)."""
        try:
            self._rows.put_nowait(row)
            return True
        except queue.Full:
            self.metrics.dropped.labels("queue_full").inc()
            return False

    def request_refresh(self, version: int) -> None:
        """The VLWA is now `version` (from an announcement): refresh and warm up before training on."""
        with self._lock:
            self._refresh_to = version

    def status(self) -> dict[str, Any]:
        return {
            "online_rows": len(self.online),
            "prior_rows": len(self.prior),
            "updates": self.td3.updates,
            "learning_starts": self.config.td3.learning_starts,
            "actor_updates": self.td3.actor_updates,
            "queued": self._rows.qsize(),
            "losses": dict(self.last_losses),
            "error": self.error,
            "last_checkpoint": self.last_checkpoint,
            **self.state.model_dump(),
        }

    # ----- lifecycle -----------------------------------------------------------------------------

    def restore(self) -> None:
        """Resume from the last checkpoint (if any), then adopt a newer published adapter version (if any)."""
        path = latest_checkpoint(self.checkpoint_dir)
        if path is not None:
            snap = load_checkpoint(path, BUFFERS)
            if from_dict(ResidualConfig, snap.state.get("residual")) != self.config.residual:
                raise CheckpointError(
                    f"{path} was made with residual config {snap.state.get('residual')}, not "
                    f"{to_dict(self.config.residual)}; move it away to start afresh"
                )
            self.td3.load_state_tensors(snap.tensors, snap.state["td3"])
            cfg = self.config
            self.online = ReplayBuffer.from_arrays(cfg.residual, cfg.online_capacity, *snap.buffers["online"], "online")
            self.prior = ReplayBuffer.from_arrays(cfg.residual, cfg.prior_capacity, *snap.buffers["prior"], "prior")
            self.state = LoopState.model_validate(snap.state["loop"])
            self.audit.event(
                "restored", checkpoint=path.name, online_rows=len(self.online), prior_rows=len(self.prior),
                adapter_version=self.state.adapter_version, updates=self.td3.updates,
            )  # fmt: skip
        current = self.publication.current()
        if current is not None and (self.state.adapter_version is None or current.version > self.state.adapter_version):
            actor = self.publication.load(current)
            if actor is not None and actor.config == self.config.residual:
                for net in (self.td3.actor, self.td3.actor_target):
                    net.load_state_dict(actor.state_dict())
                self.state.adapter_version = current.version
                self.state.input_stats_set = True
                self.audit.event("adapter_restored", version=current.version, source="registry")
        self._observe()

    def ensure_published(self) -> None:
        """Publish the actor unless the registry's current version is the one restored and can be served (a
        fresh edge: the zero residual; an edge whose artifact store was lost: what it restored, anew)."""
        current = self.publication.current()
        if current is None or self.state.adapter_version is None or not self.publication.store.has(current.sha256):
            self._publish("initial")

    def start(self) -> InnerLoop:
        self._thread = threading.Thread(target=self._run, name="inner-loop", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=60)
        self._drain()
        self.checkpoint()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                busy = self.run_once()
                self.error = None
            except Exception as exc:  # keep learning through a bad turn; the status shows what failed
                log.exception("inner loop turn failed")
                self.error = f"{type(exc).__name__}: {exc}"
                busy = False
            if not busy:
                self._stop.wait(0.05)

    # ----- one turn ------------------------------------------------------------------------------

    def run_once(self) -> bool:
        """One turn; True if it did work worth repeating at once (more updates are due)."""
        self._drain()
        self._maybe_load_demos()
        self._maybe_refresh()
        trained = self._train()
        cfg = self.config
        if self.td3.actor_updates - self.state.published_at_actor_update >= cfg.publish_every:
            self._publish("trained")
        if self._dirty and time.monotonic() - self._last_checkpoint >= cfg.checkpoint_interval_s:
            self.checkpoint()
        self._observe()
        return trained > 0

    def _drain(self) -> None:
        while True:
            try:
                row = self._rows.get_nowait()
            except queue.Empty:
                return
            self._add(row)

    def _add(self, row: Row) -> None:
        st = self.state
        if st.trained_against is None:
            st.trained_against = row.model_version
        elif row.model_version > st.trained_against:
            with self._lock:  # a newer VLWA serves already, its announcement not seen (yet)
                self._refresh_to = max(self._refresh_to or row.model_version, row.model_version)
        if row.model_version != st.trained_against:
            st.dropped_stale += 1
            self.metrics.dropped.labels("stale_vlwa").inc()
            return
        self.online.add(row)
        if row.source == "intervention":
            self.prior.add(row)  # RLPD: interventions are prior data too
        st.rollout_rows += 1
        st.budget = min(_MAX_BUDGET, st.budget + self.config.td3.utd_ratio)
        self.metrics.transitions.labels(row.source).inc()
        self._dirty = True

    def _maybe_load_demos(self) -> None:
        cfg, st = self.config, self.state
        if st.demos_loaded or cfg.demos_dir is None or self.labeler is None or time.monotonic() < self._demo_retry_at:
            return
        try:
            rows, skipped = load_demonstrations(
                cfg.demos_dir, self.labeler, cfg.residual, cfg.gate, cfg.demo_stride,
                max_episodes=cfg.max_demo_episodes,
            )  # fmt: skip
        except (InferenceError, StaleModelError) as exc:
            log.warning("demonstrations not loaded yet (inference unavailable): %s", exc)
            self._demo_retry_at = time.monotonic() + 10.0
            return
        versions = {r.model_version for r in rows}
        for row in rows:
            self.prior.add(row)
        if st.trained_against is None and versions:
            st.trained_against = max(versions)
        st.demos_loaded, st.demo_rows = True, len(rows)
        self._dirty = True
        self.audit.event("demonstrations_loaded", rows=len(rows), skipped=len(skipped), vlwa_versions=sorted(versions))

    def _maybe_refresh(self) -> None:
        with self._lock:
            version, self._refresh_to = self._refresh_to, None
        st = self.state
        if version is None or version == st.trained_against:
            return
        old = st.trained_against
        stale = any((buf.column("model_version") != version).any() for buf in (self.online, self.prior) if len(buf))
        self.audit.event("vlwa_changed", old=old, new=version, refresh=self.refresher is not None and stale)
        if stale and self.refresher is not None:
            try:
                report = self.refresher.refresh([self.online, self.prior], version)
            except (InferenceError, StaleModelError) as exc:
                log.warning("refresh to VLWA v%d postponed: %s", version, exc)
                with self._lock:
                    self._refresh_to = self._refresh_to or version
                return
            self.metrics.refreshes.labels(report.mode).inc()
            self.metrics.refresh_seconds.observe(report.seconds)
            st.last_refresh = {
                "from": old, "to": version, "mode": report.mode, "relabelled": report.relabelled,
                "dropped": report.dropped, "stale": report.stale, "seconds": round(report.seconds, 3),
            }  # fmt: skip
        elif stale:  # nothing can relabel: stale rows must go
            for buf in (self.online, self.prior):
                if len(buf):
                    buf.keep(buf.column("model_version") == version)
        st.trained_against = version
        st.warmup_left = self.config.td3.warmup_updates
        st.refreshes += 1
        self._dirty = True
        self.audit.event(
            "refreshed", vlwa_version=version, warmup_updates=st.warmup_left, online_rows=len(self.online),
            prior_rows=len(self.prior), report=st.last_refresh,
        )  # fmt: skip

    def _train(self) -> int:
        cfg, st = self.config.td3, self.state
        if len(self.online) + len(self.prior) < cfg.learning_starts:
            return 0
        if not st.input_stats_set:
            self._set_input_stats()
        actor_before = self.td3.actor_updates
        n = 0
        while n < self.config.burst:
            warm = st.warmup_left > 0  # warm-up updates are free; the others spend the update-to-data budget
            if not warm and st.budget < 1.0:
                break
            self.last_losses = self.td3.update(to_batch(self._batch()), update_actor=not warm)
            if warm:
                st.warmup_left -= 1
            else:
                st.budget -= 1.0
            n += 1
        if n:
            self._dirty = True
            self.metrics.updates.labels("critic").inc(n)
            self.metrics.updates.labels("actor").inc(self.td3.actor_updates - actor_before)
        return n

    def _batch(self) -> dict[str, np.ndarray]:
        cfg = self.config.td3
        B = cfg.batch_size
        n_prior = round(B * cfg.prior_fraction) if len(self.prior) else 0
        if not len(self.online):
            n_prior = B
        parts = []
        if n_prior:
            parts.append(self.prior.sample(self._rng, n_prior))
        if B - n_prior:
            parts.append(self.online.sample(self._rng, B - n_prior))
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    def _set_input_stats(self) -> None:
        cols = [np.concatenate([b.column(k) for b in (self.online, self.prior) if len(b)]) for k in
                ("state", "embedding", "reference")]  # fmt: skip
        self.td3.set_input_stats(*cols)
        self.state.input_stats_set = True

    def _publish(self, why: str) -> None:
        st = self.state
        metrics = {
            "updates": float(self.td3.updates),
            "actor_updates": float(self.td3.actor_updates),
            "online_rows": float(len(self.online)),
            "prior_rows": float(len(self.prior)),
            **{k: float(v) for k, v in self.last_losses.items()},
        }
        data = DataSummary(
            episodes=len(set(self.online.text("episode_id"))),
            interventions=int(self.online.column("intervention").sum()) if len(self.online) else 0,
            notes=f"edge {self.config.edge_id}: {st.rollout_rows} rollout rows (interventions: rows), "
            f"{st.demo_rows} demonstration rows",
        )
        with torch.no_grad():
            manifest = self.publication.publish(self.td3.actor, st.trained_against, metrics, data)
        st.adapter_version = manifest.version
        st.published_at_actor_update = self.td3.actor_updates
        self._dirty = True
        self.audit.event("adapter_published", version=manifest.version, trained_against=st.trained_against, why=why)

    # ----- checkpoints and metrics ---------------------------------------------------------------

    def checkpoint(self) -> Path:
        t0 = time.perf_counter()
        tensors, td3_meta = self.td3.state_tensors()
        snap = Snapshot(
            tensors=tensors,
            buffers={"online": self.online.arrays(), "prior": self.prior.arrays()},
            state={"residual": to_dict(self.config.residual), "td3": td3_meta, "loop": self.state.model_dump()},
        )
        path = save_checkpoint(self.checkpoint_dir, snap)
        self.last_checkpoint = {
            "name": path.name, "online_rows": len(self.online), "prior_rows": len(self.prior),
            "adapter_version": self.state.adapter_version, "updates": self.td3.updates,
        }  # fmt: skip
        self._dirty = False
        self._last_checkpoint = time.monotonic()
        self.metrics.checkpoints.inc()
        self.metrics.checkpoint_seconds.observe(time.perf_counter() - t0)
        log.debug("checkpoint %s written", path)
        return path

    def _observe(self) -> None:
        m, st = self.metrics, self.state
        m.rows.labels("online").set(len(self.online))
        m.rows.labels("prior").set(len(self.prior))
        m.warmup_left.set(st.warmup_left)
        if st.adapter_version is not None:
            m.adapter_version.set(st.adapter_version)
        if st.trained_against is not None:
            m.trained_against.set(st.trained_against)
        losses = self.last_losses
        if "critic_loss" in losses:
            m.critic_loss.set(losses["critic_loss"])
            m.q.set(losses["q"])
        if "residual_rms" in losses:
            m.residual_rms.set(losses["residual_rms"])
