"""Stage-1 data: video clips of every source, and the draws the frame AE, the LAM and the LAC-WM train on.

A `Clip` keeps one episode's composites (T, S, 3S, 3) uint8, its view presence, depth composites
(metres, 0 = none, float16 to halve the memory), the instruction and, for the diagnostics only, the
end-effector translation between frames in the head-camera frame of the earlier one.

Draws (`pairs`, `windows`) pick the source uniformly first, so a source with many clips does not
drown the others (the issue's "pairs sampled independently from the arm7, biarm and human sources"),
then a clip in proportion to its usable steps, then a step.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor
from tqdm import tqdm

from services.central_learner.training.episodes import EpisodeRef, load
from services.central_learner.training.samples import observation
from shared.core.embodiments import get_embodiment
from shared.core.views import VIEW_ORDER
from shared.recording import Episode
from shared.vlwa.frame_ae import FrameAutoencoder
from shared.vlwa.lam import LatentActionModel
from shared.vlwa.observation import Observation


@dataclass(frozen=True)
class Clip:
    source: str
    images: Tensor  # (T, S, 3S, 3) uint8
    present: Tensor  # (3,) bool
    depth: Tensor | None  # (T, S, 3S) float16 metres, 0 = none
    instruction: str
    ee_motion: np.ndarray  # (T, 3 * sides) ee translation from t to t + 1, head-camera frame of t (NaN at the end)
    ee_right: np.ndarray  # (T, 3) the right (or only) side's part of ee_motion

    def __len__(self) -> int:
        return int(self.images.shape[0])


def ee_motion(ep: Episode, gap: int) -> tuple[np.ndarray, np.ndarray]:
    """Per step t: ee translation t -> t + gap in the head-camera frame of t, all sides, and the right side."""
    cam = ep.cam_world["head"]
    T = len(cam)
    sides = [s for s in ("left", "right") if s in ep.ee_world]
    parts = []
    for side in sides:
        p = ep.ee_world[side][:, :3, 3]
        d = np.full((T, 3), np.nan)
        d[: T - gap] = np.einsum("tji,tj->ti", cam[: T - gap, :3, :3], p[gap:] - p[: T - gap])
        parts.append(d)
    allsides = np.concatenate(parts, axis=1) if parts else np.full((T, 0), np.nan)
    right = parts[sides.index("right")] if "right" in sides else (parts[-1] if parts else np.full((T, 3), np.nan))
    return allsides, right


def load_clips(refs: Sequence[EpisodeRef], image_size: int, gap: int, progress: bool = True) -> list[Clip]:
    clips = []
    for ref in tqdm(refs, desc="reading clips", disable=not progress, dynamic_ncols=True):
        ep = load(ref, depth=True)
        # A clip is one stretch of consecutive usable frames: the longest span.
        start, end = max(ref.spans, key=lambda s: s[1] - s[0])
        if end - start <= gap:
            continue
        comps, present = zip(*(observation(ep, t, image_size) for t in range(start, end)), strict=True)
        depth = None
        if ep.depth:
            emb = get_embodiment(ep.meta.embodiment)
            views = [
                np.nan_to_num(ep.depth[v][start:end], nan=0.0)
                if v in ep.depth and v in emb.views
                else np.zeros((end - start, image_size, image_size), np.float32)
                for v in VIEW_ORDER
            ]
            depth = torch.from_numpy(np.concatenate(views, axis=2).astype(np.float16))
        motion, right = ee_motion(ep, gap)
        clips.append(
            Clip(
                ref.source,
                torch.from_numpy(np.stack(comps)),
                torch.from_numpy(present[0]),
                depth,
                ep.language,
                motion[start:end],
                right[start:end],
            )
        )
    return clips


class ClipSampler:
    """Uniform over sources, then clips weighted by their usable start steps, then a start step."""

    def __init__(self, clips: Sequence[Clip], span: int) -> None:
        """`span`: frames after the start step a draw needs (gap for a pair, K * gap for a WM window)."""
        self.clips = list(clips)
        self.span = span
        self.by_source: dict[str, list[int]] = {}
        for i, c in enumerate(self.clips):
            if len(c) > span:
                self.by_source.setdefault(c.source, []).append(i)
        if not self.by_source:
            raise ValueError(f"no clip is longer than {span} frames")
        self.sources = sorted(self.by_source)

    def draw(self, rng: np.random.Generator, n: int) -> list[tuple[int, int]]:
        out = []
        for s in rng.integers(len(self.sources), size=n):
            idx = self.by_source[self.sources[int(s)]]
            w = np.array([len(self.clips[i]) - self.span for i in idx], dtype=np.float64)
            c = idx[int(rng.choice(len(idx), p=w / w.sum()))]
            out.append((c, int(rng.integers(len(self.clips[c]) - self.span))))
        return out


def frames_batch(clips: Sequence[Clip], draws: Sequence[tuple[int, int]]) -> tuple[Tensor, Tensor]:
    """Composites (B, S, 3S, 3) and presence (B, 3) at the drawn steps."""
    return (
        torch.stack([clips[c].images[t] for c, t in draws]),
        torch.stack([clips[c].present for c, t in draws]),
    )


def pairs_batch(
    clips: Sequence[Clip], draws: Sequence[tuple[int, int]], gap: int
) -> tuple[Tensor, Tensor, Tensor, Tensor | None]:
    """(o_t, o_t+gap, presence, depth of o_t+gap or None when any drawn clip lacks depth)."""
    o_t, present = frames_batch(clips, draws)
    o_t1 = torch.stack([clips[c].images[t + gap] for c, t in draws])
    depth = None
    if all(clips[c].depth is not None for c, _ in draws):
        depth = torch.stack([clips[c].depth[t + gap] for c, t in draws]).float()  # type: ignore[index]
    return o_t, o_t1, present, depth


def label_clips(lam: LatentActionModel, clips: Sequence[Clip], gap: int, batch: int = 256) -> list[Tensor]:
    """Posterior means z_t of every transition t -> t + gap of every clip: (T - gap, z_dim) each."""
    labels = []
    with torch.no_grad():
        for c in clips:
            n = len(c) - gap
            zs = [
                lam.encode_mean(c.images[s : min(s + batch, n)], c.images[s + gap : min(s + batch, n) + gap])
                for s in range(0, n, batch)
            ]
            labels.append(torch.cat(zs))
    return labels


def encode_clips(ae: FrameAutoencoder, clips: Sequence[Clip], batch: int = 256) -> list[Tensor]:
    """Standardised frame-AE latents (T, 3, c, g, g) of every frame of every clip."""
    with torch.no_grad():
        return [torch.cat([ae.encode(c.images[s : s + batch]) for s in range(0, len(c), batch)]) for c in clips]


def wm_batch(
    clips: Sequence[Clip],
    latents: Sequence[Tensor],
    labels: Sequence[Tensor] | None,
    draws: Sequence[tuple[int, int]],
    *,
    gap: int,
    horizon: int,
    text: tuple[Tensor, Tensor],
) -> tuple[Observation, Tensor, Tensor | None, Tensor]:
    """(observation o_t with instruction, future latents (B, K, 3, c, g, g), latent chunk (B, K, z) or None,
    o_t's own latent (B, 3, c, g, g)).

    text: every clip's instruction ids and validity, (n_clips, L) each.
    """
    images, present = frames_batch(clips, draws)
    rows = torch.tensor([c for c, _ in draws])
    ids, valid = text[0][rows], text[1][rows]
    offsets = gap * torch.arange(1, horizon + 1)
    future = torch.stack([latents[c][t + offsets] for c, t in draws])
    chunk = None
    if labels is not None:
        chunk = torch.stack([labels[c][t + offsets - gap] for c, t in draws])
    current = torch.stack([latents[c][t] for c, t in draws])
    return Observation(images, present, ids, valid), future, chunk, current
