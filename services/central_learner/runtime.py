"""Everything one running central learner holds, started and stopped by the app's lifespan.

Start-up order: Zenoh session and Redis; the node table (so it sees this process's own announcements);
the weight publisher (cleans up after a crash, serves blobs, re-announces the current version); the
initial checkpoint as version 1 when the registry has none; the episode store and the stream intake;
the outer loop; presence and heartbeats.
"""

from __future__ import annotations

import logging
import threading
from datetime import UTC, datetime

import redis
import torch
import zenoh

from services.central_learner.dataset import (
    AggregatedDataset,
    SourceEpisode,
    post_training_from_dir,
    post_training_from_manifest,
)
from services.central_learner.finetune import FinetuneJob
from services.central_learner.intake import EpisodeIntake, EpisodeStore
from services.central_learner.metrics import Metrics
from services.central_learner.nodes import NodeTable
from services.central_learner.outer_loop import Evaluate, Finetune, OuterLoop, ScoreBook
from services.central_learner.settings import CentralSettings
from shared.evaluation.outer import HarnessEvaluate, suite_name
from shared.weights.artifacts import ArtifactStore, bundle
from shared.weights.publisher import WeightPublisher
from shared.weights.registry import WeightRegistry
from shared.wire import keys, redis_client
from shared.wire.schemas.heartbeat import Heartbeat
from shared.wire.schemas.manifest import DataSummary
from shared.wire.transport import Presence, open_session, publish

log = logging.getLogger(__name__)

ROLE = "central_learner"


