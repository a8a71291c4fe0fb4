"""One acquisition round end to end on the tiny recipe: gaps, episodes with provenance, retraining, scores."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from services.central_learner import acquire, train
from shared.recording import read_episode
from tests.training.conftest import tiny_recipe, write_recipe


@pytest.mark.slow
def test_a_targeted_round_fills_gaps_retrains_and_reports(episodes_dir: Path, tmp_path: Path) -> None:
    config = write_recipe(tmp_path / "tiny.yaml", tiny_recipe(episodes_dir, tmp_path / "base"))
    train.main(["all", "--config", str(config), "--no-progress"])
    base_stage1 = sorted(p.name for p in (tmp_path / "base" / "stage1").iterdir())
    out = tmp_path / "acq"
    result = acquire.main([
        "--config", str(config), "--base", str(tmp_path / "base"), "--episodes", "2", "--plan", "targeted",
        "--top", "1", "--splits", "seen", "--trials", "1", "--out", str(out), "--no-progress",
    ])  # fmt: skip
    (request,) = result["requests"]
    gap = request["provenance"]["gap"]
    assert gap == "{factor}={value}".format(**result["gaps"][0]) and request["episodes"] == 2
    assert result["curation"] == {"generated": 2, "kept": 2}
    kept = sorted((out / "targeted-r0" / "kept").iterdir())
    assert [read_episode(p, images=False).meta.info["provenance"]["gap"] for p in kept] == [gap, gap]
    s2 = json.loads((out / "targeted-r0" / "run" / "stage2" / "manifest.json").read_text())
    assert s2["data"]["episodes"] > 0 and (out / "targeted-r0" / "run" / "stage3" / "policy").is_dir()
    assert sorted(p.name for p in (tmp_path / "base" / "stage1").iterdir()) == base_stage1  # base untouched
    c = result["coverage"]
    assert 0 <= c["before"] <= c["after"] <= 1  # more corpus never covers less
    assert result["weakest"]["before"] <= min(result["success_before"].values()) + 1e-9
    assert "| factor value | success before | after |" in (out / "targeted-r0" / "round.md").read_text()
