"""Publisher and follower across a real Zenoh router and redis-server, in one process (two sessions).

The cross-process and crash scenarios are in test_processes.py; here are the checks a node makes.
"""

from __future__ import annotations

import hashlib
import threading
import time
from typing import TYPE_CHECKING, Any

import pytest

from shared.weights.artifacts import ArtifactStore, CorruptBlobError
from shared.weights.follower import FollowerConfig, WeightFollower
from shared.weights.publisher import WeightPublisher
from shared.wire import keys
from shared.wire.schemas.manifest import WeightManifest
from shared.wire.signing import sign, sign_announcement
from shared.wire.transport import publish

if TYPE_CHECKING:
    from conftest import SyncWorld  # the `world` fixture's type


class Recorder:
    """What a node's loader saw: every (version, blob sha) handed over, checked independently."""

    def __init__(self, fail_on: int | None = None) -> None:
        self.loads: list[tuple[int, str]] = []
        self.fail_on = fail_on
        self.lock = threading.Lock()

    def __call__(self, manifest: WeightManifest, blob: bytes) -> None:
        sha = hashlib.sha256(blob).hexdigest()
        assert sha == manifest.sha256 and len(blob) == manifest.size
        if manifest.version == self.fail_on:
            raise RuntimeError("out of memory while loading")
        with self.lock:
            self.loads.append((manifest.version, sha))

    @property
    def versions(self) -> list[int]:
        with self.lock:
            return [v for v, _ in self.loads]


def _follower(world: SyncWorld, loader: Recorder, **hooks: Any) -> WeightFollower:
    """A started follower on its own session (no periodic resync: each test says when to catch up)."""
    config = FollowerConfig(chunk_timeout_s=3.0, resync_interval_s=None)
    return WeightFollower(world.session(), world.key, loader, config=config, **hooks).start()


def test_publish_and_rollback_reach_the_follower(world: SyncWorld) -> None:
    loader = Recorder()
    follower = _follower(world, loader)
    a1 = world.publisher.publish_blob(world.blob(200_000, seed=1))
    world.wait_until(lambda: loader.versions == [1], what="v1 loaded")
    a2 = world.publisher.publish_blob(world.blob(200_000, seed=2))
    world.wait_until(lambda: loader.versions == [1, 2], what="v2 loaded")
    a3 = world.publisher.rollback(1)
    world.wait_until(lambda: loader.versions == [1, 2, 1], what="rollback to v1 loaded")
    assert (a1.sequence, a2.sequence, a3.sequence, a3.reason) == (1, 2, 3, "rollback")
    assert a1.chunks == a2.chunks > 8  # fetched in many chunks, several in flight
    loaded = follower.loaded()
    assert loaded is not None and (loaded.manifest.version, loaded.sequence, loaded.reason) == (1, 3, "rollback")
    assert (loaded.via, loaded.source) == ("announce", "zenoh")
    assert follower.counts["loaded"] == 3
    follower.close()


def test_a_rate_limited_fetch_spreads_the_chunks_and_delivers_the_blob_intact(world: SyncWorld) -> None:
    rate = 160_000.0  # bytes/s: about ten 16 KiB chunks a second
    loader = Recorder()
    config = FollowerConfig(chunk_timeout_s=3.0, resync_interval_s=None, max_bytes_per_s=rate)
    arrivals: list[float] = []
    follower = WeightFollower(
        world.session(), world.key, loader, config=config, on_progress=lambda *_: arrivals.append(time.monotonic())
    ).start()
    published = time.monotonic()
    ann = world.publisher.publish_blob(world.blob(200_000, seed=1))
    world.wait_until(lambda: loader.versions == [1], what="v1 loaded")  # the Recorder checks the sha256
    assert len(arrivals) == ann.chunks > 8
    # Chunk k is not asked for before k * chunk_size / rate after the fetch began (which was after publishing).
    assert arrivals[-1] - published >= (ann.chunks - 1) * ann.chunk_size / rate
    follower.close()


