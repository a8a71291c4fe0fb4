"""Operator commands: checked against what the edge knows, audited, then applied and forwarded.

Order per command: validate (unknown environment or episode -> 404, a correction without a takeover or
a takeover held by someone else -> 409, actions of the wrong width -> 422), write the audit entry (if
Redis cannot take it the command is refused with 503 and nothing happens), then apply: environment
commands update the edge's table and go to the rollout worker on ``keys.control(edge, env)`` (or
``control(edge, "all")`` for a pause/resume/stop of every environment); a label updates the episode and,
when it turns an unforwarded episode into a success, forwards it to the central learner.
"""

from __future__ import annotations

import logging
import math

import redis
import zenoh
from pydantic import BaseModel

from services.edge_actor.audit import AuditLog
from services.edge_actor.envs import ALL_ENVS, EnvTable
from services.edge_actor.forwarder import Forwarder
from services.edge_actor.metrics import Metrics
from shared.core.canonical import CANONICAL_DIM
from shared.core.embodiments import get_embodiment
from shared.wire import keys
from shared.wire.schemas.operator import Correction, EmergencyStop, Label, Pause, Release, Resume, Takeover
from shared.wire.transport import publish

log = logging.getLogger(__name__)

Command = Takeover | Release | Correction | Label | Pause | Resume | EmergencyStop


class CommandRefusedError(Exception):
    def __init__(self, status: int, detail: str) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail


class CommandResult(BaseModel):
    accepted: bool
    kind: str
    audit_id: str
    control_key: str | None = None
    forwarded: bool | None = None


class Operator:
    def __init__(
        self,
        session: zenoh.Session,
        edge_id: str,
        *,
        envs: EnvTable,
        audit: AuditLog,
        forwarder: Forwarder,
        metrics: Metrics,
    ) -> None:
        self._session = session
        self.edge_id = edge_id
        self.envs = envs
        self.audit = audit
        self.forwarder = forwarder
        self.metrics = metrics

    def execute(self, cmd: Command, client: str | None) -> CommandResult:
        try:
            self._validate(cmd)
            try:
                audit_id = self.audit.operator(cmd, client=client)
            except redis.RedisError as exc:
                raise CommandRefusedError(503, f"the audit log is unavailable, command not applied: {exc}") from None
        except CommandRefusedError:
            self.metrics.operator.labels(cmd.kind, "refused").inc()
            raise
        result = self._apply(cmd, audit_id)
        self.metrics.operator.labels(cmd.kind, "accepted").inc()
        return result

    # ----- checks --------------------------------------------------------------------------------

    def _validate(self, cmd: Command) -> None:
        if isinstance(cmd, Label):
            if self.envs.episode(cmd.episode_id) is None:
                raise CommandRefusedError(404, f"episode_id: no recent episode {cmd.episode_id!r} on this edge")
            return
        env_id = cmd.env_id
        if env_id is None:
            return
        env = self.envs.get(env_id)
        if env is None:
            raise CommandRefusedError(404, f"env_id: no environment {env_id!r} on this edge")
        if isinstance(cmd, Takeover) and env.takeover not in (None, cmd.operator):
            raise CommandRefusedError(409, f"env_id: {env_id} is already taken over by {env.takeover!r}")
        if isinstance(cmd, Release | Correction) and env.takeover is None:
            raise CommandRefusedError(409, f"env_id: {env_id} is not under takeover")
        if isinstance(cmd, Correction):
            if env.embodiment is None:
                raise CommandRefusedError(409, f"env_id: {env_id}'s embodiment is not known yet")
            width = CANONICAL_DIM if cmd.space == "canonical" else get_embodiment(env.embodiment).native_dim
            bad = [i for i, row in enumerate(cmd.actions) if len(row) != width]
            if bad:
                raise CommandRefusedError(
                    422, f"actions: rows {bad[:5]} do not have {width} values ({cmd.space}, {env.embodiment})"
                )
            if not all(math.isfinite(x) for row in cmd.actions for x in row):
                raise CommandRefusedError(422, "actions: values must be finite")

    # ----- effects -------------------------------------------------------------------------------

    def _apply(self, cmd: Command, audit_id: str) -> CommandResult:
        if isinstance(cmd, Label):
            return self._label(cmd, audit_id)
        if not isinstance(cmd, Correction):
            self.envs.apply(cmd)
        key = keys.control(self.edge_id, cmd.env_id if cmd.env_id is not None else ALL_ENVS)
        publish(self._session, key, cmd)
        return CommandResult(accepted=True, kind=cmd.kind, audit_id=audit_id, control_key=key)

    def _label(self, cmd: Label, audit_id: str) -> CommandResult:
        record = self.envs.update_episode(cmd.episode_id, label=cmd.success)
        assert record is not None  # validated
        forwarded = record.forwarded
        if cmd.success and not record.forwarded:
            forwarded = self.forwarder.submit(record.summary, True, record.segments, labelled=True)
            self.envs.update_episode(cmd.episode_id, forwarded=forwarded)
        elif not cmd.success and record.forwarded and record.summary.success:
            log.warning("episode %s was forwarded as a success before the label said failure", cmd.episode_id)
        return CommandResult(accepted=True, kind=cmd.kind, audit_id=audit_id, forwarded=forwarded)
