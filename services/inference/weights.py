"""Versioned weights into the model slot: the start-up policy, announced VLWA versions, residual adapters.

`WeightFollower` (shared.weights.follower) does the fetching and all the checks (signatures, sequence, sha256)
on its own worker thread and hands over verified bytes. Here they are unpacked on that thread; the
standby policy is built, smoke-tested on one dummy request per embodiment and swapped in on the batch
thread, in steps that batches run between (the service runs every torch call on that thread: see
`runtime`). Anything that fails on the way leaves the current version serving; the follower counts
and logs it, and `on_failure` counts it in this app's metrics too.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import os
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Literal, TypeVar

import numpy as np

from services.inference.metrics import Metrics
from services.inference.serving import Adapter, ModelSlot, Served
from shared.core.embodiments import EMBODIMENTS
from shared.vlwa import PolicyRequest, VLWAPolicy
from shared.vlwa.residual import from_blob
from shared.weights.artifacts import read_bundle
from shared.weights.follower import Loaded
from shared.wire.schemas.manifest import WeightManifest

log = logging.getLogger(__name__)

Kind = Literal["vlwa", "residual"]
T = TypeVar("T")
OnPolicyThread = Callable[[Callable[[], T]], T]
"""Runs a function on the batch thread between batches and returns its result (`Runtime.on_policy_thread`)."""


SMOKE_FLOW_STEPS = 2
"""Integration steps of the smoke test: every weight takes part in any step, and fewer steps cost less CPU
while a swap shares the cores with serving."""


def smoke_test(policy: VLWAPolicy, embodiments: Iterable[str] = EMBODIMENTS) -> None:
    """One chunk per embodiment on blank views, then one real-time-chunking chunk inpainted onto the first; raises
    unless every output is finite and of the right shape and the frozen step came back. The guided chunk also
    warms up the autograd path RTC requests take (unwarmed, the first one took over half a second here)."""
    size = policy.config.vlm.vision.image_size
    blank = np.zeros((size, size, 3), np.uint8)
    requests = [
        PolicyRequest(dict.fromkeys(EMBODIMENTS[n].views, blank), "smoke test", np.zeros(EMBODIMENTS[n].native_dim), n)
        for n in embodiments
    ]
    results = policy.act_batch(requests, steps=SMOKE_FLOW_STEPS)
    if requests:
        guided = dataclasses.replace(requests[0], prefix=results[0].native[1:], delay=1)
        requests.append(guided)
        results += policy.act_batch([guided], steps=SMOKE_FLOW_STEPS)
        if not np.allclose(results[-1].native[0], results[0].native[1], atol=1e-4):
            raise ValueError("smoke test: the real-time chunking prefix was not reproduced")
    for req, res in zip(requests, results, strict=True):
        H, d = policy.config.expert.horizon, EMBODIMENTS[req.embodiment].native_dim
        if res.native.shape != (H, d) or not (np.isfinite(res.native).all() and np.isfinite(res.canonical).all()):
            raise ValueError(f"smoke test: {req.embodiment} chunk is not finite ({H}, {d})")


def startup_policy(checkpoint: Path | None, seed: int) -> Served:
    """The policy served before any announcement: `checkpoint`, else a random init of the same architecture."""
    if checkpoint is None:
        policy = VLWAPolicy.random_init(seed=seed)
        smoke_test(policy)  # not to test it: to warm up its paths before the first request
        return Served(policy, 0, "random_init", time.time())
    policy = VLWAPolicy.load(checkpoint)
    smoke_test(policy)
    # A trainer's checkpoint names its version; anything that is not a number counts as version 0.
    label = policy.info.version
    return Served(policy, int(label) if label.isdigit() else 0, "checkpoint", time.time())


class WeightIntake:
    """The follower callbacks of one app: VLWA versions and residual adapters into `slot`."""

    def __init__(
        self,
        slot: ModelSlot,
        metrics: Metrics,
        on_policy_thread: OnPolicyThread,
        *,
        loader_nice: int = 0,
    ) -> None:
        self.slot = slot
        self.on_policy_thread = on_policy_thread
        self.loader_nice = loader_nice
        self.metrics = metrics
        self.failures: list[str] = []
        self._lock = threading.Lock()
        self._events = threading.Condition(self._lock)
        self._settled: Counter[str] = Counter()  # announcements loaded or failed, for the start-up wait
        self._closed = False

    def load_vlwa(self, manifest: WeightManifest, blob: bytes) -> None:
        if self.loader_nice:
            # Serving keeps the cores while the blob is fetched and unpacked (Linux niceness is per
            # thread; this one only does that).
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), self.loader_nice)
        t0 = time.perf_counter()
        # The follower has checked the whole blob against the signed manifest: no per-file hashes.
        files = read_bundle(blob, check_files=False)
        # Each step is a call of its own on the batch thread, so batches run between them: a swap
        # holds up any one batch by its longest step (building the networks), not by all of them.
        run = self.on_policy_thread
        networks = run(functools.partial(VLWAPolicy.networks_for, files))
        policy = run(functools.partial(VLWAPolicy.from_files, files, networks=networks))
        for name in EMBODIMENTS:
            run(functools.partial(smoke_test, policy, [name]))
        served = Served(policy, manifest.version, "announced", time.time(), manifest)
        previous = run(functools.partial(self.slot.serve, served))
        self.metrics.served_version.set(manifest.version)
        self.metrics.swaps.labels("vlwa").inc()
        log.info(
            "serving VLWA v%d (was v%s), loaded in %.0f ms",
            manifest.version, None if previous is None else previous.version, (time.perf_counter() - t0) * 1000,
        )  # fmt: skip

    def load_adapter(self, manifest: WeightManifest, blob: bytes) -> None:
        def build_add() -> None:
            adapter = Adapter(from_blob(blob), manifest.version, manifest.trained_against, time.time())
            self.slot.add_adapter(manifest.name, adapter)

        self.on_policy_thread(build_add)
        self.metrics.swaps.labels("residual").inc()
        log.info("residual adapter %s v%d loaded", manifest.name, manifest.version)

    def on_loaded(self, loaded: Loaded) -> None:
        self._settle(loaded.manifest.kind)

    def on_failure(self, kind: Kind) -> Callable[[str, str], None]:
        """The follower's `on_failure` for lineages of `kind`."""

        def failed(outcome: str, message: str) -> None:
            self.metrics.weight_failures.labels(kind, outcome).inc()
            with self._lock:
                self.failures = [*self.failures[-9:], f"{kind}: {outcome}: {message}"]
            self._settle(kind)

        return failed

    def _settle(self, kind: Kind) -> None:
        with self._events:
            self._settled[kind] += 1
            self._events.notify_all()

    def wait_settled(self, kind: Kind, timeout_s: float) -> bool:
        """Wait until an announcement of `kind` has been loaded or has failed (or `close` is called)."""
        with self._events:
            return self._events.wait_for(lambda: self._settled[kind] > 0 or self._closed, timeout_s)

    def close(self) -> None:
        with self._events:
            self._closed = True
            self._events.notify_all()
