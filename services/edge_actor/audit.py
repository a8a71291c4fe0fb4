"""The edge's audit trail in Redis: every operator action, and the learner's notable events.

Two streams per edge (capped at `maxlen` entries each, approximately):

- ``tandem:edge:<edge_id>:audit``: one entry per accepted operator command, written *before* the
  command takes effect (if Redis cannot take it, the command is refused): time, operator, environment
  or episode, command kind, the command as JSON, the client address.
- ``tandem:edge:<edge_id>:events``: VLWA refreshes, warm-ups, adapter publications, restores.

Entries never hold credentials (the bearer token is checked before a command is built and is not part
of any command model).
"""

from __future__ import annotations

import json
import logging
from datetime import UTC, datetime
from typing import Any

import redis
from pydantic import BaseModel

log = logging.getLogger(__name__)


def audit_key(edge_id: str) -> str:
    return f"tandem:edge:{edge_id}:audit"


def events_key(edge_id: str) -> str:
    return f"tandem:edge:{edge_id}:events"


def _now() -> str:
    return datetime.now(UTC).isoformat()


class AuditLog:
    def __init__(self, client: redis.Redis, edge_id: str, *, maxlen: int = 100_000) -> None:
        self._redis = client
        self.edge_id = edge_id
        self.maxlen = maxlen

    def operator(self, command: BaseModel, *, client: str | None) -> str:
        """Record an operator command (raises `redis.RedisError` if it cannot be recorded)."""
        body = command.model_dump(mode="json")
        entry = {
            "time": _now(),
            "operator": str(body.get("operator", "")),
            "kind": str(body.get("kind", type(command).__name__)),
            "env_id": str(body.get("env_id") or ""),
            "episode_id": str(body.get("episode_id") or ""),
            "command": json.dumps(body, sort_keys=True),
            "client": client or "",
        }
        entry_id = self._redis.xadd(audit_key(self.edge_id), entry, maxlen=self.maxlen, approximate=True)
        log.info(
            "operator %s: %s env=%s episode=%s", entry["operator"], entry["kind"], entry["env_id"] or "-",
            entry["episode_id"] or "-",
        )  # fmt: skip
        return entry_id.decode()

    def event(self, kind: str, **fields: Any) -> str | None:
        """Record a learner event; best effort (an unreachable Redis is logged, not raised)."""
        entry = {"time": _now(), "kind": kind, "fields": json.dumps(fields, sort_keys=True, default=str)}
        log.info("event %s: %s", kind, entry["fields"])
        try:
            return self._redis.xadd(events_key(self.edge_id), entry, maxlen=self.maxlen, approximate=True).decode()
        except redis.RedisError as exc:
            log.warning("could not record event %s: %s", kind, exc)
            return None

    def recent(self, key: str, count: int = 100) -> list[dict[str, str]]:
        """The newest `count` entries of `key`, oldest first, decoded."""
        entries = self._redis.xrevrange(key, count=count)
        return [
            {"id": eid.decode(), **{k.decode(): v.decode() for k, v in fields.items()}}
            for eid, fields in reversed(entries)
        ]
