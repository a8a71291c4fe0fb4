"""Benchmark scores: aggregation by hand, and the harness on a scripted run (the expert scores 100)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from shared.evaluation.harness import HarnessConfig, run_benchmark
from shared.evaluation.scoring import TrialResult, headline, report
from shared.evaluation.trials import ExpertController, run_trial


def _trial(task: str, category: str, split: str, score: float, seed: int = 0) -> TrialResult:
    return TrialResult(task, category, split, seed, score, score == 100.0, 10, (score >= 50, score == 100))


def test_scores_aggregate_per_task_category_and_split() -> None:
    trials = [
        _trial("a", "pnp_easy", "seen", 100), _trial("a", "pnp_easy", "seen", 50),  # task a: 75
        _trial("b", "pnp_easy", "seen", 100),  # task b: 100
        _trial("c", "pnp_hard", "seen", 0), _trial("c", "pnp_hard", "seen", 50),  # task c: 25
        _trial("a", "pnp_easy", "stg", 50), _trial("c", "pnp_hard", "stg", 0),  # stg: (50 + 0) / 2
        _trial("a", "pnp_easy", "big", 100), _trial("c", "pnp_hard", "big", 100),  # big: 100
    ]  # fmt: skip
    rep = report(trials)
    seen = rep["splits"]["seen"]
    assert seen["tasks"]["a"]["score"] == 75 and seen["tasks"]["a"]["success_rate"] == 0.5
    assert seen["categories"] == {"pnp_easy": 87.5, "pnp_hard": 25.0}
    assert rep["seen_average"] == pytest.approx((75 + 100 + 25) / 3)  # every task weighs the same
    assert rep["unseen_by_split"] == {"stg": 25.0, "big": 100.0}
    assert rep["unseen_average"] == 62.5
    fig = headline(rep)
    assert fig["seen/PnP-Easy"] == 87.5 and "seen/Long-horizon" not in fig and fig["unseen/AVG"] == 62.5


def test_a_split_reports_its_held_out_trials_apart() -> None:
    held = ("colour:pink",)
    trials = [
        _trial("a", "pnp_easy", "ocag", 100), _trial("a", "pnp_easy", "ocag", 50),
        dataclasses.replace(_trial("a", "pnp_easy", "ocag", 0), held_out=held),
        dataclasses.replace(_trial("b", "pnp_easy", "ocag", 30), held_out=held),
        _trial("a", "pnp_easy", "seen", 100),
    ]  # fmt: skip
    rep = report(trials)
    assert rep["splits"]["ocag"]["held_out"] == {"trials": 2, "score": 15.0, "others_trials": 2, "others_score": 75.0}
    assert "held_out" not in rep["splits"]["seen"]
    assert trials[2].as_dict()["held_out"] == ["colour:pink"]


def test_expert_controller_scores_100(tmp_path: Path) -> None:
    """The harness end to end with a scripted 'policy': every trial succeeds, files are written."""
    config = HarnessConfig(
        splits=("seen", "stg"), trials=1, tasks=("cube_in_bin", "peg_in_hole"), videos=1, image_size=32, progress=False
    )
    rep = run_benchmark(ExpertController(), config, tmp_path, "expert")
    assert rep["seen_average"] == 100.0 and rep["unseen_average"] == 100.0
    assert all(t["success"] for t in rep["trials"]) and len(rep["trials"]) == 4
    saved = json.loads((tmp_path / "scores.json").read_text())
    assert saved["headline"]["seen/PnP-Hard"] == 100.0
    assert (tmp_path / "main_results.png").stat().st_size > 1000
    gifs = sorted((tmp_path / "videos").glob("*.gif"))
    assert [g.name for g in gifs] == [
        f"{s}-{t}-10000000.gif" for s in ("seen", "stg") for t in ("cube_in_bin", "peg_in_hole")
    ]


def test_a_controller_that_does_nothing_scores_0() -> None:
    from shared.sim import make_env

    class Still:
        def reset(self, env, seed):
            self.env = env

        def chunk(self, obs, info):
            return np.zeros((8, 130), np.float32)  # relative ee pose zero: hold the current pose

    env = make_env("arm7", "cube_in_bin", "seen", image_size=32, max_steps=24)
    trial = run_trial(env, Still(), seed=3, chunk_steps=8)
    env.close()
    assert trial.result.score == 0.0 and not trial.result.success and trial.result.steps == 24
