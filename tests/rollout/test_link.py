"""The worker's link holds an episode summary until its subscriber (the edge) is there: a summary sent while
the edge restarts reaches it once it is back, and nothing else waits for that."""

from __future__ import annotations

from collections.abc import Callable

import zenoh

from services.sim_env.rollout.link import Link
from shared.runtime.waiting import wait_until
from shared.wire import keys
from shared.wire.schemas.heartbeat import Heartbeat
from shared.wire.transport import Subscription


def test_a_message_sent_until_heard_waits_for_a_subscriber(zenoh_client: Callable[[], zenoh.Session]) -> None:
    link = Link(zenoh_client(), "client")
    key = keys.heartbeat("sim_env", "held")
    msg = Heartbeat.model_validate({"role": "sim_env", "node_id": "held", "sent_at": "2026-01-01T00:00:00Z"})
    link.send(key, msg, until_heard=True)
    link.send(keys.heartbeat("sim_env", "other"), msg)  # best effort: not held behind the waiting one
    assert link.backlog == 1 and link.counts["sent"] == 1

    got: list[str] = []
    sub = Subscription(zenoh_client(), key, Heartbeat, lambda m, k: got.append(m.node_id))
    try:
        wait_until(lambda: (link.flush(), got)[1], 10, "the held message once a subscriber matches")
        assert got == ["held"] and link.backlog == 0 and link.counts["sent"] == 2
    finally:
        sub.close()
