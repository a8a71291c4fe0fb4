"""What an edge actor forwards to the central learner: one Redis Stream entry per episode worth learning from.

Stream `STREAM` (consumer group `GROUP`): each entry has the fields ``episode_id`` (plain text, for
inspection) and ``payload`` (`shared.wire.codec` msgpack of a `ForwardedEpisode`). An episode is forwarded when
it succeeded (summary or operator label) or holds at least one intervention segment; the entry carries
the MCAP recording's bytes, or only its path when the edge and the central learner share a volume. The
central learner acknowledges (XACK) an entry only after storing it durably, so nothing is lost while it
is down; the edge adds each episode at most once (`FORWARDED_SET`, updated in the same transaction).
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import BaseModel, Field, model_validator

from shared.wire import codec
from shared.wire.schemas.common import Id
from shared.wire.schemas.transition import EpisodeSummary
from shared.wire.schemas.wire_bytes import WireBytes

STREAM = "tandem:episodes"
GROUP = "central"
FORWARDED_SET = "tandem:episodes:forwarded"
"""episode ids already added to `STREAM` (the edge's exactly-once guard)"""


class InterventionSegment(BaseModel):
    """A run of consecutive intervention decisions, as recording steps [start_step, end_step)."""

    start_step: int = Field(ge=0)
    end_step: int = Field(ge=0)
    decisions: int = Field(ge=1, description="transitions (executed chunks) in the segment")


class ForwardedEpisode(BaseModel):
    edge_id: Id
    summary: EpisodeSummary
    success: bool = Field(description="the summary's success, or the operator's label when one was given")
    labelled: bool = Field(False, description="True when `success` comes from an operator label")
    segments: list[InterventionSegment] = Field(default_factory=list)
    mcap: WireBytes | None = Field(None, description="the episode's MCAP file")
    path: str | None = Field(None, description="the MCAP file on a volume shared with the central learner")
    forwarded_at: datetime

    @model_validator(mode="after")
    def _one_recording(self) -> ForwardedEpisode:
        if (self.mcap is None) == (self.path is None):
            raise ValueError("a forwarded episode carries exactly one of mcap (bytes) and path")
        return self


def entry_fields(episode: ForwardedEpisode) -> dict[str, Any]:
    """The Redis Stream fields of one entry."""
    return {"episode_id": episode.summary.episode_id, "payload": codec.encode(episode)}


def parse_entry(fields: dict[bytes, bytes]) -> ForwardedEpisode:
    """Inverse of `entry_fields` (raises `codec.DecodeError` for a malformed entry)."""
    payload = fields.get(b"payload")
    if payload is None:
        raise codec.DecodeError("stream entry has no 'payload' field")
    return codec.decode(payload, ForwardedEpisode)
