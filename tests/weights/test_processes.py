"""Weight sync with real processes: the weights service, node processes, SIGKILL, a redis-server restart."""

from __future__ import annotations

import contextlib
import hashlib
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import httpx
import pytest
import zenoh

from shared.runtime.redis_server import RedisServer
from shared.weights.follower import FollowerConfig, WeightFollower
from shared.weights.registry import WeightRegistry
from shared.wire import redis_client
from shared.wire.schemas.manifest import WeightManifest
from shared.wire.settings import RedisSettings

if TYPE_CHECKING:
    from conftest import Node, WeightsService

pytestmark = pytest.mark.slow

MakeService = Callable[..., "WeightsService"]
MakeNode = Callable[[], "Node"]


def _sha(blob: bytes) -> str:
    return hashlib.sha256(blob).hexdigest()


def test_versions_reach_a_node_process_and_a_rollback_follows(
    weights_service: MakeService, node: MakeNode, make_blob: Callable[..., bytes]
) -> None:
    svc = weights_service().start()
    n = node().start()
    blobs = {v: make_blob(300_000, seed=v) for v in (1, 2)}
    for v, blob in blobs.items():
        assert svc.publish(svc.upload(blob))["sequence"] == v
        loaded = n.wait_loaded(version=v, sequence=v)
        assert (loaded["sha256"], loaded["via"], loaded["source"]) == (_sha(blob), "announce", "zenoh")
        assert loaded["tensors"] == 1
    r = svc.http.post("/admin/weights/1/rollback")
    assert r.status_code == 200 and r.json()["sequence"] == 3
    back = n.wait_loaded(version=1, sequence=3)
    assert back["reason"] == "rollback" and back["sha256"] == _sha(blobs[1])
    assert n.events("failure") == []


def test_a_node_that_starts_after_a_publish_catches_up(
    weights_service: MakeService, node: MakeNode, make_blob: Callable[..., bytes]
) -> None:
    svc = weights_service().start()
    for seed in (1, 2):
        svc.publish(svc.upload(make_blob(100_000, seed=seed)))
    late = node().start()
    loaded = late.wait_loaded(version=2, sequence=2)
    assert loaded["via"] == "query"
    assert [e["version"] for e in late.events("loaded")] == [2]  # straight to the current one


def test_sigkill_mid_chunk_serving_never_loads_a_partial_blob(
    weights_service: MakeService,
    zenoh_client: Callable[[], zenoh.Session],
    redis_settings: RedisSettings,
    key: bytes,
    make_blob: Callable[..., bytes],
) -> None:
    svc = weights_service(chunk_bytes=16 * 1024).start()
    blob1, blob2 = make_blob(100_000, seed=1), make_blob(2_000_000, seed=2)
    handed_over: list[tuple[int, str]] = []
    killed = threading.Event()

    def load(m: WeightManifest, blob: bytes) -> None:
        handed_over.append((m.version, _sha(blob)))

    def kill_after_first_chunk(m: WeightManifest, done: int, total: int) -> None:
        if m.version == 2 and not killed.is_set():
            killed.set()
            svc.process.kill()  # SIGKILL while ~120 chunks are still to be served

    follower = WeightFollower(
        zenoh_client(),
        key,
        load,
        config=FollowerConfig(chunk_timeout_s=2.0, chunk_retries=1, resync_interval_s=None),
        on_progress=kill_after_first_chunk,
    ).start()
    svc.publish(svc.upload(blob1))
    svc.process.wait_until(lambda: len(handed_over) == 1, what="v1 loaded")
    v2 = svc.upload(blob2)
    with contextlib.suppress(httpx.TransportError):  # killed before it could answer
        svc.http.post(f"/admin/weights/{v2}/publish")
    deadline = time.monotonic() + 30
    while follower.counts["fetch_failed"] < 1:
        assert time.monotonic() < deadline, f"fetch never failed: {follower.counts}"
        time.sleep(0.02)
    assert killed.is_set() and not svc.process.alive()
    assert handed_over == [(1, _sha(blob1))]
    assert follower.loaded().manifest.version == 1  # type: ignore[union-attr]
    # Redis holds a consistent state: v2 current (its transaction committed before the announcement).
    registry = WeightRegistry(redis_client.connect(redis_settings), key)
    assert registry.check("vlwa", svc.store) == []
    assert registry.current("vlwa").version == 2  # type: ignore[union-attr]
    # Restarted, the service re-announces v2, and the node now gets all of it, verified.
    svc.start()
    deadline = time.monotonic() + 30
    while len(handed_over) < 2:
        assert time.monotonic() < deadline, f"v2 never loaded after restart: {follower.counts}"
        time.sleep(0.02)
    assert handed_over[1] == (2, _sha(blob2))
    blob3 = make_blob(50_000, seed=3)
    assert svc.publish(svc.upload(blob3))["sequence"] == 3
    deadline = time.monotonic() + 30
    while len(handed_over) < 3:
        assert time.monotonic() < deadline, "v3 never loaded"
        time.sleep(0.02)
    assert handed_over[2] == (3, _sha(blob3))
    follower.close()


