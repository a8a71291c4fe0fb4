"""Smoke tests of the sim_env entry points on a tiny budget."""

from __future__ import annotations

import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

from pathlib import Path

import numpy as np
from PIL import Image

from shared.sim import expert_report, snapshots


def test_expert_report_writes_rows(tmp_path: Path, capsys) -> None:
    out = tmp_path / "rows.json"
    expert_report.main(["--episodes", "1", "--tasks", "cube_in_bin", "--embodiments", "arm7", "--out", str(out)])
    rows = json.loads(out.read_text())
    assert len(rows) == 1 and rows[0]["task"] == "cube_in_bin" and rows[0]["success_rate"] == 1.0
    assert "| arm7 | cube_in_bin | pnp_easy | seen |" in capsys.readouterr().out


def test_snapshots_write_one_picture_per_robot_task(tmp_path: Path) -> None:
    snapshots.main(["--out", str(tmp_path), "--size", "32"])
    names = sorted(p.name for p in tmp_path.glob("*.png"))
    assert "sim_splits.png" in names and "sim_arm7_drawer_stow.png" in names and "sim_biarm_cubes_in_bin.png" in names
    img = np.asarray(Image.open(tmp_path / "sim_arm7_cube_in_bin.png"))
    # Caption row plus two rows of three 32 px views (each with a label strip).
    assert img.shape[1] == 3 * 32 and img.shape[0] > 2 * 32
