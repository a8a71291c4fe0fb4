"""The worker's Zenoh link: is the router there, and an outbox that keeps messages while it is not.

A Zenoh client session reconnects to a restarted router by itself and re-declares its subscribers and
liveliness token; what it cannot do is deliver a put made while no router is connected (it is dropped
silently). `Link.send` therefore queues messages while the session has no router and sends them, in
order, once it has one again. Slots also hold their robots while the link is down (operator commands,
an emergency stop among them, could not reach them), so very little queues up.

Episode summaries need more than a router: a put with no subscriber is dropped too, so a summary sent
while the edge restarts would never be forwarded, though its recording is on disk. `send(...,
until_heard=True)` keeps such a message until a subscriber matches its key (Zenoh's matching status,
seen through the router), whatever else flows meanwhile.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter, deque

import zenoh
from pydantic import BaseModel

from shared.wire.transport import publish

log = logging.getLogger(__name__)


class Link:
    """Publishing through one session, with a bounded outbox for router outages (thread-safe)."""

    def __init__(self, session: zenoh.Session, mode: str, max_backlog: int = 10_000) -> None:
        self.session = session
        self._needs_router = mode == "client"
        self._lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._backlog: deque[tuple[str, BaseModel]] = deque(maxlen=max_backlog)
        self._held: deque[tuple[str, BaseModel]] = deque(maxlen=max_backlog)
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._was_up = True
        self.down_since: float | None = None
        self.last_outage_s: float | None = None
        self.counts: Counter[str] = Counter()

    def up(self) -> bool:
        """Whether messages can leave now (a client needs a router; peers and routers always try)."""
        ok = not self._needs_router or bool(self.session.info.routers_zid())
        with self._state_lock:
            if ok == self._was_up:
                return ok
            self._was_up = ok
            if ok:
                self.last_outage_s = time.monotonic() - (self.down_since or time.monotonic())
                self.down_since = None
                log.warning("Zenoh router back after %.1f s", self.last_outage_s)
            else:
                self.down_since = time.monotonic()
                self.counts["outages"] += 1
                log.warning("Zenoh router lost: holding the envs and queueing messages until it is back")
        return ok

    @property
    def backlog(self) -> int:
        return len(self._backlog) + len(self._held)

    def send(self, key: str, msg: BaseModel, *, until_heard: bool = False) -> None:
        """Publish `msg` on `key` now, or after the outage (the oldest messages go if the backlog is full);
        with `until_heard`, not before something subscribes to `key`."""
        with self._lock:
            queue = self._held if until_heard else self._backlog
            if len(queue) == queue.maxlen:
                self.counts["dropped"] += 1
            queue.append((key, msg))
            self._flush_locked()

    def flush(self) -> None:
        with self._lock:
            self._flush_locked()

    def _flush_locked(self) -> None:
        while self._backlog and self.up():
            key, msg = self._backlog[0]
            publish(self.session, key, msg)
            self._backlog.popleft()
            self.counts["sent"] += 1
        while self._held and self.up() and self._heard(self._held[0][0]):
            key, msg = self._held.popleft()
            publish(self.session, key, msg)
            self.counts["sent"] += 1

    def _heard(self, key: str) -> bool:
        """Whether a subscriber matches `key` now."""
        if key not in self._publishers:
            self._publishers[key] = self.session.declare_publisher(key)
        return bool(self._publishers[key].matching_status.matching)
