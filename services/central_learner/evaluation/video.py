"""Trial videos as animated GIFs (Pillow): one frame per control step, played at the control rate."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from PIL import Image


def write_gif(frames: Sequence[NDArray[np.uint8]], path: Path, fps: float = 10.0, scale: int = 2) -> Path:
    """frames: (H, W, 3) uint8, all the same size; upscaled by `scale` (nearest) so 64 px views stay readable."""
    if not frames:
        raise ValueError(f"write_gif {path}: no frames")
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    if scale != 1:
        w, h = images[0].size
        images = [im.resize((w * scale, h * scale), Image.Resampling.NEAREST) for im in images]
    path.parent.mkdir(parents=True, exist_ok=True)
    # The last frame holds for a second so the outcome is visible before the loop restarts.
    durations = [round(1000 / fps)] * (len(images) - 1) + [1000]
    images[0].save(path, save_all=True, append_images=images[1:], duration=durations, loop=0, optimize=True)
    return path
