"""Trial GIFs and the frame sheets made from them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from shared.evaluation.video import frame_sheet, write_gif


def test_a_frame_sheet_holds_evenly_spaced_frames_in_order(tmp_path: Path) -> None:
    # Frame i is a flat grey of level 10 * i, so each sheet cell tells which frame it shows.
    frames = [np.full((8, 12, 3), 10 * i, dtype=np.uint8) for i in range(10)]
    gif = write_gif(frames, tmp_path / "trial.gif", scale=1)
    sheet = np.asarray(Image.open(frame_sheet(gif, tmp_path / "sheet.png", frames=4, columns=2)))
    assert sheet.shape == (2 * 8, 2 * 12, 3)
    cells = [sheet[r * 8 + 4, c * 12 + 6, 0] for r in range(2) for c in range(2)]
    assert cells == [0, 30, 60, 90]  # frames 0, 3, 6, 9
