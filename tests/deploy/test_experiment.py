"""`make experiment`: the report on synthetic records (table, JSON, figure), and a tiny run of the real stack."""

from __future__ import annotations

import json
import math
from datetime import UTC, datetime
from pathlib import Path

import pytest
from PIL import Image

from deploy.experiment_report import PAPER, STRATEGIES, RunResult, TrainingStats, shape_check, write_report
from shared.evaluation.remote import Evaluation
from shared.evaluation.scoring import operator_share, wilson
from shared.wire.schemas.transition import EpisodeSummary

TASKS = ("cube_in_bin", "block_on_mat")


def evaluation(label: str, successes: int, n: int = 20) -> Evaluation:
    seeds = tuple(range(n))
    return Evaluation(
        label, seeds, tuple(i < successes for i in seeds), tuple(100.0 if i < successes else 50.0 for i in seeds),
        model_versions=(2,), adapter_versions=(3,),
    )  # fmt: skip


def summary(i: int, *, success: bool, interventions: int, version: int) -> EpisodeSummary:
    now = datetime.now(UTC)
    return EpisodeSummary(
        edge_id="edge-0", env_id="sim-0.0", episode_id=f"ep-{i}", task="cube_in_bin", embodiment="arm7", split="stg",
        seed=i, steps=100, task_score=100.0 if success else 50.0, success=success, complete=True,
        interventions=interventions, intervention_steps=20 * interventions, recording=f"sim-0/ep-{i}.mcap",
        model_version=version, started_at=now, ended_at=now,
    )  # fmt: skip


def meta() -> dict:
    return {
        "command": 'make experiment ARGS="--episodes 4"', "checkpoint": "var/checkpoints/starter",
        "post_training": "var/datasets/post_training", "cpus": 2, "load_start": (1.0, 2.0, 3.0),
        "load_end": (4.0, 5.0, 6.0), "wall_s": 600.0, "finished": "2026-12-24 12:00 UTC",
        "machine": "Test CPU, 2 cores, no GPU",
        "load_1min": {"mean": 3.5, "max": 7.0, "samples": 40},
        "config": {"split": "near", "episodes": 4, "envs": 2, "stall_decisions": 2, "round_at": 0.5,
                   "finetune_steps": 100, "finetune_samples": 256, "finetune_lr": 3e-4, "anchor": 1.0,
                   "merge": 1.0, "guard_tasks": ["cube_in_bin"], "gate_seeds": 6,
                   "eval_seeds": 20, "bound": 0.05, "gate": ["approach", "grasp", "place"]},
    }  # fmt: skip


def synthetic(rates: dict[str, tuple[int, int, int, int]]) -> list[RunResult]:
    round_report = {
        "outcome": "published", "candidate_version": 2, "candidate_scores": {"success_rate": 0.5},
        "base_scores": {"success_rate": 0.25}, "samples": {"post_training": 128}, "seconds": {"finetune": 30.0},
    }  # fmt: skip
    return [
        RunResult(
            task=task,
            strategy=s.name,
            evaluation=evaluation(f"{task} / {s.name}", k),
            training=TrainingStats.of([summary(0, success=True, interventions=1, version=1)]),
            rounds=(round_report,) if s.outer else (),
            seconds=60.0,
        )
        for task, ks in rates.items()
        for s, k in zip(STRATEGIES, ks, strict=True)
    ]


def test_operator_share_weighs_episodes_by_their_steps() -> None:
    # 100 steps each, 20 driven per intervention: 0, 20 and 60 of 300 steps.
    episodes = [summary(i, success=True, interventions=k, version=1) for i, k in enumerate((0, 1, 3))]
    assert operator_share(episodes) == pytest.approx(80 / 300)
    assert operator_share(episodes[:1]) == 0.0
    assert math.isnan(operator_share([]))


def test_wilson_interval_known_values() -> None:
    lo, hi = wilson(0, 20)
    assert lo == 0.0 and hi == pytest.approx(0.1611, abs=1e-3)
    lo, hi = wilson(10, 20)
    assert (lo, hi) == (pytest.approx(0.2993, abs=1e-3), pytest.approx(0.7007, abs=1e-3))
    assert wilson(0, 0) == (0.0, 1.0)


