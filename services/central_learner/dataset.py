"""The aggregated dataset of the outer loop: post-training data + successful rollouts + interventions.

Three sources, each a list of `SourceEpisode` (an episode file and the step ranges it may train on):

- ``post_training``: the curated demonstrations (a curation manifest's kept ``explicit`` episodes and
  their valid steps, or every complete episode of a directory);
- ``rollouts``: the autonomous steps of forwarded episodes that succeeded: every step of an episode
  without a takeover, and only what follows the last takeover of one with takeovers (the policy's steps
  before a takeover are the stall the operator came to fix, not behaviour to imitate);
- ``interventions``: the operators' intervention segments of forwarded episodes (their steps only,
  whether the episode succeeded or not).

A fine-tuning set draws `n` steps: `allocate` splits `n` over the sources by the mixing ratios
(renormalised over the sources that hold data), then steps are drawn uniformly within each source.
The `TrainingSet` (step references, not pixels) is what a fine-tuning job reads.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from services.central_learner.intake import StoredEpisode
from shared.recording import EpisodeReadError, episode_files, read_episode
from shared.wire.schemas.manifest import DataSummary

Source = Literal["post_training", "rollouts", "interventions"]
SOURCES: tuple[Source, ...] = ("post_training", "rollouts", "interventions")

Span = tuple[int, int]
"""Half-open step range ``[start, end)``."""


@dataclass(frozen=True)
class SourceEpisode:
    source: Source
    path: Path
    spans: tuple[Span, ...]
    episode_id: str

    @property
    def steps(self) -> int:
        return sum(e - s for s, e in self.spans)


class SampleRef(BaseModel):
    """One training step: episode file and step index."""

    model_config = ConfigDict(frozen=True)

    source: Source
    path: str
    step: int = Field(ge=0)


class TrainingSet(BaseModel):
    """What one fine-tuning round trains on."""

    samples: list[SampleRef]
    summary: DataSummary
    ratios: dict[str, float]
    available: dict[str, int] = Field(description="usable steps per source when the set was drawn")


def allocate(available: Mapping[str, int], ratios: Mapping[str, float], n: int) -> dict[str, int]:
    """Split `n` draws over the sources in proportion to `ratios`, among the sources with data, never
    drawing more from a source than it has usable steps.

    A source whose share exceeds its steps gives all of them (each once on average) and the rest of its
    share goes to the others by their ratios (why: 2 autonomous steps drawn 2,500 times made a fine-tune
    memorise them and fail everywhere, measured). The counts sum to min(n, the steps of the weighted
    sources); a source without data or without weight gets 0; the others are within 1 of their share of
    what the capped ones leave (largest-remainder rounding)."""
    if n < 0:
        raise ValueError(f"allocate: n must be >= 0, got {n}")
    counts = dict.fromkeys(available, 0)
    live = {s for s in available if available[s] > 0 and ratios.get(s, 0.0) > 0}
    capped: set[str] = set()
    while True:  # cap every source its share would exhaust; the others' shares grow, so repeat
        free = live - capped
        budget = n - sum(available[s] for s in capped)
        total = sum(ratios[s] for s in free)
        over = {s for s in free if budget * ratios[s] / total > available[s]} if free else set()
        if not over:
            break
        capped |= over
    for s in capped:
        counts[s] = available[s]
    if not free or budget <= 0:
        return counts
    exact = {s: budget * ratios[s] / total for s in free}
    for s in free:
        counts[s] = math.floor(exact[s])
    left = budget - sum(counts[s] for s in free)
    for s in sorted(free, key=lambda s: (counts[s] - exact[s], s))[:left]:
        counts[s] += 1
    return counts


def draw(episodes: Sequence[SourceEpisode], n: int, rng: np.random.Generator) -> list[SampleRef]:
    """`n` steps drawn uniformly (with replacement) over every usable step of `episodes`."""
    if n == 0:
        return []
    weights = np.array([e.steps for e in episodes], dtype=np.float64)
    if weights.sum() <= 0:
        raise ValueError("draw: no usable steps")
    picks = rng.choice(len(episodes), size=n, p=weights / weights.sum())
    out = []
    for i in picks:
        ep = episodes[int(i)]
        k = int(rng.integers(ep.steps))
        for start, end in ep.spans:  # the k-th usable step
            if k < end - start:
                out.append(SampleRef(source=ep.source, path=str(ep.path), step=start + k))
                break
            k -= end - start
    return out


def forwarded_episodes(record: StoredEpisode, path: Path) -> list[SourceEpisode]:
    """What one stored episode contributes: its autonomous finish when it succeeded (all of it without a
    takeover, the steps after the last takeover with one) and its intervention segments."""
    n = record.num_steps
    spans = tuple((s.start_step, min(s.end_step, n)) for s in record.segments if s.start_step < min(s.end_step, n))
    out = []
    if record.success:
        finish = max((end for _, end in spans), default=0)
        if finish < n:
            out.append(SourceEpisode("rollouts", path, ((finish, n),), record.episode_id))
    if spans:
        out.append(SourceEpisode("interventions", path, spans, record.episode_id))
    return out


def post_training_from_dir(directory: Path) -> list[SourceEpisode]:
    """Every complete, readable episode under `directory` (all steps)."""
    out = []
    for path in episode_files(directory):
        try:
            ep = read_episode(path, images=False)
        except EpisodeReadError:
            continue  # read_episode names the file; the curation screen reports such files
        if ep.status == "complete" and ep.num_steps > 0:
            out.append(SourceEpisode("post_training", path, ((0, ep.num_steps),), path.stem))
    return out


def post_training_from_manifest(manifest_path: Path) -> list[SourceEpisode]:
    """The kept ``explicit`` episodes of a curation manifest, on their valid steps only."""
    from services.central_learner.curation.manifest import DatasetManifest, spans_from_mask

    manifest = DatasetManifest.load(manifest_path)
    out = []
    for record in manifest.kept("explicit"):
        spans = spans_from_mask(record.valid_mask())
        if spans:
            path = manifest.episode_path(record, manifest_path)
            out.append(SourceEpisode("post_training", path, spans, record.episode_id))
    return out


class AggregatedDataset:
    """The three sources; `training_set` draws one fine-tuning set from them."""

    def __init__(self, post_training: Sequence[SourceEpisode], ratios: Mapping[str, float]) -> None:
        self.post_training = list(post_training)
        self.ratios = dict(ratios)

    def sources(self, stored: Sequence[tuple[StoredEpisode, Path]]) -> dict[Source, list[SourceEpisode]]:
        by_source: dict[Source, list[SourceEpisode]] = {s: [] for s in SOURCES}
        by_source["post_training"] = list(self.post_training)
        for record, path in stored:
            for item in forwarded_episodes(record, path):
                by_source[item.source].append(item)
        return by_source

    def training_set(self, stored: Sequence[tuple[StoredEpisode, Path]], n: int, seed: int) -> TrainingSet:
        by_source = self.sources(stored)
        available = {s: sum(e.steps for e in eps) for s, eps in by_source.items()}
        counts = allocate(available, self.ratios, n)
        rng = np.random.default_rng(seed)
        samples = [ref for s in SOURCES for ref in draw(by_source[s], counts[s], rng)]
        records = [r for r, _ in stored]
        summary = DataSummary(
            episodes=len(records) + len(self.post_training),
            successes=sum(r.success for r in records),
            interventions=sum(len(r.segments) for r in records),
            dataset_hash=_dataset_hash(by_source),
            notes=f"mix {json.dumps(counts, sort_keys=True)} of {n} steps",
        )
        return TrainingSet(samples=samples, summary=summary, ratios=self.ratios, available=available)


def _dataset_hash(by_source: Mapping[str, Sequence[SourceEpisode]]) -> str:
    """Identifies the data a set was drawn from (files and spans per source)."""
    h = hashlib.sha256()
    for source in SOURCES:
        for e in sorted(by_source[source], key=lambda e: str(e.path)):
            h.update(f"{source}\t{e.path.name}\t{e.spans}\n".encode())
    return h.hexdigest()
