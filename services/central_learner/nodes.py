"""The node view: who is there (liveliness), what each serves (heartbeats), and how fast versions reach them.

`NodeTable` watches three things on Zenoh:

- liveliness tokens (`shared.wire.transport.watch_presence`): a node is ``alive`` while its token exists;
- heartbeats (`keys.HEARTBEAT_ALL`): role, served VLWA and residual versions, URL, stats; a node whose
  last heartbeat is older than `stale_s` is ``stale``;
- weight announcements (`keys.WEIGHTS_ANNOUNCE`, signature checked): each starts a `SyncEntry` with its
  announcement time.

A node's swap to an announced version is the first heartbeat that reports that version after the
announcement; its sync latency is the heartbeat's send time minus the announcement time (so it is an
upper bound, late by at most one heartbeat interval). A node that first appeared after the announcement
is marked ``joined`` (its latency says nothing about sync). The timeline is kept in Redis, so it survives
a restart of the central learner. Edge actors' heartbeats also carry their success and intervention
rates; the table samples them per edge, with the version the edge served at the time.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from datetime import UTC, datetime

import redis
import zenoh
from pydantic import BaseModel, Field, ValidationError

from services.central_learner.metrics import Metrics
from shared.wire import keys
from shared.wire.schemas.heartbeat import Heartbeat
from shared.wire.schemas.manifest import WeightAnnouncement
from shared.wire.signing import SignatureError, verify_announcement
from shared.wire.transport import Subscription, watch_presence

log = logging.getLogger(__name__)

TIMELINE = "tandem:central:timeline"
"""Redis hash: announcement sequence -> `SyncEntry` JSON."""

SYNCED_ROLES = ("inference", "edge_actor", "sim_env")
"""Roles that load (or act with) the VLWA: the ones a version must reach."""


class NodeState(BaseModel):
    role: str
    node_id: str
    alive: bool
    first_seen: datetime
    last_heartbeat: datetime | None = Field(None, description="when the last heartbeat arrived")
    age_s: float | None = Field(None, description="seconds since the last heartbeat")
    stale: bool = Field(description="alive but without a heartbeat for stale_s (or never sent one)")
    vlwa_version: int | None = None
    residual_versions: dict[str, int] = Field(default_factory=dict)
    url: str | None = None
    stats: dict[str, float] = Field(default_factory=dict)


class NodeSwap(BaseModel):
    role: str
    node_id: str
    at: datetime
    latency_s: float = Field(description="heartbeat send time minus announcement time")
    joined: bool = Field(False, description="the node appeared after the announcement (latency is not a sync)")


class SyncEntry(BaseModel):
    sequence: int
    version: int
    reason: str
    announced_at: datetime
    swaps: dict[str, NodeSwap] = Field(default_factory=dict, description="'role/node' -> its swap")
    pending: list[str] = Field(default_factory=list, description="alive nodes not serving it yet (latest only)")


class RateSample(BaseModel):
    t: datetime
    vlwa_version: int | None
    success_rate: float
    intervention_rate: float
    autonomous_rate: float = Field(0.0, description="succeeded without the operator (an older edge sends none)")
    episodes: float


class NodeView(BaseModel):
    nodes: list[NodeState]
    timeline: list[SyncEntry] = Field(description="newest announcement first")
    rates: dict[str, list[RateSample]] = Field(description="edge id -> sampled rates, oldest first")


class _Node:
    def __init__(self, role: str, node_id: str, now: float) -> None:
        self.role = role
        self.node_id = node_id
        self.alive = True
        self.first_seen = now
        self.received: float | None = None
        self.heartbeat: Heartbeat | None = None


def _dt(t: float) -> datetime:
    return datetime.fromtimestamp(t, UTC)


class NodeTable:
    """See the module docstring. Handlers run on Zenoh threads; `view()` copies under one lock."""

    def __init__(
        self,
        session: zenoh.Session,
        key: bytes,
        metrics: Metrics,
        *,
        client: redis.Redis | None = None,
        stale_s: float = 10.0,
        rate_sample_s: float = 2.0,
        rate_history: int = 720,
        timeline_length: int = 200,
    ) -> None:
        self._session = session
        self._key = key
        self._metrics = metrics
        self._redis = client
        self.stale_s = stale_s
        self.rate_sample_s = rate_sample_s
        self._rate_history = rate_history
        self._timeline_length = timeline_length
        self._lock = threading.Lock()
        self._nodes: dict[str, _Node] = {}
        self._timeline: dict[int, SyncEntry] = {}
        self._rates: dict[str, deque[RateSample]] = {}
        self._subs: list[Subscription] = []
        self._presence: zenoh.Subscriber | None = None
        self.changes = 0
        """grows with every change of what `view()` shows (the dashboard stream waits on it)"""
        self._changed = threading.Condition(self._lock)

    def start(self) -> NodeTable:
        if self._redis is not None:
            for raw in self._redis.hvals(TIMELINE):
                try:
                    entry = SyncEntry.model_validate_json(raw)
                except ValidationError as exc:
                    log.warning("ignoring a damaged timeline entry in %s: %s", TIMELINE, exc)
                    continue
                self._timeline[entry.sequence] = entry
        self._subs = [
            Subscription(self._session, keys.HEARTBEAT_ALL, Heartbeat, self._on_heartbeat, name="central-heartbeats"),
            Subscription(
                self._session, keys.WEIGHTS_ANNOUNCE, WeightAnnouncement, self._on_announcement, name="central-sync"
            ),
        ]
        self._presence = watch_presence(self._session, self._on_presence)
        return self

    def close(self) -> None:
        for sub in self._subs:
            sub.close()
        if self._presence is not None:
            self._presence.undeclare()

    # ----- Zenoh handlers ----------------------------------------------------------------------------

    def _on_presence(self, role: str, node_id: str, alive: bool) -> None:
        now = time.time()
        with self._lock:
            node = self._nodes.get(f"{role}/{node_id}")
            if node is None:
                if not alive:
                    return
                node = self._nodes[f"{role}/{node_id}"] = _Node(role, node_id, now)
            node.alive = alive
            self._touch()

    def _on_heartbeat(self, hb: Heartbeat, key: str) -> None:
        if keys.split_node_key(key) != (hb.role, hb.node_id):
            raise ValueError(f"heartbeat of {hb.role}/{hb.node_id} on {key}")  # counted as a handler error
        now = time.time()
        name = f"{hb.role}/{hb.node_id}"
        with self._lock:
            node = self._nodes.get(name)
            if node is None:
                node = self._nodes[name] = _Node(hb.role, hb.node_id, now)
            node.received, node.heartbeat = now, hb
            if hb.vlwa_version is not None and hb.role in SYNCED_ROLES:
                self._record_swap(node, hb, now)
            if hb.role == "edge_actor" and "success_rate" in hb.stats:
                self._sample_rates(hb, now)
            self._touch()

    def _on_announcement(self, ann: WeightAnnouncement, key: str) -> None:
        try:
            verify_announcement(ann, self._key)
        except SignatureError as exc:
            raise ValueError(f"unsigned announcement ignored: {exc}") from None  # counted as a handler error
        with self._lock:
            if ann.sequence in self._timeline:
                return  # a re-announcement (catch-up, restart): the first time counts
            entry = SyncEntry(
                sequence=ann.sequence, version=ann.manifest.version, reason=ann.reason, announced_at=_dt(time.time())
            )
            self._timeline[ann.sequence] = entry
            for old in sorted(self._timeline)[: -self._timeline_length]:
                del self._timeline[old]
            # Nodes already serving that version (a rollback to what they never left) have it now.
            for node in self._nodes.values():
                hb = node.heartbeat
                if hb is not None and hb.role in SYNCED_ROLES and hb.vlwa_version == entry.version:
                    self._record_swap(node, hb, time.time())
            self._save(entry)
            self._touch()

    # ----- bookkeeping (under the lock) ---------------------------------------------------------------

    def _record_swap(self, node: _Node, hb: Heartbeat, now: float) -> None:
        name = f"{node.role}/{node.node_id}"
        matching = [e for e in self._timeline.values() if e.version == hb.vlwa_version]
        if not matching:
            return
        entry = max(matching, key=lambda e: e.sequence)
        if name in entry.swaps:
            return
        announced = entry.announced_at.timestamp()
        # The node's own clock says when it sent the heartbeat; clamp it into what this side observed.
        at = min(max(hb.sent_at.timestamp(), announced), now)
        joined = node.first_seen > announced
        entry.swaps[name] = NodeSwap(
            role=node.role, node_id=node.node_id, at=_dt(at), latency_s=at - announced, joined=joined
        )
        if not joined:
            self._metrics.sync_seconds.labels(node.role).observe(at - announced)
        self._save(entry)

    def _sample_rates(self, hb: Heartbeat, now: float) -> None:
        history = self._rates.setdefault(hb.node_id, deque(maxlen=self._rate_history))
        recent = history and now - history[-1].t.timestamp() < self.rate_sample_s
        if recent and history[-1].vlwa_version == hb.vlwa_version:
            return  # sampled recently, and no version change to mark
        history.append(
            RateSample(
                t=_dt(now),
                vlwa_version=hb.vlwa_version,
                success_rate=hb.stats["success_rate"],
                intervention_rate=hb.stats.get("intervention_rate", 0.0),
                autonomous_rate=hb.stats.get("autonomous_rate", 0.0),
                episodes=hb.stats.get("episodes", 0.0),
            )
        )

    def _save(self, entry: SyncEntry) -> None:
        if self._redis is None:
            return
        try:
            self._redis.hset(TIMELINE, str(entry.sequence), entry.model_dump_json())
        except redis.RedisError as exc:  # the view stays right in memory; a restart would lose this change
            log.warning("could not save sync timeline entry %d: %s", entry.sequence, exc)

    def _touch(self) -> None:
        self.changes += 1
        self._changed.notify_all()

    # ----- reading ------------------------------------------------------------------------------------

    def wait_change(self, seen: int, timeout_s: float) -> int:
        """Block until `changes` exceeds `seen` (or the timeout); returns `changes`."""
        with self._changed:
            self._changed.wait_for(lambda: self.changes > seen, timeout_s)
            return self.changes

    def view(self) -> NodeView:
        now = time.time()
        with self._lock:
            nodes = [self._state(n, now) for n in self._nodes.values()]
            timeline = [e.model_copy(deep=True) for e in sorted(self._timeline.values(), key=lambda e: -e.sequence)]
            rates = {edge: list(samples) for edge, samples in self._rates.items()}
        if timeline:
            latest = timeline[0]
            latest.pending = sorted(
                f"{n.role}/{n.node_id}"
                for n in nodes
                if n.alive and n.role in SYNCED_ROLES and f"{n.role}/{n.node_id}" not in latest.swaps
            )
        by_state: dict[tuple[str, str], int] = {}
        for n in nodes:
            state = "gone" if not n.alive else "stale" if n.stale else "live"
            by_state[(n.role, state)] = by_state.get((n.role, state), 0) + 1
        for role in sorted({n.role for n in nodes}):
            for state in ("live", "stale", "gone"):
                self._metrics.nodes.labels(role, state).set(by_state.get((role, state), 0))
        nodes.sort(key=lambda n: (n.role, n.node_id))
        return NodeView(nodes=nodes, timeline=timeline, rates=rates)

    def _state(self, node: _Node, now: float) -> NodeState:
        hb = node.heartbeat
        age = None if node.received is None else now - node.received
        return NodeState(
            role=node.role,
            node_id=node.node_id,
            alive=node.alive,
            first_seen=_dt(node.first_seen),
            last_heartbeat=None if node.received is None else _dt(node.received),
            age_s=age,
            stale=node.alive and (age is None or age > self.stale_s),
            vlwa_version=None if hb is None else hb.vlwa_version,
            residual_versions={} if hb is None else dict(hb.residual_versions),
            url=None if hb is None else hb.url,
            stats={} if hb is None else dict(hb.stats),
        )
