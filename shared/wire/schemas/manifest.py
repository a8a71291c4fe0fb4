"""Versioned weights: the manifest of a published VLWA (or residual adapter) and its announcements."""

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from shared.wire.schemas.common import Id, Sha256
from shared.wire.schemas.wire_bytes import WireBytes

ManifestStatus = Literal["candidate", "published", "rejected", "superseded"]


class DataSummary(BaseModel):
    """What a version was trained on."""

    episodes: int = Field(0, ge=0)
    successes: int = Field(0, ge=0)
    interventions: int = Field(0, ge=0)
    dataset_hash: str | None = None
    notes: str = ""


class WeightManifest(BaseModel):
    """The record of one weight version. Signed with HMAC-SHA256 over all other fields (`shared.wire.signing`)."""

    model_config = ConfigDict(frozen=True)

    kind: Literal["vlwa", "residual"] = "vlwa"
    name: Id = Field("vlwa", description="the weights' lineage, e.g. 'vlwa' or an edge's adapter id")
    version: int = Field(ge=1, description="monotonic within `name`")
    parent: int | None = Field(None, ge=1)
    sha256: Sha256
    size: int = Field(ge=0)
    created_at: datetime
    data: DataSummary = Field(default_factory=DataSummary)
    metrics: dict[str, float] = Field(default_factory=dict)
    status: ManifestStatus = "candidate"
    trained_against: int | None = Field(None, description="for residual adapters: the VLWA version")
    signature: str | None = Field(None, description="hex HMAC-SHA256; nodes refuse manifests without it")


class WeightAnnouncement(BaseModel):
    """ "Version N is current": sent on publish and on rollback. `sequence` only grows, so a rollback to an
    older version still supersedes earlier announcements."""

    manifest: WeightManifest
    sequence: int = Field(ge=1)
    reason: Literal["publish", "rollback"] = "publish"
    chunk_size: int = Field(ge=1, description="bytes per chunk served by the blob queryable")
    chunks: int = Field(ge=0)
    inline: WireBytes | None = Field(None, description="small blobs (residual adapters) travel inline")
    signature: str | None = Field(
        None,
        description="hex HMAC-SHA256 over every field but `inline` (covered by the manifest's sha256), so a "
        "replayed manifest cannot be re-announced with a new sequence or reason; nodes refuse it without",
    )
