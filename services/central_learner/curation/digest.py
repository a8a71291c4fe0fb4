"""`EpisodeDigest`: what curation keeps of an episode after one read (no full videos in memory).

Per-frame statistics of every recorded view, the trajectories and annotations, and composite frames
at a few evenly spaced steps (for the video encoder). Reading an episode, digesting it and dropping
the `Episode` keeps a corpus of hundreds of episodes within a few hundred MB.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from services.central_learner.curation.manifest import Source
from services.central_learner.curation.visual import FrameStats, frame_stats
from shared.core.views import VIEW_ORDER
from shared.recording import Episode, EpisodeMeta, Outcome
from shared.recording import schema as fmt

F64 = NDArray[np.float64]
U8 = NDArray[np.uint8]


def frame_indices(valid: NDArray[np.bool_], count: int) -> NDArray[np.int64]:
    """``count`` evenly spaced indices among the True entries of ``valid`` (all steps if none is)."""
    steps = np.flatnonzero(valid)
    if len(steps) == 0:
        steps = np.arange(len(valid))
    if len(steps) == 0:
        raise ValueError("cannot pick frames from an episode with no steps")
    pick = np.linspace(0, len(steps) - 1, count).round().astype(np.int64)
    return steps[pick]


def episode_frames(episode: Episode, steps: NDArray[np.int64]) -> U8:
    """(K, S, 3S, 3) composite frames (head, left, right; zeros for absent views) at ``steps``."""
    if not episode.images:
        raise ValueError(f"{episode.path}: read without images; embeddings need them")
    return np.concatenate([episode.images[v][steps] for v in VIEW_ORDER], axis=2)


@dataclass(frozen=True)
class EpisodeDigest:
    episode_id: str
    path: str
    """Relative to the data root."""
    meta: EpisodeMeta
    status: str
    num_steps: int
    missing_channels: tuple[str, ...]
    issues: tuple[str, ...]
    state: F64
    action: F64
    timestamps: dict[str, NDArray[np.int64]]
    language: str
    language_changes: tuple[tuple[int, str], ...]
    progress: NDArray[np.float32]
    confidence: NDArray[np.float32] | None
    outcome: Outcome | None
    frames: dict[str, FrameStats]
    """Views with a recorded camera channel (a missing one is the schema check's business)."""
    depth_change: dict[str, F64]
    """Views with a recorded depth channel -> (T,) share of pixels whose depth moved since the
    previous step (`depth_change`): a second sensor of the same camera, to tell a frozen colour
    stream from a scene that really stands still."""
    camera_motion: dict[str, F64]
    """Recorded views with camera poses -> (T,) how far the camera moved since the previous step:
    max(translation / 1 cm, rotation / 0.02 rad); 0 at step 0, NaN where a pose is missing."""
    clip_steps: NDArray[np.int64]
    clip_frames: NDArray[np.uint8]
    """(K, S, 3S, 3) composites at ``clip_steps``."""

    @property
    def source(self) -> Source:
        return source_kind(self.meta)

    @property
    def control_interface(self) -> str:
        return control_interface(self.meta)

    @property
    def group(self) -> str:
        """Episodes are compared only within (task, embodiment, control interface)."""
        return f"{self.meta.task}/{self.meta.embodiment}/{self.control_interface}"

    @property
    def fs(self) -> float:
        return 1.0 / self.meta.dt


def source_kind(meta: EpisodeMeta) -> Source:
    """human clips by embodiment; robot episodes from an edge actor; everything generated is sim."""
    if meta.embodiment == "human":
        return "human"
    return "robot" if meta.info.get("real_robot", False) else "sim"


def control_interface(meta: EpisodeMeta) -> str:
    """How the actions were produced (scripted expert, teleoperation, policy, ego video ...)."""
    value = meta.info.get("control_interface") or meta.producer or "unknown"
    return str(value)


DEPTH_MOTION_M = 0.005
"""A pixel's depth must move this far to count as scene motion: a camera creeping a millimetre over a
flat surface shifts many depths by 1-2 mm while its colour image stays bit-identical."""


def depth_change(depth: NDArray[np.float32]) -> F64:
    """(T, S, S) metres (NaN = no depth) -> (T,) share of pixels whose depth moved by at least
    `DEPTH_MOTION_M` (or appeared / vanished) since the previous step; 0 at step 0."""
    out = np.zeros(len(depth))
    if len(depth) < 2:
        return out
    a, b = depth[1:], depth[:-1]
    with np.errstate(invalid="ignore"):
        moved = np.abs(a - b) >= DEPTH_MOTION_M
    moved |= np.isnan(a) != np.isnan(b)
    out[1:] = moved.reshape(len(a), -1).mean(axis=1)
    return out


def camera_motion(poses: F64) -> F64:
    """(T, 4, 4) camera poses -> (T,) per-step motion in units of 1 cm or 0.02 rad, whichever is larger."""
    out = np.zeros(len(poses))
    if len(poses) < 2:
        return out
    trans = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    rel = np.swapaxes(poses[:-1, :3, :3], -1, -2) @ poses[1:, :3, :3]
    cos = (np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0
    rot = np.arccos(np.clip(cos, -1.0, 1.0))
    out[1:] = np.maximum(trans / 0.01, rot / 0.02)
    return out


def digest(episode: Episode, root: Path, clip_frames: int = 24) -> EpisodeDigest:
    """Digest an episode read with images. ``root`` is the data root its path is made relative to."""
    try:
        rel = episode.path.resolve().relative_to(root.resolve())
    except ValueError:
        rel = Path(episode.path.name)
    steps = frame_indices(np.ones(episode.num_steps, bool), clip_frames) if episode.num_steps else np.zeros(0, int)
    return EpisodeDigest(
        episode_id=rel.with_suffix("").as_posix(),
        path=rel.as_posix(),
        meta=episode.meta,
        status=episode.status,
        num_steps=episode.num_steps,
        missing_channels=episode.missing_channels,
        issues=episode.issues,
        state=episode.state,
        action=episode.action,
        timestamps=episode.timestamps,
        language=episode.language,
        language_changes=episode.language_changes,
        progress=episode.progress,
        confidence=episode.confidence,
        outcome=episode.outcome,
        frames={
            v: frame_stats(episode.images[v])
            for v in episode.meta.views
            if v in episode.images and fmt.rgb_topic(v) not in episode.missing_channels
        },
        depth_change={
            v: depth_change(depth)
            for v, depth in episode.depth.items()
            if fmt.depth_topic(v) not in episode.missing_channels
        },
        camera_motion={v: camera_motion(poses) for v, poses in episode.cam_world.items()},
        clip_steps=steps,
        clip_frames=episode_frames(episode, steps) if len(steps) else np.zeros((0, 1, 3, 3), np.uint8),
    )
