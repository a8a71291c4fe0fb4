"""A node on Zenoh: a liveliness token while it lives, and heartbeats naming the versions it serves."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

import zenoh

from shared.wire import keys
from shared.wire.schemas.heartbeat import Heartbeat
from shared.wire.transport import Presence, publish

log = logging.getLogger(__name__)


class Heartbeats:
    """Declares the node's liveliness token and publishes `make()` every `interval_s` on its own thread."""

    def __init__(
        self, session: zenoh.Session, role: str, node_id: str, make: Callable[[], Heartbeat], interval_s: float
    ) -> None:
        self.key = keys.heartbeat(role, node_id)
        self._session = session
        self._make = make
        self._interval_s = interval_s
        self._stop = threading.Event()
        self._presence = Presence(session, role, node_id)
        self._thread = threading.Thread(target=self._run, name="heartbeat", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            try:
                publish(self._session, self.key, self._make(), block=False)
            except Exception:  # a heartbeat is best effort; the next one may get through
                log.exception("heartbeat failed")
            if self._stop.wait(self._interval_s):
                return

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self._presence.close()
