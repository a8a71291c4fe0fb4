"""The curated dataset manifest: the one file training stages read to know what to train on.

For every episode found under the data root: whether it is kept, which alignment channels it feeds
(``explicit``: canonical actions; ``implicit``: latent actions and the world model), which timesteps
are unusable (half-open ``[start, end)`` step ranges), and, for each removal or finding, why. Paths
are relative to ``data_root`` so the manifest stays valid when the data moves with it.
"""

from __future__ import annotations

from datetime import datetime
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, field_validator

MANIFEST_VERSION = 1

Channel = Literal["explicit", "implicit"]
Source = Literal["robot", "sim", "human"]

Reason = Literal[
    # validity screen: data structure
    "schema",
    "language",
    "timestamps",
    # validity screen: visual quality
    "black_frames",
    "corrupted_frames",
    "blurred_frames",
    "frozen_frames",
    "static_segment",
    # validity screen: state-action correctness
    "inactivity",
    "extreme_values",
    "action_state_mismatch",
    # validity screen: cross-modal consistency
    "instruction_mismatch",
    # group-relative curation
    "near_duplicate",
    "low_quality",
]
SCREEN_REASONS: tuple[Reason, ...] = (
    "schema",
    "language",
    "timestamps",
    "black_frames",
    "corrupted_frames",
    "blurred_frames",
    "frozen_frames",
    "static_segment",
    "inactivity",
    "extreme_values",
    "action_state_mismatch",
    "instruction_mismatch",
)
CURATION_REASONS: tuple[Reason, ...] = ("near_duplicate", "low_quality")

Span = tuple[int, int]
"""Half-open step range ``[start, end)``."""


class Finding(BaseModel):
    """One problem found in an episode. ``spans`` empty means the whole episode is affected."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    reason: Reason
    detail: str = Field(description="what was measured, in words a person can check")
    spans: tuple[Span, ...] = ()

    @field_validator("spans")
    @classmethod
    def _ordered(cls, spans: tuple[Span, ...]) -> tuple[Span, ...]:
        for start, end in spans:
            if not 0 <= start < end:
                raise ValueError(f"span [{start}, {end}) must satisfy 0 <= start < end")
        return spans


class EpisodeRecord(BaseModel):
    """The curation outcome of one episode."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    episode_id: str
    path: str = Field(description="the episode file, relative to the manifest's data_root")
    source: Source
    embodiment: str
    task: str
    control_interface: str
    group: str = Field(description="task/embodiment/control_interface: episodes are compared within it")
    num_steps: int = Field(ge=0)
    kept: bool
    channels: tuple[Channel, ...] = Field(description="empty when the episode is removed")
    invalid_spans: tuple[Span, ...] = Field(
        default=(), description="steps not to train on, even when the episode is kept"
    )
    removed_by: tuple[Finding, ...] = Field(default=(), description="why it was removed (empty if kept)")
    findings: tuple[Finding, ...] = Field(default=(), description="every screen finding, fatal or not")
    quality: dict[str, float] = Field(default_factory=dict, description="raw quality metrics")
    quality_score: float | None = Field(None, description="group-relative quality (higher is better)")
    cluster: int | None = Field(None, description="SemDeDup cluster within the group")
    duplicate_of: str | None = Field(None, description="the kept episode this one duplicates")
    protected: str = Field("", description="why a kept episode was exempt from quality removal")
    pose_confidence: float | None = Field(None, description="mean per-frame pose confidence (human)")
    routing: str = Field("", description="why the episode feeds the channels it does")
    provenance: dict[str, Any] = Field(
        default_factory=dict, description="why the episode was made (its recording's meta.info provenance)"
    )

    def valid_mask(self) -> NDArray[np.bool_]:
        """(num_steps,) True where a step may be used for training."""
        mask = np.ones(self.num_steps, dtype=bool)
        for start, end in self.invalid_spans:
            mask[start:end] = False
        return mask


class UnreadableFile(BaseModel):
    """A file under the data root that could not be read as an episode (removed as ``schema``)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    path: str
    reason: str


class DatasetManifest(BaseModel):
    """All episodes under one data root and how curation routed them."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    version: int = MANIFEST_VERSION
    created_at: datetime
    data_root: str = Field(description="directory the episode paths are relative to")
    config: dict[str, Any] = Field(description="the curation settings that produced this manifest")
    episodes: tuple[EpisodeRecord, ...]
    unreadable: tuple[UnreadableFile, ...] = ()

    def kept(self, channel: Channel | None = None) -> list[EpisodeRecord]:
        """Kept episodes, optionally only those feeding ``channel``."""
        return [e for e in self.episodes if e.kept and (channel is None or channel in e.channels)]

    def episode_path(self, record: EpisodeRecord, manifest_path: Path | None = None) -> Path:
        """Absolute location of an episode; a relative data_root is taken relative to the manifest."""
        root = Path(self.data_root)
        if not root.is_absolute() and manifest_path is not None:
            root = manifest_path.parent / root
        return root / record.path

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.model_dump_json(indent=1))

    @classmethod
    def load(cls, path: Path) -> DatasetManifest:
        try:
            text = path.read_text()
        except FileNotFoundError:
            raise FileNotFoundError(f"no dataset manifest at {path}") from None
        manifest = cls.model_validate_json(text)
        if manifest.version != MANIFEST_VERSION:
            raise ValueError(f"{path}: manifest version {manifest.version}, expected {MANIFEST_VERSION}")
        return manifest


def merge_spans(spans: list[Span] | tuple[Span, ...]) -> tuple[Span, ...]:
    """Sorted union of half-open step ranges (touching ranges merge)."""
    out: list[list[int]] = []
    for start, end in sorted(spans):
        if out and start <= out[-1][1]:
            out[-1][1] = max(out[-1][1], end)
        else:
            out.append([start, end])
    return tuple((s, e) for s, e in out)


def spans_from_mask(mask: NDArray[np.bool_]) -> tuple[Span, ...]:
    """(T,) bool -> half-open ranges where it is True."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return tuple((int(s), int(e)) for s, e in zip(edges[::2], edges[1::2], strict=True))


def span_length(spans: tuple[Span, ...] | list[Span]) -> int:
    return sum(e - s for s, e in merge_spans(list(spans)))
