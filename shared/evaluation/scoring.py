"""Benchmark scores from trial outcomes (pure): per task, per category, per split, seen and unseen.

Following the paper's protocol, a trial's score is its task score (0-100, from the fraction of
subtasks completed), a task's score is the mean over its trials, a category's score is the mean over
its tasks, and a split's average is the mean over its tasks (every task weighs the same). The seen
average is the ``seen`` split's; the unseen average is the mean of the unseen splits' averages
(``stg``, ``ocag``, ``big``), each of which is reported too.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from shared.wire.schemas.transition import EpisodeSummary

CATEGORY_ORDER = ("pnp_easy", "pnp_hard", "long_horizon")
CATEGORY_NAMES = {"pnp_easy": "PnP-Easy", "pnp_hard": "PnP-Hard", "long_horizon": "Long-horizon"}
UNSEEN_SPLITS = ("stg", "ocag", "big")
SPLIT_NAMES = {"seen": "Seen", "stg": "STG", "ocag": "OCAG", "big": "BIG"}


@dataclass(frozen=True)
class TrialResult:
    task: str
    category: str
    split: str
    seed: int
    score: float
    """task score at the end of the trial, 0-100"""
    success: bool
    steps: int
    subtasks_done: tuple[bool, ...]
    held_out: tuple[str, ...] = ()
    """the `shared.sim.variation.HELD_OUT` values the trial's scene shows (no broad corpus showed them)"""

    def as_dict(self) -> dict[str, object]:
        return {
            "task": self.task,
            "category": self.category,
            "split": self.split,
            "seed": self.seed,
            "score": self.score,
            "success": self.success,
            "steps": self.steps,
            "subtasks_done": list(self.subtasks_done),
            "held_out": list(self.held_out),
        }


def task_scores(results: Iterable[TrialResult]) -> dict[str, dict[str, object]]:
    """task -> {category, score (mean), success_rate, trials, scores} for one split's trials."""
    by_task: dict[str, list[TrialResult]] = {}
    for r in results:
        by_task.setdefault(r.task, []).append(r)
    return {
        task: {
            "category": rs[0].category,
            "score": float(np.mean([r.score for r in rs])),
            "success_rate": float(np.mean([r.success for r in rs])),
            "trials": len(rs),
            "scores": [r.score for r in rs],
        }
        for task, rs in by_task.items()
    }


def split_summary(results: Sequence[TrialResult]) -> dict[str, object]:
    """One split: its tasks, its category scores (categories without a task are left out) and its average."""
    tasks = task_scores(results)
    categories = {}
    for cat in CATEGORY_ORDER:
        scores = [float(t["score"]) for t in tasks.values() if t["category"] == cat]  # type: ignore[arg-type]
        if scores:
            categories[cat] = float(np.mean(scores))
    average = float(np.mean([float(t["score"]) for t in tasks.values()])) if tasks else float("nan")  # type: ignore[arg-type]
    success = float(np.mean([r.success for r in results])) if results else float("nan")
    out = {"tasks": tasks, "categories": categories, "average": average, "success_rate": success}
    held = [r for r in results if r.held_out]
    if held:  # what a broad corpus showed against what no corpus did: each a mean over its own trials
        shown = [r for r in results if not r.held_out]
        out["held_out"] = {
            "trials": len(held),
            "score": float(np.mean([r.score for r in held])),
            "others_trials": len(shown),
            "others_score": float(np.mean([r.score for r in shown])) if shown else float("nan"),
        }
    return out


def report(results: Sequence[TrialResult]) -> dict[str, object]:
    """Every split's summary, the seen average and the unseen average (when those splits were run)."""
    splits: dict[str, list[TrialResult]] = {}
    for r in results:
        splits.setdefault(r.split, []).append(r)
    summaries = {name: split_summary(rs) for name, rs in splits.items()}
    out: dict[str, object] = {"splits": summaries}
    if "seen" in summaries:
        out["seen_average"] = summaries["seen"]["average"]
    unseen = {s: summaries[s]["average"] for s in UNSEEN_SPLITS if s in summaries}
    if unseen:
        out["unseen_by_split"] = unseen
        out["unseen_average"] = float(np.mean(list(unseen.values())))  # type: ignore[arg-type]
    return out


def headline(rep: Mapping[str, object]) -> dict[str, float]:
    """The figures of the main-results figure: seen categories and average, unseen splits and average."""
    splits: Mapping[str, Mapping[str, object]] = rep["splits"]  # type: ignore[assignment]
    out: dict[str, float] = {}
    if "seen" in splits:
        cats: Mapping[str, float] = splits["seen"]["categories"]  # type: ignore[assignment]
        for cat in CATEGORY_ORDER:
            if cat in cats:
                out[f"seen/{CATEGORY_NAMES[cat]}"] = float(cats[cat])
        out["seen/AVG"] = float(rep["seen_average"])  # type: ignore[arg-type]
    for s in UNSEEN_SPLITS:
        if s in splits:
            out[f"unseen/{SPLIT_NAMES[s]}"] = float(splits[s]["average"])  # type: ignore[arg-type]
    if "unseen_average" in rep:
        out["unseen/AVG"] = float(rep["unseen_average"])  # type: ignore[arg-type]
    return out


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate k / n."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def operator_share(episodes: Iterable[EpisodeSummary]) -> float:
    """Fraction of the episodes' env steps an operator drove (nan without steps)."""
    steps = interventions = 0
    for e in episodes:
        steps, interventions = steps + e.steps, interventions + e.intervention_steps
    return interventions / steps if steps else float("nan")
