"""Everything one running edge actor holds, wired together; `start` / `close` are what the app's lifespan calls.

Start-up order: the learner restores its last checkpoint (buffers, actor-critic, counters) and adopts
the newest published adapter; the adapter publisher re-announces the current version (or, on a fresh
edge, the zero residual becomes version 1), so the inference service can apply it before the first
rollout asks; then the learner thread, the VLWA follower (a version change triggers the refresh), the
intake subscriptions and the heartbeats start. `close` stops intake first and writes a final checkpoint.
"""

from __future__ import annotations

import logging
import threading
from datetime import UTC, datetime

import redis
import torch
import zenoh

from services.edge_actor.adapters import AdapterPublication
from services.edge_actor.audit import AuditLog
from services.edge_actor.envs import EnvTable, EpisodeRecord
from services.edge_actor.forwarder import Forwarder, SegmentTracker
from services.edge_actor.gating import PhaseGate
from services.edge_actor.intake import Intake
from services.edge_actor.labels import Labeler
from services.edge_actor.learner import InnerLoop, LoopConfig
from services.edge_actor.metrics import Metrics
from services.edge_actor.operator import Operator
from services.edge_actor.refresh import Refresher
from services.edge_actor.replay import Row
from services.edge_actor.settings import EdgeSettings
from shared.runtime.heartbeats import Heartbeats
from shared.weights.follower import FollowerConfig, Loaded, WeightFollower
from shared.wire import redis_client
from shared.wire.inference_client import InferenceClient
from shared.wire.schemas.heartbeat import Heartbeat
from shared.wire.schemas.manifest import WeightManifest
from shared.wire.schemas.transition import EpisodeSummary, Transition
from shared.wire.settings import RedisSettings
from shared.wire.transport import open_session

log = logging.getLogger(__name__)
ROLE = "edge_actor"

_SUMMARY_RETRIES = 40
_SUMMARY_RETRY_S = 0.25


