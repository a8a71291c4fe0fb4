"""The scaling study: one command end to end on the tiny recipe."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from services.central_learner import scaling
from shared.sim.generate import GenerateConfig, generate
from tests.training.conftest import S, tiny_recipe, write_recipe


@pytest.mark.slow
def test_the_study_trains_every_share_and_reports_scores_loss_and_coverage(episodes_dir: Path, tmp_path: Path) -> None:
    validation = tmp_path / "validation"
    generate(
        GenerateConfig(
            source="human", task="cube_in_bin", episodes=2, out=validation, seed=77, noise=0.3, image_size=S,
            unreliable_fraction=0.0, missing_fraction=0.0, show_progress=False,
        )
    )  # fmt: skip
    config = write_recipe(tmp_path / "tiny.yaml", tiny_recipe(episodes_dir, tmp_path / "unused"))
    out = tmp_path / "scaling"
    argv = ["--config", str(config), "--shares", "1.0", "0.5", "--validation", str(validation), "--trials", "1"]
    result = scaling.main([*argv, "--splits", "seen", "--out", str(out), "--no-progress"])
    rows = {r["share"]: r for r in result["rows"]}
    assert sorted(rows) == [0.5, 1.0]
    s1 = {s: json.loads((scaling.share_dir(out, s) / "stage1" / "manifest.json").read_text()) for s in rows}
    assert [s1[s]["data"]["clips_per_source"]["human"] for s in (0.5, 1.0)] == [1, 2]  # the share was read
    for r in rows.values():
        assert r["validation"]["clips"] == 2 and r["validation"]["fm"] > 0 and r["cpu_minutes"] > 0
        assert 0 <= r["seen_average"] <= 100
    cov = result["coverage"]
    assert cov["clips"] == {0.5: 1, 1.0: 2} and cov["by_share"][0.5] <= cov["by_share"][1.0]
    for name in ("scaling.json", "scaling.md", "scaling.png", "coverage.png"):
        assert (out / name).stat().st_size > 100, name
    assert "| 0.5 | 1 |" in (out / "scaling.md").read_text()
