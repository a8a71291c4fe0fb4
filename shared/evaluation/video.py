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


def frame_sheet(gif: Path, out: Path, *, frames: int = 24, columns: int = 4) -> Path:
    """A PNG grid of `frames` evenly spaced frames of a trial GIF (read row by row), for a document."""
    if frames < 1 or columns < 1:
        raise ValueError(f"frame_sheet: frames and columns must be >= 1, got {frames}, {columns}")
    with Image.open(gif) as video:
        n = getattr(video, "n_frames", 1)
        picks = np.linspace(0, n - 1, min(frames, n)).round().astype(int)
        images = []
        for i in picks:
            video.seek(int(i))
            images.append(video.convert("RGB"))
    w, h = images[0].size
    rows = -(-len(images) // columns)
    sheet = Image.new("RGB", (w * columns, h * rows), "white")
    for k, im in enumerate(images):
        sheet.paste(im, ((k % columns) * w, (k // columns) * h))
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out)
    return out


if __name__ == "__main__":
    import argparse

    p = argparse.ArgumentParser(description="a PNG frame sheet of a harness trial GIF")
    p.add_argument("gif", type=Path)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--frames", type=int, default=24)
    p.add_argument("--columns", type=int, default=4)
    a = p.parse_args()
    print(frame_sheet(a.gif, a.out, frames=a.frames, columns=a.columns))