class CentralRuntime:
    def __init__(
        self, settings: CentralSettings, *, finetune: Finetune | None = None, evaluate: Evaluate | None = None
    ) -> None:
        secret = settings.secrets.manifest_key
        if secret is None or not secret.get_secret_value():
            raise RuntimeError("TANDEM_MANIFEST_KEY is not set: the central learner signs every manifest")
        self.settings = settings
        self._key = secret.get_secret_value().encode()
        self.metrics = Metrics()
        self._finetune = finetune or FinetuneJob(settings.finetune)
        ev = settings.evaluation
        self._evaluate = evaluate or HarnessEvaluate(
            suites=((ev.task, ev.split), *((task, ev.guard_split) for task in ev.guard_tasks)),
            embodiment=ev.embodiment,
            chunk_steps=ev.chunk_steps,
            max_steps=ev.max_steps,
        )
        self.session: zenoh.Session | None = None
        self.redis: redis.Redis | None = None
        self.publisher: WeightPublisher | None = None
        self.nodes: NodeTable | None = None
        self.episodes: EpisodeStore | None = None
        self.intake: EpisodeIntake | None = None
        self.outer_loop: OuterLoop | None = None
        self.scores: ScoreBook | None = None
        self.dataset: AggregatedDataset | None = None
        self._presence: Presence | None = None
        self.started = False
        self._stop = threading.Event()
        self._heartbeat_thread: threading.Thread | None = None

    def start(self) -> None:
        s = self.settings
        torch.set_num_threads(s.torch_threads)
        self.session = open_session(s.zenoh)
        self.redis = redis_client.connect(s.redis)
        self.nodes = NodeTable(self.session, self._key, self.metrics, client=self.redis, stale_s=s.node_stale_s)
        self.nodes.start()
        self.publisher = WeightPublisher(
            self.session,
            WeightRegistry(self.redis, self._key),
            ArtifactStore(s.artifact_root, writer=s.node_id),
            self._key,
            chunk_size=s.weights_chunk_bytes,
            inline_max_bytes=s.weights_inline_max_bytes,
        )
        self.publisher.start()
        self._publish_initial()
        self.episodes = EpisodeStore(s.episodes_dir)
        self.intake = EpisodeIntake(
            self.redis, self.episodes, s.node_id, self.metrics, block_ms=s.intake_block_ms,
            claim_idle_ms=s.intake_claim_idle_ms, on_stored=lambda _: self._count_dataset(),
        ).start()  # fmt: skip
        self.scores = ScoreBook(self.redis)
        self.dataset = AggregatedDataset(self._post_training(), s.mixing.as_dict())
        self._count_dataset()
        target = suite_name(s.evaluation.task, s.evaluation.split)  # the first suite of the default evaluation
        self.outer_loop = OuterLoop(
            self.publisher, self.episodes, self.dataset, self.scores, self.metrics, config=s.outer_loop,
            finetune=self._finetune, evaluate=self._evaluate, seeds=s.evaluation.seeds, work_dir=s.data_dir,
            samples=s.finetune.samples, seed=s.finetune.seed, targets=(target,),
        ).start()  # fmt: skip
        self._presence = Presence(self.session, ROLE, s.node_id)
        self._heartbeat_thread = threading.Thread(target=self._heartbeats, name="heartbeat", daemon=True)
        self._heartbeat_thread.start()
        self.started = True
        log.info("central learner %s started (data in %s)", s.node_id, s.data_dir)

    def close(self) -> None:
        self._stop.set()
        if self.outer_loop is not None:
            self.outer_loop.close()
        if self.intake is not None:
            self.intake.close()
        if self._heartbeat_thread is not None:
            self._heartbeat_thread.join(timeout=5)
        if self._presence is not None:
            self._presence.close()
        if self.nodes is not None:
            self.nodes.close()
        if self.publisher is not None:
            self.publisher.close()
        if self.session is not None:
            self.session.close()

    # ----- pieces ---------------------------------------------------------------------------------

    def _publish_initial(self) -> None:
        path = self.settings.initial_checkpoint
        assert self.publisher is not None
        if path is None or self.publisher.registry.current(self.publisher.name) is not None:
            return
        if not path.is_dir():
            raise FileNotFoundError(f"initial_checkpoint {path} is not a policy directory")
        ann = self.publisher.publish_blob(bundle(path), data=DataSummary(notes=f"initial checkpoint {path.name}"))
        log.info("published the initial checkpoint %s as v%d", path, ann.manifest.version)

    def _post_training(self) -> list[SourceEpisode]:
        s = self.settings
        items: list[SourceEpisode] = []
        if s.post_training_manifest is not None:
            items += post_training_from_manifest(s.post_training_manifest)
        if s.post_training_dir is not None:
            items += post_training_from_dir(s.post_training_dir)
        log.info("post-training data: %d episodes", len(items))
        return items

    def _count_dataset(self) -> None:
        if self.episodes is None or self.dataset is None:
            return
        records = self.episodes.records()
        self.metrics.dataset.labels("post_training").set(len(self.dataset.post_training))
        self.metrics.dataset.labels("rollouts").set(sum(r.success for r in records))
        self.metrics.dataset.labels("interventions").set(sum(bool(r.segments) for r in records))

    def current_version(self) -> int | None:
        if self.publisher is None:
            return None
        ann = self.publisher.current
        return None if ann is None else ann.manifest.version

    def heartbeat(self) -> Heartbeat:
        version = self.current_version()
        if version is not None:
            self.metrics.current_version.set(version)
        episodes = 0 if self.episodes is None else len(self.episodes)
        return Heartbeat(
            role=ROLE, node_id=self.settings.node_id, sent_at=datetime.now(UTC), vlwa_version=version,
            url=f"http://{self.settings.host}:{self.settings.port}", stats={"episodes": float(episodes)},
        )  # fmt: skip

    def _heartbeats(self) -> None:
        assert self.session is not None
        key = keys.heartbeat(ROLE, self.settings.node_id)
        while True:
            try:
                publish(self.session, key, self.heartbeat(), block=False)
            except Exception:  # best effort: the next heartbeat may get through
                log.exception("heartbeat failed")
            if self._stop.wait(self.settings.heartbeat_interval_s):
                return

    def ready(self) -> tuple[bool, str]:
        """(ready, why not): Redis answers and the intake is not stuck on an error."""
        if not self.started or self.redis is None or self.intake is None:
            return False, "starting"
        try:
            self.redis.ping()
        except redis.RedisError as exc:
            return False, f"redis: {exc}"
        if self.intake.last_error is not None:
            return False, f"episode intake: {self.intake.last_error}"
        return True, "ok"