def test_unsigned_forged_replayed_and_stale_announcements_are_refused(world: SyncWorld) -> None:
    loader = Recorder()
    fetched: list[int] = []
    follower = _follower(world, loader, on_progress=lambda m, done, total: fetched.append(m.version))
    a1 = world.publisher.publish_blob(world.blob(50_000, seed=1))
    world.wait_until(lambda: loader.versions == [1])
    fetched.clear()
    rogue = world.session()
    blob2 = world.blob(50_000, seed=2)
    m2 = a1.manifest.model_copy(
        update={"version": 2, "sha256": hashlib.sha256(blob2).hexdigest(), "size": len(blob2), "signature": None}
    )
    forgeries = [
        # an unsigned manifest (the announcement itself signed with the right key: still refused)
        sign_announcement(a1.model_copy(update={"manifest": m2, "sequence": 9, "inline": blob2}), world.key),
        # a manifest signed with another key
        sign_announcement(
            a1.model_copy(update={"manifest": sign(m2, b"attacker"), "sequence": 9, "inline": blob2}), b"attacker"
        ),
        # the genuine v1 manifest replayed as a "rollback" with a newer sequence: its announcement signature breaks
        a1.model_copy(update={"sequence": 9, "reason": "rollback"}),
        # an unsigned announcement of a genuine manifest
        a1.model_copy(update={"sequence": 9, "signature": None}),
    ]
    for forged in forgeries:
        publish(rogue, keys.WEIGHTS_ANNOUNCE, forged)
    world.wait_until(lambda: follower.counts["refused_signature"] == len(forgeries), what="all forgeries refused")
    publish(rogue, keys.WEIGHTS_ANNOUNCE, a1)  # a genuine duplicate
    world.wait_until(lambda: follower.counts["duplicate"] == 1)
    world.publisher.publish_blob(world.blob(50_000, seed=3))
    world.wait_until(lambda: loader.versions == [1, 2])
    publish(rogue, keys.WEIGHTS_ANNOUNCE, a1)  # genuine, but older than what is loaded
    world.wait_until(lambda: follower.counts["stale"] == 1)
    assert loader.versions == [1, 2] and set(fetched) == {2}  # nothing refused was ever fetched
    assert follower.last_error is not None and "signature" in follower.last_error
    follower.close()


def test_a_corrupted_blob_is_refused_and_the_old_version_stays(world: SyncWorld) -> None:
    loader = Recorder()
    blob2 = world.blob(300_000, seed=2)
    sha2 = hashlib.sha256(blob2).hexdigest()
    corrupted = threading.Event()

    def rot_the_disk(m: WeightManifest, done: int, total: int) -> None:
        # After the first chunk arrives, the last chunk on the publisher's disk goes bad.
        if m.sha256 == sha2 and not corrupted.is_set():
            corrupted.set()
            path = world.store.path(sha2)
            data = bytearray(path.read_bytes())
            data[-10] ^= 0xFF
            path.write_bytes(bytes(data))

    follower = _follower(world, loader, on_progress=rot_the_disk)
    world.publisher.publish_blob(world.blob(300_000, seed=1))
    world.wait_until(lambda: loader.versions == [1])
    world.publisher.publish_blob(blob2)
    world.wait_until(lambda: follower.counts["refused_checksum"] == 1, what="corrupted v2 refused")
    assert loader.versions == [1] and follower.loaded().manifest.version == 1  # type: ignore[union-attr]
    assert "hashes to" in (follower.last_error or "")
    # Repaired on disk, the next announcement of the same version (a resync here) loads it.
    world.store.put(blob2)
    follower.catch_up()
    world.wait_until(lambda: loader.versions == [1, 2], what="v2 loaded after repair")
    assert follower.loaded().via == "query"  # type: ignore[union-attr]
    follower.close()


def test_a_failing_load_keeps_the_current_version(world: SyncWorld) -> None:
    loader = Recorder(fail_on=2)
    failures: list[str] = []
    follower = _follower(world, loader, on_failure=lambda outcome, msg: failures.append(outcome))
    world.publisher.publish_blob(world.blob(10_000, seed=1))
    world.wait_until(lambda: loader.versions == [1])
    world.publisher.publish_blob(world.blob(10_000, seed=2))
    world.wait_until(lambda: failures == ["load_failed"])
    assert follower.loaded().manifest.version == 1  # type: ignore[union-attr]
    world.publisher.publish_blob(world.blob(10_000, seed=3))  # and it keeps following
    world.wait_until(lambda: loader.versions == [1, 3])
    follower.close()


