"""Zenoh plumbing: sessions from settings, typed publish/subscribe, node presence.

A subscriber never crashes on a bad payload: oversized, undecodable or wrong-schema messages are logged,
counted (per subscription and reason, also as the Prometheus counter ``tandem_messages_total``) and
dropped. Handlers run on Zenoh's callback thread: keep them short or hand off to a queue.
"""

from __future__ import annotations

import functools
import json
import logging
import threading
from collections import Counter
from collections.abc import Callable
from typing import Generic, TypeVar

import zenoh
from prometheus_client import Counter as PromCounter
from pydantic import BaseModel

from shared.wire import codec, keys
from shared.wire.settings import ZenohSettings

log = logging.getLogger(__name__)

M = TypeVar("M", bound=BaseModel)

MESSAGES = PromCounter(
    "tandem_messages", "Zenoh messages received, by subscription and outcome", ["subscription", "outcome"]
)

_init_zenoh_log = functools.cache(lambda: zenoh.init_log_from_env_or("error"))


def zenoh_config(settings: ZenohSettings) -> zenoh.Config:
    """A zenoh.Config from settings (multicast scouting off unless asked for)."""
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(settings.mode))
    if settings.connect:
        cfg.insert_json5("connect/endpoints", json.dumps(settings.connect))
    if settings.listen:
        cfg.insert_json5("listen/endpoints", json.dumps(settings.listen))
    cfg.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast_scouting))
    # Clients keep retrying a lost router instead of giving up, so a router restart is survivable;
    # capping the backoff at 1 s (Zenoh's default grows to 4 s) bounds how long a restart costs.
    if settings.mode == "client":
        cfg.insert_json5("connect/timeout_ms", json.dumps(int(settings.timeout_s * 1000)))
    cfg.insert_json5(
        "connect/retry", json.dumps({"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2})
    )
    return cfg


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a Zenoh session; fails with a clear message when no router can be reached in time."""
    _init_zenoh_log()
    try:
        return zenoh.open(zenoh_config(settings))
    except zenoh.ZError as exc:
        raise ConnectionError(
            f"cannot open a Zenoh {settings.mode} session (connect={settings.connect}, listen={settings.listen}): {exc}"
        ) from exc


def publish(session: zenoh.Session, key: str, msg: BaseModel, *, block: bool = True) -> None:
    """Encode and put `msg` on `key`.

    `block=True` uses CongestionControl.BLOCK: the default DROP silently loses large payloads.
    """
    session.put(
        key,
        codec.encode(msg),
        congestion_control=zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP,
    )


class Subscription(Generic[M]):
    """A typed subscriber: decodes each sample into `model` and calls `handler(msg, key)`."""

    def __init__(
        self,
        session: zenoh.Session,
        key_expr: str,
        model: type[M],
        handler: Callable[[M, str], None],
        *,
        max_bytes: int = codec.MAX_PAYLOAD_BYTES,
        name: str | None = None,
    ) -> None:
        self.key_expr = key_expr
        self.model = model
        self.name = name or key_expr
        self._handler = handler
        self._max_bytes = max_bytes
        self._lock = threading.Lock()
        self.counts: Counter[str] = Counter()
        self._sub = session.declare_subscriber(key_expr, self._on_sample)

    def _count(self, outcome: str) -> None:
        with self._lock:
            self.counts[outcome] += 1
        MESSAGES.labels(self.name, outcome).inc()

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        payload = sample.payload
        if len(payload) > self._max_bytes:
            log.warning("%s: dropped %d-byte payload on %s (limit %d)", self.name, len(payload), key, self._max_bytes)
            self._count("dropped_oversized")
            return
        try:
            msg = codec.decode(payload.to_bytes(), self.model, max_bytes=self._max_bytes)
        except codec.DecodeError as exc:
            log.warning("%s: dropped malformed payload on %s: %.300s", self.name, key, exc)
            self._count("dropped_malformed")
            return
        try:
            self._handler(msg, key)
        except Exception:
            log.exception("%s: handler failed on %s", self.name, key)
            self._count("handler_error")
            return
        self._count("ok")

    @property
    def dropped(self) -> int:
        with self._lock:
            return sum(n for outcome, n in self.counts.items() if outcome.startswith("dropped"))

    def close(self) -> None:
        self._sub.undeclare()


class Presence:
    """This node's liveliness token: others see `tandem/alive/<role>/<node_id>` while the session lives."""

    def __init__(self, session: zenoh.Session, role: str, node_id: str) -> None:
        self.key = keys.alive(role, node_id)
        self._token = session.liveliness().declare_token(self.key)

    def close(self) -> None:
        self._token.undeclare()


def watch_presence(session: zenoh.Session, on_change: Callable[[str, str, bool], None]) -> zenoh.Subscriber:
    """Call `on_change(role, node_id, alive)` for every node that appears or disappears (and those alive now)."""

    def _on_sample(sample: zenoh.Sample) -> None:
        try:
            role, node = keys.split_node_key(str(sample.key_expr))
        except ValueError:
            log.warning("ignoring liveliness key %s", sample.key_expr)
            return
        on_change(role, node, sample.kind == zenoh.SampleKind.PUT)

    return session.liveliness().declare_subscriber(keys.ALIVE_ALL, _on_sample, history=True)