def test_sigkill_while_storing_the_blob_leaves_a_consistent_registry(
    weights_service: MakeService,
    node: MakeNode,
    redis_settings: RedisSettings,
    key: bytes,
    make_blob: Callable[..., bytes],
) -> None:
    svc = weights_service().start()
    n = node().start()
    svc.publish(svc.upload(make_blob(10_000, seed=1)))
    n.wait_loaded(version=1, sequence=1)
    tmp_dir = svc.data_dir / "artifacts" / "tmp" / "central-0"
    # Big enough that writing it takes far longer than one poll: the .part file lives only while it is written.
    big = make_blob(256 << 20, seed=2)
    upload = threading.Thread(
        target=lambda: _ignore_transport_errors(lambda: svc.http.post("/admin/weights/candidates", content=big))
    )
    upload.start()
    deadline = time.monotonic() + 60
    while not any(tmp_dir.glob("*.part")):
        assert upload.is_alive(), "the upload was stored before its blob was seen being written"
        assert time.monotonic() < deadline and svc.process.alive(), "the blob was never written"
        time.sleep(0.001)
    svc.process.kill()  # SIGKILL mid-write of the blob, before any manifest
    upload.join(timeout=30)
    assert not svc.store.has(_sha(big))  # a partial blob is never visible under its name
    # The other crash window, killed right after the blob's rename but before its manifest, leaves an orphan:
    orphan = make_blob(10_000, seed=3)
    svc.store.put(orphan)
    svc.start()
    assert not any(tmp_dir.glob("*.part"))  # cleaned at start
    registry = WeightRegistry(redis_client.connect(redis_settings), key)
    assert registry.check("vlwa", svc.store) == []
    assert [(m.version, m.status) for m in registry.versions("vlwa")] == [(1, "published")]
    # The next publish works (the orphan's bytes uploaded again simply become version 2).
    assert svc.publish(svc.upload(orphan))["version"] == 2
    assert n.wait_loaded(version=2, sequence=2)["sha256"] == _sha(orphan)
    assert [e["version"] for e in n.events("loaded")] == [1, 2]


def _ignore_transport_errors(call: Callable[[], object]) -> None:
    with contextlib.suppress(httpx.TransportError):
        call()


def test_redis_restart_loses_no_manifest(
    weights_service: MakeService, node: MakeNode, redis_server: RedisServer, make_blob: Callable[..., bytes]
) -> None:
    svc = weights_service().start()
    n = node().start()
    for seed in (1, 2):
        svc.publish(svc.upload(make_blob(20_000, seed=seed)))
    before = svc.versions()
    redis_server.restart()  # SIGKILL and start again from the AOF (appendfsync always)
    assert svc.versions() == before
    assert svc.publish(svc.upload(make_blob(20_000, seed=3))) | {"at": None} == {
        "name": "vlwa", "version": 3, "sequence": 3, "reason": "publish", "at": None,
    }  # fmt: skip
    n.wait_loaded(version=3, sequence=3)


def test_admin_routes_refuse_a_missing_token_on_the_service(
    weights_service: MakeService, make_blob: Callable[..., bytes]
) -> None:
    svc = weights_service().start()
    svc.publish(svc.upload(make_blob(1000, seed=1)))
    before = svc.versions()
    anonymous = httpx.Client(base_url=str(svc.http.base_url), timeout=10)
    assert anonymous.post("/admin/weights/candidates", content=make_blob(1000, seed=2)).status_code == 401
    assert anonymous.post("/admin/weights/1/rollback").status_code == 401
    assert anonymous.post("/admin/weights/1/publish").status_code == 401
    anonymous.close()
    assert svc.versions() == before
    assert len(list(svc.store.shas())) == 1
