"""Node presence: a heartbeat carries the versions a node serves (liveliness tokens say only "alive")."""

from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel, Field

from shared.wire.schemas.common import Id, Role


class Heartbeat(BaseModel):
    role: Role
    node_id: Id
    sent_at: datetime
    vlwa_version: int | None = Field(None, description="the VLWA version this node serves or trains against")
    residual_versions: dict[str, int] = Field(default_factory=dict, description="adapter name -> version")
    url: str | None = Field(None, description="the node's HTTP API, if it has one")
    stats: dict[str, float] = Field(default_factory=dict, description="e.g. success rate, requests/s")
