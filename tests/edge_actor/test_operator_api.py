"""The operator API of a real edge app (uvicorn, Zenoh router, redis-server): auth, audit, control forwarding."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import pytest
import redis
import zenoh
from pydantic import TypeAdapter

from services.edge_actor.audit import audit_key
from shared.wire import codec, keys
from shared.wire.schemas.forwarding import STREAM, parse_entry
from shared.wire.schemas.operator import OperatorCommand
from shared.wire.schemas.transition import EpisodeSummary, Transition
from shared.wire.settings import RedisSettings
from shared.wire.transport import publish, watch_presence

if TYPE_CHECKING:
    from conftest import EdgeServer

EDGE = "edge-0"
TOKEN = "operator-secret-token-1234"
COMMAND = TypeAdapter(OperatorCommand)


class ControlTap:
    """What a rollout worker would receive on this edge's control keys."""

    def __init__(self, session: zenoh.Session) -> None:
        self.got: list[tuple[str, Any]] = []
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(keys.control_of_edge(EDGE), self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.got.append((str(sample.key_expr), COMMAND.validate_python(codec.unpackb(sample.payload.to_bytes()))))

    def kinds(self) -> list[str]:
        with self._lock:
            return [c.kind for _, c in self.got]


@pytest.fixture
def edge(make_edge: Callable[..., EdgeServer]) -> EdgeServer:
    return make_edge()


@pytest.fixture
def live_env(
    edge: EdgeServer, zenoh_client: Callable[[], zenoh.Session], transition: Callable[..., Transition],
    until: Callable[..., Any],
) -> zenoh.Session:  # fmt: skip
    """env-0 has sent a transition, so the edge knows it (and its embodiment)."""
    session = zenoh_client()
    publish(session, keys.transitions(EDGE, "env-0"), transition(episode_id="ep-live"))
    until(lambda: any(e["env_id"] == "env-0" and e["live"] for e in edge.http.get("/envs").json()), what="env-0 seen")
    return session


def test_without_the_token_nothing_changes(
    edge: EdgeServer, live_env: zenoh.Session, redis_settings: RedisSettings, caplog: pytest.LogCaptureFixture,
    until: Callable[..., Any],
) -> None:  # fmt: skip
    tap = ControlTap(live_env)
    body = {"env_id": "env-0", "operator": "mallory"}
    for headers in ({}, {"authorization": "Bearer wrong"}, {"authorization": f"Basic {TOKEN}"}):
        assert edge.http.post("/operator/takeover", json=body, headers=headers).status_code == 401
    # Even a body that would not parse gets 401, not 422: the check runs first.
    garbage = edge.http.post("/operator/estop", content=b"{not json", headers={"content-type": "application/json"})
    assert garbage.status_code == 401
    assert edge.http.get("/audit").status_code == 401
    env = next(e for e in edge.http.get("/envs").json() if e["env_id"] == "env-0")
    assert env["takeover"] is None and not env["paused"]
    assert redis.Redis.from_url(redis_settings.url).xlen(audit_key(EDGE)) == 0
    # An accepted command afterwards proves the tap works, and that nothing arrived before it.
    caplog.set_level(logging.DEBUG)
    ok = edge.http.post("/operator/pause", json={"env_id": "env-0"}, headers=edge.auth)
    assert ok.status_code == 200
    assert until(tap.kinds, what="the pause on the control key") == ["pause"]
    assert TOKEN not in caplog.text


def test_a_takeover_is_audited_forwarded_and_shown_then_corrections_and_release(
    edge: EdgeServer, live_env: zenoh.Session, redis_settings: RedisSettings, until: Callable[..., Any]
) -> None:
    tap = ControlTap(live_env)
    post = lambda path, body: edge.http.post(f"/operator/{path}", json=body, headers=edge.auth)  # noqa: E731
    r = post("takeover", {"env_id": "env-0", "operator": "alice"})
    assert r.status_code == 200 and r.json()["control_key"] == keys.control(EDGE, "env-0")
    assert post("takeover", {"env_id": "env-0", "operator": "bob"}).status_code == 409  # alice holds it
    assert post("takeover", {"env_id": "env-7", "operator": "bob"}).status_code == 404
    env = next(e for e in edge.http.get("/envs").json() if e["env_id"] == "env-0")
    assert env["takeover"] == "alice"
    bad = post("correction", {"env_id": "env-0", "operator": "alice", "actions": [[0.0] * 13]})
    assert bad.status_code == 422 and "14 values" in bad.json()["detail"]
    native = post("correction", {"env_id": "env-0", "operator": "alice", "actions": [[0.1] * 14] * 3})
    canonical = post("correction", {"env_id": "env-0", "space": "canonical", "actions": [[0.0] * 130]})
    assert native.status_code == canonical.status_code == 200
    assert post("release", {"env_id": "env-0", "operator": "alice"}).status_code == 200
    assert post("correction", {"env_id": "env-0", "actions": [[0.1] * 14]}).status_code == 409  # not held now
    assert post("estop", {}).status_code == 200  # every environment
    got = until(lambda: tap.got if len(tap.got) == 5 else None, what="five control messages")
    assert [(k.rsplit("/", 1)[1], c.kind) for k, c in got] == [
        ("env-0", "takeover"), ("env-0", "correction"), ("env-0", "correction"), ("env-0", "release"), ("all", "estop"),
    ]  # fmt: skip
    assert got[1][1].actions == [[0.1] * 14] * 3
    audit = edge.http.get("/audit", headers=edge.auth).json()["operator"]
    assert [(a["kind"], a["operator"], a["env_id"]) for a in audit] == [
        ("takeover", "alice", "env-0"), ("correction", "alice", "env-0"), ("correction", "operator", "env-0"),
        ("release", "alice", "env-0"), ("estop", "operator", ""),
    ]  # fmt: skip
    assert all(a["time"] and a["client"] == "127.0.0.1" for a in audit)
    env = next(e for e in edge.http.get("/envs").json() if e["env_id"] == "env-0")
    assert env["takeover"] is None and env["estopped"] and env["paused"]
    metrics = edge.http.get("/metrics").text
    assert 'tandem_edge_operator_commands_total{kind="takeover",outcome="accepted"} 1.0' in metrics
    assert 'tandem_edge_operator_commands_total{kind="correction",outcome="refused"} 2.0' in metrics


def test_a_label_turns_a_failed_episode_into_a_forwarded_success(
    *,
    make_edge: Callable[..., EdgeServer], zenoh_client: Callable[[], zenoh.Session], tmp_path: Any,
    redis_settings: RedisSettings, summary: Callable[..., EpisodeSummary], until: Callable[..., Any],
) -> None:  # fmt: skip
    recordings = tmp_path / "recordings"
    recordings.mkdir()
    (recordings / "ep-9.mcap").write_bytes(b"recording of ep-9")
    edge = make_edge(recordings_dir=recordings)
    publish(zenoh_client(), keys.episodes(EDGE, "env-0"), summary("ep-9", success=False))
    until(lambda: edge.http.get("/episodes").json(), what="the summary")
    client = redis.Redis.from_url(redis_settings.url)
    assert client.xlen(STREAM) == 0  # a failure without interventions is not forwarded
    post = lambda body: edge.http.post("/operator/label", json=body, headers=edge.auth)  # noqa: E731
    assert post({"episode_id": "ep-nope", "success": True}).status_code == 404
    r = post({"episode_id": "ep-9", "success": True, "operator": "carol"})
    assert r.status_code == 200 and r.json()["forwarded"]
    until(lambda: client.xlen(STREAM) == 1, what="the forwarded episode")
    entry = parse_entry(client.xrange(STREAM)[0][1])
    assert entry.labelled and entry.success and entry.mcap == b"recording of ep-9"
    (record,) = edge.http.get("/episodes").json()
    assert record["label"] is True and record["forwarded"]


def test_the_edge_is_seen_alive_and_gone_through_its_liveliness_token(
    make_edge: Callable[..., EdgeServer], zenoh_client: Callable[[], zenoh.Session], until: Callable[..., Any]
) -> None:
    seen: list[tuple[str, str, bool]] = []
    watch_presence(zenoh_client(), lambda role, node, alive: seen.append((role, node, alive)))
    edge = make_edge()
    until(lambda: ("edge_actor", EDGE, True) in seen, what="edge alive")
    edge.stop()
    until(lambda: ("edge_actor", EDGE, False) in seen, what="edge gone")