def test_training_stats_count_successes_interventions_and_versions() -> None:
    eps = [
        summary(0, success=True, interventions=0, version=1),
        summary(1, success=True, interventions=2, version=1),
        summary(2, success=False, interventions=1, version=2),
    ]
    assert TrainingStats.of(eps) == TrainingStats(
        episodes=3, successes=2, autonomous=1, with_intervention=2, by_version=((1, 2), (2, 1))
    )


def test_shape_check_reads_the_ordering() -> None:
    results = synthetic({"cube_in_bin": (2, 8, 10, 16), "block_on_mat": (10, 5, 5, 2)})
    assert shape_check(results, "cube_in_bin").count("yes") == 3
    assert shape_check(results, "block_on_mat").count("yes") == 0
    assert shape_check(results[:3], "cube_in_bin") == "not all four strategies ran"


def test_report_writes_json_table_and_figure(tmp_path: Path) -> None:
    results = synthetic({"cube_in_bin": (5, 9, 12, 14), "block_on_mat": (5, 7, 8, 10)})
    paths = write_report(tmp_path, results, meta())
    assert [p.name for p in paths] == ["rl_experiment.json", "rl_experiment.md", "rl_experiment.png"]

    data = json.loads(paths[0].read_text())
    rows = data["results"]
    assert [(r["task"], r["strategy"]) for r in rows] == [(t, s.name) for t in TASKS for s in STRATEGIES]
    assert rows[1]["successes"] == 9 and rows[1]["n"] == 20 and rows[1]["success_rate"] == 0.45
    assert rows[1]["wilson95"] == pytest.approx(list(wilson(9, 20)))
    assert data["paper_real_robot_percent"]["mouse"] == list(PAPER["mouse"])

    md = paths[1].read_text()
    assert 'make experiment ARGS="--episodes 4"' in md
    assert "finished 2026-12-24 12:00 UTC on Test CPU, 2 cores, no GPU" in md
    table = [line for line in md.splitlines() if line.startswith(("| cube_in_bin", "| block_on_mat"))]
    assert "| cube_in_bin | Inner loop only | 45% (9/20) |" in md
    assert "| block_on_mat | Inner + outer loop | 50% (10/20) |" in md
    assert "| 70% / 50% |" in md  # the paper's inner+outer numbers beside ours
    assert len([line for line in table if "%" in line.split("|")[3]]) == 8  # one success row per task x strategy
    assert md.count("| published | v2 |") == 4  # the outer strategies' rounds

    assert "wall time 10.0 min" in md and "comparison is at the floor" not in md
    with Image.open(paths[2]) as img:
        assert img.format == "PNG" and img.width > 800 and img.height > 300


def test_report_says_when_every_policy_failed(tmp_path: Path) -> None:
    write_report(tmp_path, synthetic({"cube_in_bin": (0, 0, 0, 0)}), meta())
    assert "comparison is at the floor" in (tmp_path / "rl_experiment.md").read_text()


@pytest.mark.slow
def test_tiny_experiment_on_the_real_stack(tmp_path: Path) -> None:
    """Random-init VLWA, one task, 2 episodes per strategy, 2 seeds: all four strategies end in the report."""
    from deploy.experiment import main
    from deploy.rl_stack import generate_demos
    from shared.vlwa import VLWAPolicy

    checkpoint = tmp_path / "random-init"
    VLWAPolicy.random_init(seed=0, version="random-init").save(checkpoint)
    demos = generate_demos(tmp_path / "demos", "cube_in_bin", 2, seed=3)
    out = tmp_path / "out"
    main(["--checkpoint", str(checkpoint), "--post-training", str(demos), "--smoke", "--out", str(out),
          "--work", str(tmp_path / "work")])  # fmt: skip
    data = json.loads((out / "rl_experiment.json").read_text())
    assert [r["strategy"] for r in data["results"]] == [s.name for s in STRATEGIES]
    assert all(r["n"] == 2 and r["task"] == "cube_in_bin" for r in data["results"])
    by = {r["strategy"]: r for r in data["results"]}
    assert by["original"]["training"]["episodes"] == 0 and by["inner"]["training"]["episodes"] == 2
    assert by["inner"]["adapter_version"] is not None and by["outer"]["adapter_version"] is None
    assert [x["outcome"] for x in by["outer"]["rounds"]] in (["published"], ["rejected"])
    assert "| cube_in_bin | Inner + outer loop |" in (out / "rl_experiment.md").read_text()
    assert (out / "rl_experiment.png").stat().st_size > 10_000
