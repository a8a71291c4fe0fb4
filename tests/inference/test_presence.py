"""Presence on Zenoh: a liveliness token while the service lives, heartbeats naming the served versions."""

from __future__ import annotations

import threading
from collections.abc import Callable

import zenoh

from shared.weights.publisher import WeightPublisher
from shared.wire import keys
from shared.wire.schemas.heartbeat import Heartbeat
from shared.wire.transport import Subscription, watch_presence
from tests.inference.conftest import LiveServer, wait_until


def test_liveliness_and_heartbeats_follow_the_served_version(
    make_server: Callable[..., LiveServer],
    publisher: WeightPublisher,
    policy_blob: Callable[[int], bytes],
    zenoh_client: Callable[[], zenoh.Session],
) -> None:
    session = zenoh_client()
    beats: list[Heartbeat] = []
    alive: dict[str, bool] = {}
    lock = threading.Lock()

    def on_beat(hb: Heartbeat, key: str) -> None:
        with lock:
            beats.append(hb)

    def on_presence(role: str, node: str, up: bool) -> None:
        with lock:
            alive[f"{role}/{node}"] = up

    sub = Subscription(session, keys.HEARTBEAT_ALL, Heartbeat, on_beat)
    watcher = watch_presence(session, on_presence)
    server = make_server(node_id="inference-presence")
    node = "inference/inference-presence"
    wait_until(lambda: alive.get(node) is True, what="liveliness token seen")
    wait_until(lambda: any(b.node_id == "inference-presence" and b.vlwa_version == 0 for b in beats))
    hb = next(b for b in beats if b.node_id == "inference-presence")
    assert hb.role == "inference" and hb.url == server.url
    publisher.publish_blob(policy_blob(1))
    wait_until(lambda: any(b.vlwa_version == 1 for b in beats), what="heartbeat names v1")
    server.stop()
    wait_until(lambda: alive.get(node) is False, what="token gone after stop")
    sub.close()
    watcher.undeclare()
