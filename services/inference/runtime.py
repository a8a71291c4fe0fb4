"""Everything one running inference service holds: the model slot, the batcher, weight followers, presence.

`Runtime.start` / `close` are what the app's lifespan calls. Start-up order matters for a restarted
node: HTTP answers at once (readyz 503), the weight followers ask for the currently announced version
and, if there is one, it is loaded before anything is served; only without one (or after
`startup_wait_s`) does the start-up policy (checkpoint or random init) serve.

Every torch call of the service runs on the batcher's one thread (`on_policy_thread`): building and
smoke-testing new weights too, between batches. With more than one torch thread, OpenMP gives each
thread that has run parallel work a team of its own, and while two teams exist on a machine with no
spare core it stops letting idle workers spin: measured on 2 cores with 2 torch threads, a service
whose weight follower had built its standby policies answered one client in 58.9 ms instead of 15.2 ms,
and 16 clients at 100.9 instead of 189.1 req/s, until it restarted (benchmarks/act_latency.py, the
"after the swaps" line, on the code before this rule).
"""

from __future__ import annotations

import asyncio
import functools
import itertools
import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime
from typing import TypeVar

import torch
import zenoh

from services.inference.batcher import Batcher
from services.inference.metrics import Metrics
from services.inference.serving import Job, ModelSlot, ServedChunk, run_batch
from services.inference.settings import InferenceSettings
from services.inference.weights import WeightIntake, startup_policy
from shared.runtime.heartbeats import Heartbeats
from shared.weights.artifacts import ArtifactStore
from shared.weights.follower import FollowerConfig, WeightFollower
from shared.wire import keys
from shared.wire.schemas.heartbeat import Heartbeat
from shared.wire.transport import open_session

log = logging.getLogger(__name__)
ROLE = "inference"
T = TypeVar("T")


class Runtime:
    def __init__(self, settings: InferenceSettings) -> None:
        secret = settings.secrets.manifest_key
        if secret is None or not secret.get_secret_value():
            raise RuntimeError("TANDEM_MANIFEST_KEY is not set: the inference service verifies every weight manifest")
        self.settings = settings
        self._key = secret.get_secret_value().encode()
        self.metrics = Metrics()
        self.slot = ModelSlot()
        self.batcher: Batcher[Job, ServedChunk] = Batcher(
            self._run_batch,
            max_batch=settings.max_batch,
            max_wait_s=settings.max_wait_ms / 1000,
            on_batch=self._observe_batch,
        )
        self.intake = WeightIntake(self.slot, self.metrics, self.on_policy_thread, loader_nice=settings.loader_nice)
        self.decode_pool = ThreadPoolExecutor(settings.decode_threads, thread_name_prefix="decode")
        self.requests = 0
        self._batch_ids = itertools.count(1)
        self.started_at = time.time()
        self.session: zenoh.Session | None = None
        self.followers: dict[str, WeightFollower] = {}
        self._heartbeats: Heartbeats | None = None
        self._closing = threading.Event()
        self._startup: threading.Thread | None = None

    # ----- lifecycle -----------------------------------------------------------------------------

    async def start(self) -> None:
        s = self.settings
        self.batcher.start()
        if s.torch_threads is not None:
            await asyncio.wrap_future(self.batcher.call(functools.partial(torch.set_num_threads, s.torch_threads)))
        self.session = await asyncio.to_thread(open_session, s.zenoh)
        if s.checkpoint is not None:
            start = functools.partial(startup_policy, s.checkpoint, s.random_seed)
            self.slot.serve(await asyncio.wrap_future(self.batcher.call(start)))
            self._observe_served()
        self._heartbeats = Heartbeats(self.session, ROLE, s.node_id, self.heartbeat, s.heartbeat_interval_s)
        self._startup = threading.Thread(target=self._follow_weights, name="weights-startup", daemon=True)
        self._startup.start()

    async def close(self) -> None:
        self._closing.set()
        self.intake.close()  # a start-up wait for weights ends now
        if self._startup is not None:
            await asyncio.to_thread(self._startup.join, 15)
        for follower in self.followers.values():
            await asyncio.to_thread(follower.close)
        if self._heartbeats is not None:
            self._heartbeats.close()
        await self.batcher.stop()
        self.decode_pool.shutdown(wait=False, cancel_futures=True)
        if self.session is not None:
            self.session.close()

    def _follow_weights(self) -> None:
        s, session = self.settings, self.session
        assert session is not None
        rate = None if s.weights_fetch_mb_s is None else s.weights_fetch_mb_s * 1e6
        config = FollowerConfig(
            chunk_timeout_s=s.chunk_timeout_s, resync_interval_s=s.weights_resync_s, max_bytes_per_s=rate
        )
        store = None if s.artifact_dir is None else ArtifactStore(s.artifact_dir, writer=s.node_id)
        intake = self.intake
        try:
            adapters = WeightFollower(
                session, self._key, intake.load_adapter, key_expr=keys.ADAPTERS_ALL, kind="residual", config=config,
                on_loaded=intake.on_loaded, on_failure=intake.on_failure("residual"), name=f"{s.node_id}-adapters",
            )  # fmt: skip
            vlwa = WeightFollower(
                session, self._key, intake.load_vlwa, store=store, config=config, on_loaded=intake.on_loaded,
                on_failure=intake.on_failure("vlwa"), name=f"{s.node_id}-vlwa",
            )  # fmt: skip
            if self._closing.is_set():
                return
            self.followers["adapters"] = adapters.start()
            self.followers["vlwa"] = vlwa.start()
            # start() catches up but does not say whether anything is announced; asking again does
            # (a repeat of an announcement is ignored as a duplicate).
            replies = vlwa.catch_up()
        except Exception:
            log.exception("weight followers failed to start; serving the start-up policy only")
            replies = 0
        if replies and not intake.wait_settled("vlwa", s.startup_wait_s):
            log.warning("the announced version did not load within %.0f s", s.startup_wait_s)
        if self._closing.is_set():
            return
        if self.slot.served is None:
            if self.slot.serve_if_empty(self.on_policy_thread(functools.partial(startup_policy, None, s.random_seed))):
                log.warning("no VLWA version announced: serving a random init (version 0) until one is")
            self._observe_served()

    # ----- serving -------------------------------------------------------------------------------

    def on_policy_thread(self, fn: Callable[[], T]) -> T:
        """Run `fn` on the batch thread between batches and wait for it (from any thread but that one)."""
        return self.batcher.call(fn).result()

    def _run_batch(self, jobs: list[Job]) -> list[ServedChunk | Exception]:
        served = self.slot.served
        if served is None:  # cannot happen: requests are refused with 503 until a model serves
            return [RuntimeError("no model")] * len(jobs)
        return run_batch(served, self.slot.adapters, jobs, batch_id=next(self._batch_ids))

    def _observe_batch(self, size: int, seconds: float) -> None:
        self.metrics.batch_size.observe(size)
        self.metrics.batch_seconds.observe(seconds)

    def _observe_served(self) -> None:
        served = self.slot.served
        if served is not None:
            self.metrics.served_version.set(served.version)

    def heartbeat(self) -> Heartbeat:
        served = self.slot.served
        return Heartbeat(
            role=ROLE,
            node_id=self.settings.node_id,
            sent_at=datetime.now(UTC),
            vlwa_version=None if served is None else served.version,
            residual_versions={name: a.version for name, a in self.slot.adapters.items()},
            url=self.settings.url,
            stats={"requests": float(self.requests), "queued": float(self.batcher.queued)},
        )
