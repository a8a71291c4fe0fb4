"""Faults under a running loop (every service a real process): junk on every Zenoh key a service listens to,
then the Zenoh router and redis-server SIGKILLed and restarted.

Every service keeps running and reconnects by itself. The recovery times are printed (``pytest -s``) and
asserted against the bounds stated here and in docs/reliability.md, with room for a loaded two-core machine.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from datetime import UTC, datetime

import httpx
import pytest
import redis
import zenoh

from deploy.zenoh_router import start_router
from services.edge_actor.forwarder import Forwarder
from shared.wire import codec, keys
from shared.wire.schemas.forwarding import GROUP, STREAM, InterventionSegment
from tests.reliability.conftest import ROLES, Loop

pytestmark = pytest.mark.slow

ROUTER_BOUND_S = 8.0
"""From the restarted router's process start to each service's first heartbeat through it: the client's
reconnect backoff (at most 1 s between tries) plus a heartbeat interval (0.5 s), with room for load."""
SYNC_BOUND_S = 60.0
"""From a publish after the restart to both nodes serving it (fetching a full VLWA over Zenoh)."""
REDIS_BOUND_S = 10.0
"""From redis-server accepting connections again to the outbox drained (retry every 0.1 s)."""


JUNK = [
    os.urandom(1000),  # random bytes
    codec.packb({"step": "not a number", "role": 7}),  # msgpack of the wrong schema
    os.urandom(16 << 20),  # 16 MB of random bytes
]
LISTENED = {
    # key a junk message goes to -> the services whose subscriber on it must drop and count it
    keys.transitions("edge-0", "junk.0"): ("edge",),
    keys.episodes("edge-0", "junk.0"): ("edge",),
    keys.heartbeat("inference", "junk"): ("central",),
    keys.WEIGHTS_ANNOUNCE: ("central", "inference", "edge"),
    keys.adapter("edge-0"): ("inference",),
    keys.control("edge-0", "sim-0.0"): (),  # the rollout worker: no /metrics, it must just keep working
}


def dropped(url: str) -> float:
    """Zenoh messages a service has dropped as malformed or oversized, over all its subscriptions."""
    total = 0.0
    for line in httpx.get(f"{url}/metrics", timeout=30).text.splitlines():
        if line.startswith("tandem_messages_total{") and 'outcome="dropped_' in line:
            total += float(line.rsplit(" ", 1)[1])
    return total


def test_junk_on_every_key_is_dropped_and_counted_and_every_service_keeps_working(loop: Loop) -> None:
    stack = loop.stack
    urls = {"central": stack.central_url, "inference": stack.inference_url, "edge": stack.edge_url}
    before = {name: dropped(url) for name, url in urls.items()}
    expected = {name: sum(len(JUNK) for who in LISTENED.values() if name in who) for name in urls}
    serving = loop.served()
    sent_at = datetime.now(UTC)
    started = time.monotonic()
    for key in LISTENED:
        for payload in JUNK:
            # BLOCK: with the default (DROP) Zenoh itself may discard the 16 MB payloads under load.
            loop.beats.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)

    def delta() -> dict[str, float]:
        return {n: dropped(u) - before[n] for n, u in urls.items()}

    with contextlib.suppress(TimeoutError):  # a shortfall is reported by the assert below, with the counts
        stack.wait(lambda: all(d >= expected[n] for n, d in delta().items()), 60, "every junk message counted")
    counted = time.monotonic() - started
    assert delta() == {n: float(v) for n, v in expected.items()}
    # Still working: every role sends heartbeats, the edge gets transitions, versions still sync.
    stack.wait(lambda: all(loop.beats.first_after(r, started) for r in ROLES), 60, "a heartbeat of every role")
    stack.wait(lambda: (loop.env_last_seen() or sent_at) > sent_at, 60, "a transition at the edge")
    print(f"\njunk: {len(LISTENED) * len(JUNK)} messages sent; dropped and counted {delta()} in {counted:.2f} s")
    assert delta() == {n: float(v) for n, v in expected.items()}  # nothing else was dropped meanwhile
    assert loop.served() == serving  # a junk announcement changed no version
    assert all(p.alive() for p in stack.services) and all(w.alive() for w in stack.workers)


def test_every_service_resumes_after_a_router_sigkill(loop: Loop) -> None:
    stack = loop.stack
    stack.wait(loop.env_last_seen, 120, "the edge receiving the worker's transitions")
    stack.router.kill()
    stack.wait(lambda: not loop.beats.session.info.routers_zid(), 30, "the router gone")
    killed_at = datetime.now(UTC)
    restarted = time.monotonic()
    stack.router = start_router(stack.endpoint, stack.logs)
    accepting = time.monotonic()

    # Each service publishes again: its session reconnected.
    stack.wait(lambda: all(loop.beats.first_after(r, restarted) for r in ROLES), 60, "a heartbeat of every role")
    back = {r: loop.beats.first_after(r, restarted) - restarted for r in ROLES}
    # Each service's subscribers were declared again: the central learner hears the nodes, the edge the worker.
    stack.wait(
        lambda: all(t > killed_at for t in loop.central_heartbeats().values()) and len(loop.central_heartbeats()) >= 3,
        60, "the central learner hearing every node again",
    )  # fmt: skip
    central_hears = time.monotonic() - restarted
    stack.wait(lambda: (loop.env_last_seen() or killed_at) > killed_at, 60, "a transition at the edge")
    edge_hears = time.monotonic() - restarted
    # The weights path (announcement subscriber, blob queryable, chunk queries) works end to end.
    published, loads = time.monotonic(), loop.edge_loads()
    version = loop.publish_new_version(seed=2)
    stack.wait(lambda: loop.served() == version and loop.edge_loads() > loads, 300, f"v{version} on both nodes")
    synced = time.monotonic() - published

    print(
        f"\nrouter restart: accepting {accepting - restarted:.2f} s after start; first heartbeat after start: "
        + ", ".join(f"{r} {t:.2f} s" for r, t in back.items())
        + f"; central hears every node {central_hears:.2f} s; edge gets a transition {edge_hears:.2f} s;"
        f" v{version} published after the restart loaded by inference and edge {synced:.1f} s later"
    )
    assert max(back.values()) < ROUTER_BOUND_S, back
    assert central_hears < ROUTER_BOUND_S and edge_hears < ROUTER_BOUND_S
    assert synced < SYNC_BOUND_S
    assert all(p.alive() for p in stack.services) and all(w.alive() for w in stack.workers)


def test_a_redis_sigkill_loses_no_acknowledged_episode_and_no_manifest(loop: Loop) -> None:
    stack = loop.stack
    client = redis.Redis.from_url(stack.redis.url)
    episodes = stack.work / "central" / "episodes"
    stack.wait(lambda: stack.summaries().complete(), 300, "a recorded episode of the worker")
    recorded = stack.summaries().complete()[0]
    forwarder = Forwarder(client, loop.root / "outbox", stack.work / "rollouts", retry_s=0.1).start()

    def forward(i: int) -> None:
        # Real recordings under new ids, as an operator's label would forward them.
        s = recorded.model_copy(update={"episode_id": f"rs-{i}"})
        assert forwarder.submit(s, True, [InterventionSegment(start_step=0, end_step=8, decisions=1)], labelled=True)

    def stored() -> set[str]:
        return {p.stem for p in episodes.glob("rs-*.mcap")}

    try:
        loop.publish_new_version(seed=3)
        for i in range(4):
            forward(i)
        stack.wait(lambda: forwarder.pending == 0, 60, "four episodes acknowledged by redis")
        manifests = loop.manifests()
        assert forwarder.last_error is None
        stack.redis.kill()  # SIGKILL: whatever redis acknowledged is in the AOF (appendfsync always)
        for i in range(4, 8):
            forward(i)  # queued in the edge's outbox while redis is down
        # The sender tries and fails against the dead server: the retry path is what is tested.
        stack.wait(lambda: forwarder.last_error is not None, 30, "a failed send while redis is down")
        assert forwarder.pending == 4
        stack.redis.start()
        restarted = time.monotonic()
        stack.wait(lambda: forwarder.pending == 0, 60, "the outbox drained after the restart")
        drained = time.monotonic() - restarted
        stack.wait(lambda: len(stored()) == 8, 120, "all eight episodes stored by the central learner")
        all_stored = time.monotonic() - restarted
        stack.wait(lambda: client.xpending(STREAM, GROUP)["pending"] == 0, 60, "every entry acknowledged")
    finally:
        forwarder.close()

    assert stored() == {f"rs-{i}" for i in range(8)}
    ids = [json.loads(p.read_text())["episode_id"] for p in episodes.glob("rs-*.json")]
    assert sorted(ids) == sorted(stored())  # each stored once
    assert loop.manifests() == manifests  # every manifest (status, hash, signature) as before the kill
    published, loads = time.monotonic(), loop.edge_loads()
    version = loop.publish_new_version(seed=4)
    assert version == max(m["version"] for m in manifests) + 1
    stack.wait(lambda: loop.served() == version and loop.edge_loads() > loads, 300, f"v{version} on both nodes")
    print(
        f"\nredis restart: outbox drained {drained:.2f} s after redis was back, all 8 episodes stored "
        f"{all_stored:.2f} s; {len(manifests)} manifests unchanged; v{version} published and loaded by inference "
        f"and edge {time.monotonic() - published:.1f} s later; lost: 0 episodes, 0 manifests"
    )
    assert drained < REDIS_BOUND_S
    assert all(p.alive() for p in stack.services)


def test_no_secret_reaches_any_log_after_the_faults(loop: Loop) -> None:
    stack = loop.stack
    # Refused requests (a wrong token, none at all) are where a careless service would echo a credential.
    wrong = {"Authorization": f"Bearer not-{stack.admin_token}"}
    assert httpx.post(f"{stack.central_url}/admin/weights/1/rollback", headers=wrong, timeout=30).status_code == 401
    assert httpx.post(f"{stack.edge_url}/operator/pause", json={"operator": "x"}, timeout=30).status_code == 401
    secrets = {
        "TANDEM_ADMIN_TOKEN": stack.admin_token,
        "TANDEM_OPERATOR_TOKEN": stack.operator_token,
        "TANDEM_MANIFEST_KEY": stack.env["TANDEM_MANIFEST_KEY"],
    }
    logs = sorted(stack.logs.glob("*.log"))
    assert {p.stem for p in logs} >= {"central", "inference", "edge", stack.worker_id, "router"}
    for log in logs:
        text = log.read_text(errors="replace")
        for name, value in secrets.items():
            assert value not in text, f"{name} in {log.name}"
