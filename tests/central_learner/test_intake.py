"""The stream intake on a real redis-server: store durably, then acknowledge; exactly once; bad entries aside."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import redis

from services.central_learner.intake import DEAD_LETTERS, EpisodeIntake, EpisodeStore, ensure_group
from services.central_learner.metrics import Metrics
from shared.runtime.redis_server import RedisServer
from shared.wire import redis_client
from shared.wire.schemas.forwarding import GROUP, STREAM, entry_fields
from shared.wire.settings import RedisSettings
from tests.central_learner.conftest import forwarded


@pytest.fixture
def client(redis_settings: RedisSettings) -> redis.Redis:
    return redis_client.connect(redis_settings)


@pytest.fixture
def intake(client: redis.Redis, tmp_path: Path) -> Iterator[Callable[..., EpisodeIntake]]:
    made: list[EpisodeIntake] = []

    def make(consumer: str = "central-0", **kw: Any) -> EpisodeIntake:
        made.append(
            EpisodeIntake(client, EpisodeStore(tmp_path / "episodes"), consumer, Metrics(), block_ms=100, **kw).start()
        )
        return made[-1]

    yield make
    for i in made:
        i.close()


def _pending(client: redis.Redis) -> int:
    return int(client.xpending(STREAM, GROUP)["pending"])


def _drained(client: redis.Redis) -> bool:
    """Every entry of the stream delivered to the group and acknowledged."""
    group = client.xinfo_groups(STREAM)[0]
    return group["entries-read"] == client.xlen(STREAM) and _pending(client) == 0


def test_entries_are_stored_then_acknowledged(
    client: redis.Redis, intake: Callable[..., EpisodeIntake], demos: list[Path], until: Callable[..., Any]
) -> None:
    ensure_group(client)
    client.xadd(STREAM, entry_fields(forwarded(demos[0], "ep-a", success=True)))
    client.xadd(STREAM, entry_fields(forwarded(demos[1], "ep-b", success=False, segments=[(8, 16)], as_path=True)))
    consumer = intake()
    until(lambda: len(consumer.store) == 2 and _drained(client), what="both stored and acknowledged")
    a, b = consumer.store.records()
    assert (a.episode_id, a.index, a.success, b.episode_id, b.index, b.success) == ("ep-a", 1, True, "ep-b", 2, False)
    assert consumer.store.path(a).read_bytes() == demos[0].read_bytes()
    assert consumer.store.path(b).read_bytes() == demos[1].read_bytes()  # path mode: copied in
    assert [(s.start_step, s.end_step) for s in b.segments] == [(8, 16)]
    assert a.num_steps > 0 and not list((consumer.store.root / ".tmp").iterdir())


def test_a_redelivered_or_repeated_episode_is_stored_once(
    client: redis.Redis, intake: Callable[..., EpisodeIntake], demos: list[Path], until: Callable[..., Any]
) -> None:
    ensure_group(client)
    for _ in range(2):  # an edge that lost its guard sends the same episode twice
        client.xadd(STREAM, entry_fields(forwarded(demos[0], "ep-a", success=True)))
    consumer = intake()
    until(lambda: _drained(client), what="both entries acknowledged")
    assert [r.episode_id for r in consumer.store.records()] == ["ep-a"]
    assert consumer.store.records()[0].stream_id == client.xrange(STREAM)[0][0].decode()


def test_pending_entries_are_taken_over_at_start(
    client: redis.Redis, intake: Callable[..., EpisodeIntake], demos: list[Path], tmp_path: Path,
    until: Callable[..., Any],
) -> None:  # fmt: skip
    ensure_group(client)
    ids = [client.xadd(STREAM, entry_fields(forwarded(p, f"ep-{i}", success=True))) for i, p in enumerate(demos)]
    # A previous life of this consumer read all three: it stored ep-0 but died before acknowledging it, and
    # died before storing ep-1. A consumer that died for good left ep-2 pending too.
    client.xreadgroup(GROUP, "central-0", {STREAM: ">"}, count=2)
    client.xreadgroup(GROUP, "central-old", {STREAM: ">"}, count=1)
    EpisodeStore(tmp_path / "episodes").store(forwarded(demos[0], "ep-0", success=True), ids[0].decode())
    assert _pending(client) == 3
    consumer = intake(claim_idle_ms=0)
    until(lambda: _drained(client), what="every pending entry acknowledged")
    assert consumer.recovered == 3
    assert [r.episode_id for r in consumer.store.records()] == ["ep-0", "ep-1", "ep-2"]  # ep-0 not stored twice


def test_unusable_entries_are_set_aside_and_the_stream_moves_on(
    client: redis.Redis, intake: Callable[..., EpisodeIntake], demos: list[Path], tmp_path: Path,
    until: Callable[..., Any],
) -> None:  # fmt: skip
    ensure_group(client)
    truncated = tmp_path / "truncated.mcap"
    truncated.write_bytes(demos[0].read_bytes()[:5000])
    client.xadd(STREAM, {"episode_id": "junk", "payload": b"\x93not msgpack of an episode"})
    client.xadd(STREAM, entry_fields(forwarded(truncated, "ep-truncated", success=True)))
    missing = forwarded(demos[1], "ep-nofile", success=True, as_path=True).model_copy(update={"path": "/nonexistent"})
    client.xadd(STREAM, entry_fields(missing))
    client.xadd(STREAM, entry_fields(forwarded(demos[1], "ep-good", success=True)))
    consumer = intake()
    until(lambda: _drained(client), what="all acknowledged")
    assert [r.episode_id for r in consumer.store.records()] == ["ep-good"]
    dead = {f[b"episode_id"].decode(): f[b"reason"].decode() for _, f in client.xrange(DEAD_LETTERS)}
    assert set(dead) == {"junk", "ep-truncated", "ep-nofile"}
    assert dead["ep-truncated"].startswith("episode ep-truncated: recording is not a readable episode")
    assert "/nonexistent" in dead["ep-nofile"]
    assert not (consumer.store.root / "ep-truncated.mcap").exists()


def test_a_redis_restart_loses_no_acknowledged_episode(
    client: redis.Redis, intake: Callable[..., EpisodeIntake], demos: list[Path], redis_server: RedisServer,
    until: Callable[..., Any],
) -> None:  # fmt: skip
    ensure_group(client)
    consumer = intake()
    client.xadd(STREAM, entry_fields(forwarded(demos[0], "ep-0", success=True)))
    until(lambda: len(consumer.store) == 1 and _drained(client), what="ep-0 in")
    redis_server.restart()  # SIGKILL, then start again from the AOF
    client.xadd(STREAM, entry_fields(forwarded(demos[1], "ep-1", success=True)))
    until(lambda: len(consumer.store) == 2, timeout_s=30, what="ep-1 after the restart")
    until(lambda: _drained(client), what="ep-1 acknowledged")
    assert [r.episode_id for r in consumer.store.records()] == ["ep-0", "ep-1"]
