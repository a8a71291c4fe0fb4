"""Per-frame visual statistics and the frame-level defects of the validity screen, pure numpy.

Frames are ``(T, S, S, 3)`` uint8 RGB of one view. The statistics are cheap enough to compute for every
frame of every episode; the decisions compare each frame with its own episode's typical frame and with
a reference sharpness for the view (the median over the corpus), so a scene that is naturally smooth
is not "blurred" and one naturally busy is not "corrupted".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]
B = NDArray[np.bool_]

_LUMA = np.array([0.299, 0.587, 0.114])


@dataclass(frozen=True)
class FrameStats:
    """Per-frame statistics of one view, each ``(T,)`` float64 (pixel units 0..255).

    brightness: 99th percentile of luminance (a black frame has no bright pixel).
    sharpness: variance of the 4-neighbour Laplacian of luminance (blur lowers it).
    roughness: median absolute Laplacian of luminance. A rendered or photographed scene is smooth
        almost everywhere (edges are few), so this stays small however sharp the edges are; per-pixel
        noise or garbage makes it large.
    change: mean absolute difference to the previous frame (``change[0]`` is NaN).
    novelty: how far the frame is from both neighbours, beyond how far those are from each other:
        ``min(|I_t - I_t-1|, |I_t - I_t+1|) - |I_t-1 - I_t+1|`` (mean absolute, NaN at the ends).
        A frame that does not belong to the motion around it (garbage, a glitch) scores high.
    """

    brightness: F64
    sharpness: F64
    roughness: F64
    change: F64
    novelty: F64


def frame_stats(frames: NDArray[np.uint8]) -> FrameStats:
    """Statistics of ``(T, S, S, 3)`` uint8 frames."""
    f = np.asarray(frames)
    if f.ndim != 4 or f.shape[-1] != 3 or f.dtype != np.uint8:
        raise ValueError(f"frames must be (T, S, S, 3) uint8, got {f.shape} {f.dtype}")
    y = f.astype(np.float64) @ _LUMA
    n = len(y)
    brightness = np.percentile(y.reshape(n, -1), 99, axis=1) if n else np.zeros(0)
    lap = 4 * y[:, 1:-1, 1:-1] - y[:, :-2, 1:-1] - y[:, 2:, 1:-1] - y[:, 1:-1, :-2] - y[:, 1:-1, 2:]
    sharpness = lap.reshape(n, -1).var(axis=1) if n else np.zeros(0)
    roughness = np.median(np.abs(lap).reshape(n, -1), axis=1) if n else np.zeros(0)
    rgb = f.astype(np.int16)
    change = np.full(n, np.nan)
    novelty = np.full(n, np.nan)
    if n > 1:
        change[1:] = np.abs(np.diff(rgb, axis=0)).mean(axis=(1, 2, 3))
    if n > 2:
        skip = np.abs(rgb[2:] - rgb[:-2]).mean(axis=(1, 2, 3))
        novelty[1:-1] = np.minimum(change[1:-1], change[2:]) - skip
    return FrameStats(brightness=brightness, sharpness=sharpness, roughness=roughness, change=change, novelty=novelty)


def black_frames(stats: FrameStats, level: float) -> B:
    """Frames whose 99th-percentile luminance is below ``level`` (0..255)."""
    return stats.brightness < level


def blurred_frames(stats: FrameStats, reference_sharpness: float, ratio: float, black: B) -> B:
    """Non-black frames whose sharpness is below ``ratio`` times the reference for this view."""
    return (stats.sharpness < ratio * reference_sharpness) & ~black


def corrupted_frames(
    stats: FrameStats, reference_roughness: float, roughness_ratio: float, novelty_level: float, black: B
) -> B:
    """Non-black frames that are rough like noise or garbage (roughness above ``roughness_ratio``
    times the view's reference, and above 1 intensity level in any case), or that do not fit the
    motion of their neighbours (novelty above ``novelty_level``, mean absolute 0..255)."""
    rough = stats.roughness > roughness_ratio * max(reference_roughness, 1.0)
    glitch = np.nan_to_num(stats.novelty, nan=0.0) > novelty_level
    # Novelty compares a frame with its neighbours; a black neighbour is no yardstick (a good frame
    # between two black ones would look like a glitch).
    black_next = np.zeros_like(black)
    black_next[1:] |= black[:-1]
    black_next[:-1] |= black[1:]
    return (rough | (glitch & ~black_next)) & ~black


def runs(mask: B, min_length: int) -> B:
    """Keep only the runs of True that are at least ``min_length`` long."""
    m = np.asarray(mask, dtype=bool)
    out = np.zeros_like(m)
    padded = np.concatenate([[False], m, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    for start, end in zip(edges[::2], edges[1::2], strict=True):
        if end - start >= min_length:
            out[start:end] = True
    return out


def frozen_frames(stats: FrameStats, level: float) -> B:
    """Frames identical (mean absolute change below ``level``) to the previous one: the repeats.
    Frame 0 has no previous frame and is never a repeat."""
    return np.nan_to_num(stats.change, nan=np.inf) < level
