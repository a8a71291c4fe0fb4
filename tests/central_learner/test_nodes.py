"""The node view on a real Zenoh router: presence, heartbeats, staleness, sync timeline, edge rates."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pytest
import redis
import zenoh

from services.central_learner.metrics import Metrics
from services.central_learner.nodes import NodeTable
from shared.testing.weight_node import fake_checkpoint
from shared.weights.artifacts import ArtifactStore
from shared.weights.publisher import WeightPublisher
from shared.weights.registry import WeightRegistry
from shared.wire import keys, redis_client
from shared.wire.schemas.heartbeat import Heartbeat
from shared.wire.settings import RedisSettings
from shared.wire.signing import sign_announcement
from shared.wire.transport import Presence, publish
from tests.central_learner.conftest import KEY


@pytest.fixture
def client(redis_settings: RedisSettings) -> redis.Redis:
    return redis_client.connect(redis_settings)


@pytest.fixture
def table(zenoh_client: Callable[[], zenoh.Session], client: redis.Redis) -> Iterator[NodeTable]:
    t = NodeTable(zenoh_client(), KEY.encode(), Metrics(), client=client, stale_s=0.6).start()
    yield t
    t.close()


@pytest.fixture
def publisher(zenoh_client: Callable[[], zenoh.Session], client: redis.Redis, tmp_path: Path) -> WeightPublisher:
    pub = WeightPublisher(
        zenoh_client(), WeightRegistry(client, KEY.encode()), ArtifactStore(tmp_path / "artifacts"), KEY.encode()
    )
    pub.start()
    return pub


class FakeNode:
    """A node's presence and heartbeats, sent from its own Zenoh session (the real wire format)."""

    def __init__(self, session: zenoh.Session, role: str, node_id: str) -> None:
        self.session, self.role, self.node_id = session, role, node_id
        self.presence: Presence | None = Presence(session, role, node_id)

    def beat(self, version: int | None, **stats: float) -> None:
        hb = Heartbeat(
            role=self.role, node_id=self.node_id, sent_at=datetime.now(UTC), vlwa_version=version, stats=stats
        )  # type: ignore[arg-type]
        publish(self.session, keys.heartbeat(self.role, self.node_id), hb)

    def leave(self) -> None:
        assert self.presence is not None
        self.presence.close()


def _node(table: NodeTable, name: str) -> dict[str, Any] | None:
    return next((n.model_dump() for n in table.view().nodes if f"{n.role}/{n.node_id}" == name), None)


def test_nodes_appear_report_versions_go_stale_and_leave(
    table: NodeTable, zenoh_client: Callable[[], zenoh.Session], until: Callable[..., Any]
) -> None:
    inf = FakeNode(zenoh_client(), "inference", "inference-0")
    until(lambda: _node(table, "inference/inference-0"), what="seen through its liveliness token")
    assert _node(table, "inference/inference-0")["stale"]  # alive, but no heartbeat yet
    inf.beat(3, requests=10.0)
    n = until(lambda: (n := _node(table, "inference/inference-0")) and n["vlwa_version"] == 3 and n, what="hb")
    assert n["alive"] and not n["stale"] and n["stats"] == {"requests": 10.0} and n["age_s"] < 0.6
    until(lambda: _node(table, "inference/inference-0")["stale"], what="stale without heartbeats")
    inf.beat(3)
    until(lambda: not _node(table, "inference/inference-0")["stale"], what="fresh again")
    inf.leave()
    until(lambda: not _node(table, "inference/inference-0")["alive"], what="gone with its token")