def test_a_late_follower_catches_up_and_a_shared_store_is_read_directly(world: SyncWorld) -> None:
    world.publisher.publish_blob(world.blob(40_000, seed=1))
    world.publisher.publish_blob(world.blob(40_000, seed=2))
    late, shared = Recorder(), Recorder()
    f_late = _follower(world, late)
    f_shared = _follower(world, shared, store=ArtifactStore(world.store.root))
    world.wait_until(lambda: late.versions == [2] and shared.versions == [2])
    assert (f_late.loaded().via, f_late.loaded().source) == ("query", "zenoh")  # type: ignore[union-attr]
    assert f_shared.loaded().source == "store"  # type: ignore[union-attr]
    f_late.close()
    f_shared.close()


def test_a_restarted_publisher_announces_what_the_registry_says_is_current(world: SyncWorld) -> None:
    loader = Recorder()
    follower = _follower(world, loader)
    world.publisher.publish_blob(world.blob(20_000, seed=1))
    world.wait_until(lambda: loader.versions == [1])
    world.publisher.close()
    # A publisher killed after the Redis transaction but before announcing leaves exactly this state:
    blob = world.blob(20_000, seed=2)
    v2 = world.registry.add_candidate("vlwa", sha256=world.store.put(blob), size=len(blob), parent=1).version
    world.registry.promote("vlwa", v2, "publish")
    restarted = WeightPublisher(world.session(), world.registry, world.store, world.key, chunk_size=16 * 1024)
    ann = restarted.start()
    assert ann is not None and (ann.manifest.version, ann.sequence) == (2, 2)
    world.wait_until(lambda: loader.versions == [1, 2])
    restarted.close()
    follower.close()


def test_publish_refuses_a_damaged_blob_and_changes_nothing(world: SyncWorld) -> None:
    world.publisher.publish_blob(world.blob(20_000, seed=1))
    candidate = world.publisher.add_candidate(world.blob(20_000, seed=2))
    world.store.path(candidate.sha256).write_bytes(b"truncated")
    before = world.registry.versions("vlwa")
    with pytest.raises(CorruptBlobError):
        world.publisher.publish(candidate.version)
    assert world.registry.versions("vlwa") == before
    assert world.publisher.current is not None and world.publisher.current.manifest.version == 1


def test_residual_adapters_travel_inline_with_a_sequence_per_lineage(world: SyncWorld) -> None:
    pubs = {
        name: WeightPublisher(
            world.session(),
            world.registry,
            world.store,
            world.key,
            name=name,
            kind="residual",
            announce_key=keys.adapter(name),
            inline_max_bytes=64 * 1024,
        )
        for name in ("edge-0", "edge-1")
    }
    for p in pubs.values():
        p.start()
    pubs["edge-0"].publish_blob(b"adapter-0-v1")
    got: list[tuple[str, int, bytes]] = []
    follower = WeightFollower(
        world.session(),
        world.key,
        lambda m, blob: got.append((m.name, m.version, blob)),
        key_expr=keys.ADAPTERS_ALL,
        kind="residual",
        config=FollowerConfig(resync_interval_s=None),
    ).start()
    world.wait_until(lambda: got == [("edge-0", 1, b"adapter-0-v1")], what="caught up on edge-0")
    a = pubs["edge-1"].publish_blob(b"adapter-1-v1")
    assert a.inline == b"adapter-1-v1" and a.sequence == 1  # its own lineage, its own sequence
    pubs["edge-0"].publish_blob(b"adapter-0-v2")
    world.wait_until(lambda: len(got) == 3)
    assert sorted(got) == [
        ("edge-0", 1, b"adapter-0-v1"),
        ("edge-0", 2, b"adapter-0-v2"),
        ("edge-1", 1, b"adapter-1-v1"),
    ]
    assert follower.loaded("edge-1").source == "inline"  # type: ignore[union-attr]
    # edge-0's announcement, tampered or genuine, is refused on edge-1's key.
    rogue = world.session()
    publish(rogue, keys.adapter("edge-1"), pubs["edge-0"].current.model_copy(update={"sequence": 7}))  # type: ignore[union-attr]
    world.wait_until(lambda: follower.counts["refused_signature"] == 1)
    publish(rogue, keys.adapter("edge-1"), pubs["edge-0"].current)  # type: ignore[arg-type]
    world.wait_until(lambda: follower.counts["refused_key"] == 1)
    assert len(got) == 3
    follower.close()
    for p in pubs.values():
        p.close()
