"""`curate`: data directory -> dataset manifest, in the paper's order.

1. read and digest every episode (unreadable files are listed, not fatal);
2. validity screen against the corpus's own reference (which steps are unusable, which episodes go);
3. quality features and a video embedding of each episode that passed;
4. per group (task, embodiment, control interface): SemDeDup and quality-relative selection;
5. routing of the kept episodes to the alignment channels.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from services.central_learner.curation.dedup import SelectionConfig, select_group
from services.central_learner.curation.digest import EpisodeDigest, digest
from services.central_learner.curation.embed import EncoderConfig, VideoEncoder, fit_encoder
from services.central_learner.curation.manifest import (
    DatasetManifest,
    EpisodeRecord,
    Finding,
    UnreadableFile,
)
from services.central_learner.curation.quality import group_scores, quality_features
from services.central_learner.curation.reference import build_reference
from services.central_learner.curation.routing import RoutingConfig, route
from services.central_learner.curation.screen import ScreenConfig, ScreenResult, screen_episode
from shared.recording import EpisodeReadError, episode_files, read_episode
from shared.recording.dataset import unfinished_files


@dataclass(frozen=True)
class CurationConfig:
    screen: ScreenConfig = field(default_factory=ScreenConfig)
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    routing: RoutingConfig = field(default_factory=RoutingConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    clip_frames: int = 24
    """Composite frames kept per episode for the video encoder (evenly spaced)."""


@dataclass(frozen=True)
class Curation:
    """The manifest plus what the report and benchmarks look at."""

    manifest: DatasetManifest
    digests: tuple[EpisodeDigest, ...]
    screens: tuple[ScreenResult, ...]
    embeddings: dict[str, NDArray[np.float32]]
    """episode id -> embedding, for the episodes that passed the screen."""
    encoder: VideoEncoder | None


@dataclass(frozen=True)
class GroupOutcome:
    """What group-relative curation decided for one episode."""

    cluster: int
    score: float
    protected: str
    reason: str
    """"" (kept), "near_duplicate" or "low_quality"."""
    duplicate_of: str | None
    similarity: float


def read_digests(
    data_dir: Path, clip_frames: int, progress: bool = True
) -> tuple[list[EpisodeDigest], list[UnreadableFile]]:
    """Digest every episode under ``data_dir``; files that cannot be read are returned with why."""
    root = data_dir.resolve()
    bad = [UnreadableFile(path=p.relative_to(root).as_posix(), reason="unfinished") for p in unfinished_files(root)]
    digests = []
    for path in tqdm(episode_files(root), desc="read episodes", disable=not progress):
        try:
            digests.append(digest(read_episode(path), root, clip_frames))
        except EpisodeReadError as e:
            bad.append(UnreadableFile(path=path.relative_to(root).as_posix(), reason=e.reason))
    return digests, bad


def _valid_mask(num_steps: int, screen: ScreenResult) -> NDArray[np.bool_]:
    mask = np.ones(num_steps, dtype=bool)
    for start, end in screen.invalid_spans:
        mask[start:end] = False
    return mask


def _quality(d: EpisodeDigest, valid: NDArray[np.bool_], routing: RoutingConfig) -> dict[str, float]:
    """Quality features; the trajectory ones only where the trajectory will be trained on. A human
    clip routed to implicit alignment only is judged by its outcome alone: the jitter of an unreliable
    pose estimate says nothing about the demonstration its video shows."""
    score = d.outcome.task_score if d.outcome else 0.0
    if "explicit" not in route(d.source, d.confidence, routing).channels:
        return {"task_score": float(score)}
    return quality_features(d.state, d.meta.embodiment, d.fs, valid, score)


def _clip(d: EpisodeDigest, valid: NDArray[np.bool_]) -> NDArray[np.uint8]:
    ok = valid[d.clip_steps]
    return d.clip_frames[ok] if ok.any() else d.clip_frames


def curate(
    data_dir: Path,
    config: CurationConfig = CurationConfig(),
    encoder: VideoEncoder | None = None,
    progress: bool = True,
) -> Curation:
    """Curate every episode under ``data_dir``. Without an ``encoder`` one is trained on the episodes
    that pass the screen."""
    digests, unreadable = read_digests(data_dir, config.clip_frames, progress)
    ref = build_reference(digests, config.screen.black_level, config.screen.max_lag)
    screens = [screen_episode(d, ref, config.screen) for d in tqdm(digests, desc="screen", disable=not progress)]
    valid = [_valid_mask(d.num_steps, s) for d, s in zip(digests, screens, strict=True)]
    passed = [i for i, s in enumerate(screens) if s.passed]

    features = {i: _quality(digests[i], valid[i], config.routing) for i in passed}
    embeddings: dict[str, NDArray[np.float32]] = {}
    if passed:
        clips = [_clip(digests[i], valid[i]) for i in passed]
        if encoder is None:
            encoder = fit_encoder(clips, config.encoder, progress=progress)
        for i, e in zip(passed, encoder.embed_clips(clips), strict=True):
            embeddings[digests[i].episode_id] = e

    outcomes: dict[int, GroupOutcome] = {}
    groups: dict[str, list[int]] = {}
    for i in passed:
        groups.setdefault(digests[i].group, []).append(i)
    for members in groups.values():
        scores = group_scores([features[i] for i in members])
        emb = np.stack([embeddings[digests[i].episode_id] for i in members])
        # Only episodes with a trajectory to judge are judged; implicit-only clips are deduplicated.
        judged = np.array([len(features[i]) > 1 for i in members])
        sel = select_group(emb, scores, config.selection, judged=judged)
        for j, i in enumerate(members):
            dup = int(sel.duplicate_of[j])
            outcomes[i] = GroupOutcome(
                cluster=int(sel.cluster[j]),
                score=float(scores[j]),
                protected=str(sel.protected[j]),
                reason=str(sel.reason[j]),
                duplicate_of=digests[members[dup]].episode_id if dup >= 0 else None,
                similarity=float(sel.similarity[j]),
            )

    records = [
        _record(d, screens[i], features.get(i, {}), outcomes.get(i), config.routing) for i, d in enumerate(digests)
    ]
    manifest = DatasetManifest(
        created_at=datetime.now(UTC),
        data_root=str(data_dir),
        config=_jsonable(asdict(config)),
        episodes=tuple(records),
        unreadable=tuple(unreadable),
    )
    return Curation(manifest, tuple(digests), tuple(screens), embeddings, encoder)


def _record(
    d: EpisodeDigest,
    screen: ScreenResult,
    quality: dict[str, float],
    outcome: GroupOutcome | None,
    routing: RoutingConfig,
) -> EpisodeRecord:
    removed_by = list(screen.removed_by)
    if outcome is not None and outcome.reason == "near_duplicate":
        detail = f"cosine similarity {outcome.similarity:.4f} to kept episode {outcome.duplicate_of}"
        removed_by.append(Finding(reason="near_duplicate", detail=detail))
    elif outcome is not None and outcome.reason == "low_quality":
        detail = f"group-relative quality {outcome.score:.2f}, far below its cluster {outcome.cluster} and group"
        removed_by.append(Finding(reason="low_quality", detail=detail))
    kept = not removed_by
    r = route(d.source, d.confidence, routing) if kept else None
    confidence = float(np.nanmean(d.confidence)) if d.confidence is not None and d.num_steps else None
    return EpisodeRecord(
        episode_id=d.episode_id,
        path=d.path,
        source=d.source,
        embodiment=d.meta.embodiment,
        task=d.meta.task,
        control_interface=d.control_interface,
        group=d.group,
        num_steps=d.num_steps,
        kept=kept,
        channels=r.channels if r else (),
        invalid_spans=screen.invalid_spans,
        removed_by=tuple(removed_by),
        findings=screen.findings,
        quality={k: v for k, v in quality.items() if np.isfinite(v)},
        quality_score=outcome.score if outcome else None,
        cluster=outcome.cluster if outcome else None,
        duplicate_of=outcome.duplicate_of if outcome and outcome.reason == "near_duplicate" else None,
        provenance=dict(d.meta.info.get("provenance", {})),
        protected=outcome.protected if outcome else "",
        pose_confidence=r.pose_confidence if r and r.pose_confidence is not None else confidence,
        routing=r.why if r else "removed",
    )


def _jsonable(value: object) -> object:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value
