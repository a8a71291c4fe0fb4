"""Operator (human-in-the-loop) commands: HTTP bodies on the edge actor, forwarded to rollout workers."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from shared.wire.schemas.common import Id


class _Command(BaseModel):
    model_config = ConfigDict(extra="forbid")
    operator: Id = "operator"


class Takeover(_Command):
    kind: Literal["takeover"] = "takeover"
    env_id: Id


class Release(_Command):
    kind: Literal["release"] = "release"
    env_id: Id


class Correction(_Command):
    """Corrective actions for an environment under takeover: K steps, canonical (K, 130) or native (K, d_e)."""

    kind: Literal["correction"] = "correction"
    env_id: Id
    space: Literal["canonical", "native"] = "native"
    actions: list[list[float]] = Field(min_length=1, max_length=256)


class Label(_Command):
    kind: Literal["label"] = "label"
    episode_id: Id
    success: bool


class Pause(_Command):
    kind: Literal["pause"] = "pause"
    env_id: Id | None = Field(None, description="None: every environment of this edge")


class Resume(_Command):
    kind: Literal["resume"] = "resume"
    env_id: Id | None = None


class EmergencyStop(_Command):
    kind: Literal["estop"] = "estop"
    env_id: Id | None = None


OperatorCommand = Annotated[
    Takeover | Release | Correction | Label | Pause | Resume | EmergencyStop, Field(discriminator="kind")
]