class EdgeRuntime:
    def __init__(self, settings: EdgeSettings) -> None:
        secrets = settings.secrets
        if secrets.manifest_key is None or not secrets.manifest_key.get_secret_value():
            raise RuntimeError("TANDEM_MANIFEST_KEY is not set: the edge signs adapters and verifies VLWA manifests")
        if secrets.operator_token is None or not secrets.operator_token.get_secret_value():
            raise RuntimeError("TANDEM_OPERATOR_TOKEN is not set: the operator API authenticates every change")
        self.settings = settings
        self._key = secrets.manifest_key.get_secret_value().encode()
        self.metrics = Metrics()
        self.gate = PhaseGate.of(settings.gate_phases)
        self.envs = EnvTable(stale_s=settings.env_stale_s)
        self.segments = SegmentTracker()
        self.ready = False
        self.session: zenoh.Session | None = None
        self.redis: redis.Redis | None = None
        self._forward_redis: redis.Redis | None = None
        self.loop: InnerLoop | None = None
        self.operator: Operator | None = None
        self.forwarder: Forwarder | None = None
        self.audit: AuditLog | None = None
        self.intake: Intake | None = None
        self._follower: WeightFollower | None = None
        self._heartbeats: Heartbeats | None = None
        self._publication: AdapterPublication | None = None
        self._labeler_client: InferenceClient | None = None

    # ----- lifecycle -----------------------------------------------------------------------------

    def start(self) -> None:
        s = self.settings
        torch.set_num_threads(1)  # small networks: more threads only contend with the co-located services
        self.session = open_session(s.zenoh)
        self.redis = redis_client.connect(s.redis)
        if s.forward_redis_url is not None:
            self._forward_redis = redis_client.connect(RedisSettings(url=s.forward_redis_url))
        self.audit = audit = AuditLog(self.redis, s.node_id)
        self.forwarder = Forwarder(
            self._forward_redis or self.redis, s.data_dir / "outbox", s.recordings_dir, mode=s.forward_mode,
            recording_wait_s=s.forward_recording_wait_s,
        ).start()  # fmt: skip
        self._labeler_client = InferenceClient(s.inference_url, timeout_s=30.0, retry_for_s=30.0)
        labeler = Labeler(self._labeler_client, client_id=f"{s.node_id}-labeler", noise_scale=s.label_noise_scale)
        self._publication = AdapterPublication(self.session, self.redis, s.data_dir / "artifacts", self._key, s.node_id)
        config = LoopConfig(
            edge_id=s.node_id, residual=s.residual, td3=s.td3, gate=self.gate, online_capacity=s.online_capacity,
            prior_capacity=s.prior_capacity, publish_every=s.publish_every,
            checkpoint_interval_s=s.checkpoint_interval_s, demos_dir=s.demos_dir, demo_stride=s.demo_stride,
            max_demo_episodes=s.max_demo_episodes, seed=s.seed,
        )  # fmt: skip
        refresher = Refresher(labeler, s.refresh_mode, s.refresh_max_staleness)
        self.loop = InnerLoop(
            config, publication=self._publication, labeler=labeler, refresher=refresher,
            audit=audit, metrics=self.metrics, checkpoint_dir=s.data_dir / "checkpoints",
        )  # fmt: skip
        self.loop.restore()
        self._publication.start()
        self.loop.ensure_published()
        self.loop.start()
        self.operator = Operator(
            self.session, s.node_id, envs=self.envs, audit=audit, forwarder=self.forwarder, metrics=self.metrics
        )
        self._follower = WeightFollower(
            self.session, self._key, self._vlwa_weights, kind="vlwa",
            config=FollowerConfig(resync_interval_s=s.weights_resync_s), on_loaded=self._vlwa_loaded,
            name=f"{s.node_id}-vlwa",
        ).start()  # fmt: skip
        self.intake = Intake(
            self.session, s.node_id, s.residual, self.gate, s.recordings_dir,
            on_transition=self._on_transition, on_summary=self._on_summary,
        )  # fmt: skip
        self._heartbeats = Heartbeats(self.session, ROLE, s.node_id, self.heartbeat, s.heartbeat_interval_s)
        self.ready = True
        log.info("edge %s ready: gate %s, refresh %s", s.node_id, sorted(self.gate.phases), s.refresh_mode)

    def close(self) -> None:
        self.ready = False
        for part in (self.intake, self._follower):
            if part is not None:
                part.close()
        if self._heartbeats is not None:
            self._heartbeats.close()
        if self.loop is not None:
            self.loop.close()  # writes the final checkpoint
        if self.forwarder is not None:
            self.forwarder.close()
        if self._publication is not None:
            self._publication.close()
        if self._labeler_client is not None:
            self._labeler_client.close()
        if self.session is not None:
            self.session.close()
        for client in (self.redis, self._forward_redis):
            if client is not None:
                client.close()

    # ----- callbacks (Zenoh threads: quick) ------------------------------------------------------

    def _on_transition(self, t: Transition, row: Row) -> None:
        self.envs.observe(t)
        self.segments.observe(t)
        assert self.loop is not None
        self.loop.submit(row)

    def _on_summary(self, s: EpisodeSummary, attempt: int = 0) -> None:
        # Summaries and transitions travel on different keys: the episode's last transitions may still be on
        # their way. The summary counts the intervention segments, so wait (briefly) until all are in.
        if s.interventions > self.segments.count(s.episode_id) and attempt < _SUMMARY_RETRIES:
            timer = threading.Timer(_SUMMARY_RETRY_S, self._on_summary, args=(s, attempt + 1))
            timer.daemon = True
            timer.start()
            return
        segments = self.segments.pop(s.episode_id)
        success = s.success and s.complete  # a cut-short episode never counts as a success
        assert self.forwarder is not None
        queued = self.forwarder.submit(s, success, segments)
        self.envs.finish(EpisodeRecord(summary=s, segments=segments, forwarded=queued))
        outcome = "incomplete" if not s.complete else "success" if success else "failure"
        self.metrics.episodes.labels(outcome).inc()
        rates = self.envs.rates(self.settings.stats_window)
        self.metrics.success_rate.set(rates.success)
        self.metrics.intervention_rate.set(rates.interventions)

    def _vlwa_weights(self, manifest: WeightManifest, blob: bytes) -> None:
        """The edge does not run the VLWA: a verified announcement only says which version now serves."""

    def _vlwa_loaded(self, loaded: Loaded) -> None:
        assert self.loop is not None
        self.loop.request_refresh(loaded.manifest.version)

    # ----- reporting -----------------------------------------------------------------------------

    def heartbeat(self) -> Heartbeat:
        assert self.loop is not None and self.forwarder is not None
        st = self.loop.state
        # Over the episodes of the VLWA version now served only, so each version's rates are its own.
        rates = self.envs.rates(self.settings.stats_window, model_version=st.trained_against)
        self.metrics.forward_pending.set(self.forwarder.pending)
        return Heartbeat(
            role=ROLE,
            node_id=self.settings.node_id,
            sent_at=datetime.now(UTC),
            vlwa_version=st.trained_against,
            residual_versions={} if st.adapter_version is None else {self.settings.node_id: st.adapter_version},
            url=self.settings.url,
            stats={
                "success_rate": rates.success,
                "intervention_rate": rates.interventions,
                "autonomous_rate": rates.autonomous,
                "episodes": float(rates.episodes),
                "online_rows": float(len(self.loop.online)),
                "prior_rows": float(len(self.loop.prior)),
                "updates": float(self.loop.td3.updates),
                "warmup_left": float(st.warmup_left),
                "forward_pending": float(self.forwarder.pending),
            },
        )