def test_sync_timeline_records_each_nodes_swap_and_who_is_pending(
    table: NodeTable, publisher: WeightPublisher, zenoh_client: Callable[[], zenoh.Session],
    client: redis.Redis, until: Callable[..., Any],
) -> None:  # fmt: skip
    inf, edge = FakeNode(zenoh_client(), "inference", "inf-0"), FakeNode(zenoh_client(), "edge_actor", "edge-0")
    until(lambda: len(table.view().nodes) == 2, what="both nodes seen")
    ann = publisher.publish_blob(fake_checkpoint(10_000, seed=1))
    entry = until(lambda: (t := table.view().timeline) and t[0], what="announcement seen")
    assert (entry.version, entry.sequence, entry.reason) == (1, 1, "publish")
    assert entry.pending == ["edge_actor/edge-0", "inference/inf-0"]
    inf.beat(1)
    entry = until(lambda: (e := table.view().timeline[0]) and "inference/inf-0" in e.swaps and e, what="inf swap")
    swap = entry.swaps["inference/inf-0"]
    assert 0 <= swap.latency_s < 5 and not swap.joined and entry.pending == ["edge_actor/edge-0"]
    edge.beat(None)  # not synced yet
    edge.beat(1)
    until(lambda: not table.view().timeline[0].pending, what="every node serves v1")
    late = FakeNode(zenoh_client(), "sim_env", "sim-0")
    until(lambda: _node(table, "sim_env/sim-0"), what="late node seen")
    late.beat(1)
    entry = until(lambda: (e := table.view().timeline[0]) and "sim_env/sim-0" in e.swaps and e, what="late swap")
    assert entry.swaps["sim_env/sim-0"].joined
    # A rollback to a version a node never left counts as reached at once; a forged announcement is ignored.
    publisher.publish_blob(fake_checkpoint(10_000, seed=2))
    until(lambda: len(table.view().timeline) == 2, what="v2 announced")
    publisher.rollback(1)
    back = until(lambda: (t := table.view().timeline) and t[0].sequence == 3 and t[0], what="rollback seen")
    assert back.version == 1 and back.reason == "rollback"
    forged = sign_announcement(ann.model_copy(update={"sequence": 99}), b"another key")
    publish(zenoh_client(), keys.WEIGHTS_ANNOUNCE, forged)
    inf.beat(1)
    until(lambda: "inference/inf-0" in table.view().timeline[0].swaps, what="rollback reached inf-0")
    assert [e.sequence for e in table.view().timeline] == [3, 2, 1]
    # The timeline outlives this table (the central learner restarting).
    again = NodeTable(zenoh_client(), KEY.encode(), Metrics(), client=client).start()
    try:
        assert [e.model_dump() for e in again.view().timeline] == [
            e.model_dump() | {"pending": []} for e in table.view().timeline
        ]
    finally:
        again.close()


def test_edge_rates_are_sampled_with_the_version_served(
    table: NodeTable, zenoh_client: Callable[[], zenoh.Session], until: Callable[..., Any]
) -> None:
    edge = FakeNode(zenoh_client(), "edge_actor", "edge-0")
    edge.beat(1, success_rate=0.4, intervention_rate=0.2, episodes=10.0)
    until(lambda: table.view().rates.get("edge-0"), what="first sample")
    edge.beat(1, success_rate=0.9)  # within the sample interval, same version: not a new sample
    edge.beat(2, success_rate=0.5, intervention_rate=0.1, autonomous_rate=0.45, episodes=12.0)  # always sampled
    samples = until(lambda: (r := table.view().rates["edge-0"]) and len(r) == 2 and r, what="version change")
    assert [(s.vlwa_version, s.success_rate, s.intervention_rate, s.autonomous_rate) for s in samples] == [
        (1, 0.4, 0.2, 0.0), (2, 0.5, 0.1, 0.45),
    ]  # fmt: skip


def test_heartbeats_on_another_nodes_key_are_refused(
    table: NodeTable, zenoh_client: Callable[[], zenoh.Session], until: Callable[..., Any]
) -> None:
    session = zenoh_client()
    hb = Heartbeat(role="inference", node_id="inf-9", sent_at=datetime.now(UTC), vlwa_version=5)
    publish(session, keys.heartbeat("inference", "inf-1"), hb)
    publish(session, keys.heartbeat("inference", "inf-2"), hb.model_copy(update={"node_id": "inf-2"}))
    until(lambda: _node(table, "inference/inf-2"), what="the honest heartbeat")
    assert _node(table, "inference/inf-9") is None and _node(table, "inference/inf-1") is None
