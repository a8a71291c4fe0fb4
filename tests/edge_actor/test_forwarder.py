"""Forwarding to the central learner through a real redis-server: outbox, exactly-once adds, waiting entries."""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path

import pytest
import redis

from services.edge_actor.forwarder import Forwarder, SegmentTracker
from shared.runtime.redis_server import RedisServer
from shared.wire.schemas.forwarding import FORWARDED_SET, GROUP, STREAM, InterventionSegment, parse_entry
from shared.wire.schemas.transition import EpisodeSummary, Transition
from shared.wire.settings import RedisSettings


def consume(client: redis.Redis, consumer: str = "c1", pending: bool = False) -> list[tuple[bytes, dict]]:
    """A stand-in central learner: read the group (its pending entries with `pending`), without acking."""
    reply = client.xreadgroup(GROUP, consumer, {STREAM: "0" if pending else ">"}, count=100)
    return [] if not reply else reply[0][1]


@pytest.fixture
def client(redis_settings: RedisSettings) -> redis.Redis:
    return redis.Redis.from_url(redis_settings.url)


def test_episodes_worth_forwarding_reach_the_stream_once_with_their_recording(
    client: redis.Redis, tmp_path: Path, summary: Callable[..., EpisodeSummary]
) -> None:
    recordings = tmp_path / "rec"
    recordings.mkdir()
    (recordings / "ep-ok.mcap").write_bytes(b"MCAP of ep-ok")
    (recordings / "ep-int.mcap").write_bytes(b"MCAP of ep-int")
    fwd = Forwarder(client, tmp_path / "outbox", recordings)
    segment = InterventionSegment(start_step=8, end_step=24, decisions=2)
    assert fwd.submit(summary("ep-ok", success=True), True, [])
    assert fwd.submit(summary("ep-int", success=False, recording="ep-int.mcap"), False, [segment])
    assert not fwd.submit(summary("ep-bad", success=False), False, [])  # nothing to learn from
    assert not fwd.submit(summary("ep-cut", success=True, complete=False), False, [])
    assert fwd.pending == 2
    assert fwd.flush() == 2 and fwd.pending == 0
    # The same episode again (an edge that died between the add and the outbox delete): added once.
    fwd.submit(summary("ep-ok", success=True), True, [])
    fwd.flush()
    assert fwd.duplicates == 1 and client.xlen(STREAM) == 2
    entries = consume(client)
    got = {e.summary.episode_id: e for e in (parse_entry(fields) for _, fields in entries)}
    assert got["ep-ok"].mcap == b"MCAP of ep-ok" and got["ep-ok"].success
    assert got["ep-int"].segments == [segment] and not got["ep-int"].success
    assert client.sismember(FORWARDED_SET, "ep-int")


def test_entries_wait_for_a_consumer_and_stay_pending_until_acknowledged(
    client: redis.Redis, tmp_path: Path, summary: Callable[..., EpisodeSummary]
) -> None:
    (tmp_path / "ep-1.mcap").write_bytes(b"x")
    fwd = Forwarder(client, tmp_path / "outbox", tmp_path)
    fwd.submit(summary("ep-1", success=True), True, [])
    fwd.flush()  # no consumer has ever run: the edge created the group at id 0
    first = consume(client, "learner-a")
    assert [parse_entry(f).summary.episode_id for _, f in first] == ["ep-1"]
    # The consumer died before acknowledging: after its restart the entry is still pending for it.
    again = consume(client, "learner-a", pending=True)
    assert [eid for eid, _ in again] == [first[0][0]]
    client.xack(STREAM, GROUP, first[0][0])
    assert consume(client, "learner-a", pending=True) == []
    assert client.xpending(STREAM, GROUP)["pending"] == 0


def test_the_outbox_survives_a_redis_outage_and_a_forwarder_restart(
    redis_server: RedisServer, tmp_path: Path, summary: Callable[..., EpisodeSummary]
) -> None:
    client = redis.Redis.from_url(redis_server.url, socket_timeout=1, socket_connect_timeout=1)
    (tmp_path / "ep-1.mcap").write_bytes(b"x")
    redis_server.stop()
    fwd = Forwarder(client, tmp_path / "outbox", tmp_path)
    assert fwd.submit(summary("ep-1", success=True), True, [])  # durable without redis
    with pytest.raises(redis.ConnectionError):
        fwd.flush()
    assert fwd.pending == 1
    redis_server.start()
    restarted = Forwarder(redis.Redis.from_url(redis_server.url), tmp_path / "outbox", tmp_path)
    assert restarted.flush() == 1
    assert restarted.pending == 0 and redis.Redis.from_url(redis_server.url).xlen(STREAM) == 1


def test_an_episode_whose_recording_never_appears_is_set_aside(
    client: redis.Redis, tmp_path: Path, summary: Callable[..., EpisodeSummary]
) -> None:
    waiting = Forwarder(client, tmp_path / "outbox", tmp_path, recording_wait_s=3600)
    waiting.submit(summary("ep-gone", success=True), True, [])
    assert waiting.flush() == 0 and waiting.pending == 1  # the worker may still be closing the file
    impatient = Forwarder(client, tmp_path / "outbox", tmp_path, recording_wait_s=0.0)
    assert impatient.flush() == 1
    assert impatient.failed == 1 and impatient.pending == 0
    assert (tmp_path / "outbox" / "failed" / "ep-gone.json").is_file()
    assert client.xlen(STREAM) == 0


def test_segments_are_runs_of_consecutive_intervention_decisions(transition: Callable[..., Transition]) -> None:
    tracker = SegmentTracker()
    flags = [False, True, True, False, True, False]
    for step, flag in enumerate(flags):
        tracker.observe(transition(episode_id="ep-s", step=step, intervention=flag))
    segments = tracker.pop("ep-s")
    assert segments == [
        InterventionSegment(start_step=8, end_step=24, decisions=2),
        InterventionSegment(start_step=32, end_step=40, decisions=1),
    ]
    assert tracker.pop("ep-s") == []


def test_counting_the_outbox_while_the_sender_empties_it_never_fails(
    client: redis.Redis, tmp_path: Path, summary: Callable[..., EpisodeSummary]
) -> None:
    # /status counts the outbox while the sender thread deletes what it sent (a 500 in `make up` once).
    fwd = Forwarder(client, tmp_path / "outbox", tmp_path, recording_wait_s=3600)
    for i in range(300):
        (tmp_path / f"ep-{i}.mcap").write_bytes(b"rec")
        assert fwd.submit(summary(f"ep-{i}", success=True, recording=f"ep-{i}.mcap"), True, [])
    counts: list[int] = []
    errors: list[BaseException] = []

    def count() -> None:
        try:
            while fwd.pending:
                counts.append(len(fwd._items()))
        except BaseException as exc:
            errors.append(exc)

    counter = threading.Thread(target=count)
    counter.start()
    assert fwd.flush() == 300
    counter.join(timeout=30)
    assert not errors and fwd.pending == 0 and client.xlen(STREAM) == 300
    assert counts == sorted(counts, reverse=True)  # the outbox only ever shrinks
