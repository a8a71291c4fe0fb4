"""The RL comparison's records and what is written from them: JSON, a Markdown table and the figure.

Kept apart from `deploy.experiment` (which runs the stack) so the table and the plot can be tested on
synthetic records. The figure has the layout of the paper's RL figure: grouped bars per task, one bar
per strategy; here with 95% Wilson error bars, and the paper's real-robot numbers in a second panel.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from shared.evaluation.remote import Evaluation
from shared.wire.schemas.transition import EpisodeSummary


@dataclass(frozen=True)
class Strategy:
    name: str
    label: str
    inner: bool
    """the edge's residual adapter acts (rollouts and evaluation)"""
    outer: bool
    """the central learner fine-tunes and publishes a new VLWA during the budget"""


STRATEGIES = (
    Strategy("original", "Original VLWA", inner=False, outer=False),
    Strategy("inner", "Inner loop only", inner=True, outer=False),
    Strategy("outer", "Outer loop only", inner=False, outer=True),
    Strategy("inner_outer", "Inner + outer loop", inner=True, outer=True),
)
BY_NAME = {s.name: s for s in STRATEGIES}

PAPER = {"mouse": (25.0, 45.0, 60.0, 70.0), "headphones": (25.0, 35.0, 40.0, 50.0)}
"""the paper's real-robot results (%), in the order of STRATEGIES"""


@dataclass(frozen=True)
class TrainingStats:
    """The training episodes of one run (with the simulated operator)."""

    episodes: int = 0
    successes: int = 0
    """episodes that succeeded, takeovers included"""
    autonomous: int = 0
    """episodes that succeeded without any intervention"""
    with_intervention: int = 0
    by_version: tuple[tuple[int, int], ...] = ()
    """(VLWA version that acted, episodes)"""

    @classmethod
    def of(cls, episodes: Sequence[EpisodeSummary]) -> TrainingStats:
        return cls(
            episodes=len(episodes),
            successes=sum(e.success for e in episodes),
            autonomous=sum(e.success and e.interventions == 0 for e in episodes),
            with_intervention=sum(e.interventions > 0 for e in episodes),
            by_version=tuple(sorted(Counter(e.model_version for e in episodes).items())),
        )


@dataclass(frozen=True)
class RunResult:
    task: str
    strategy: str
    evaluation: Evaluation
    training: TrainingStats
    rounds: tuple[dict[str, Any], ...]
    """the outer loop's round reports (central learner's history)"""
    seconds: float


def _pct(x: float) -> str:
    return f"{100 * x:.0f}%"


def to_json(results: Sequence[RunResult], meta: dict[str, Any]) -> dict[str, Any]:
    rows = []
    for r in results:
        e = r.evaluation
        rows.append(
            {
                "task": r.task, "strategy": r.strategy, "successes": e.successes, "n": e.n, "success_rate": e.rate,
                "wilson95": e.ci95, "task_score": e.mean_score, "model_versions": e.model_versions,
                "adapter_version": e.adapter_version, "per_seed": asdict(e), "training": asdict(r.training),
                "rounds": list(r.rounds), "seconds": r.seconds,
            }
        )  # fmt: skip
    return {"meta": meta, "paper_real_robot_percent": PAPER, "results": rows}


def shape_check(results: Sequence[RunResult], task: str) -> str:
    """Does `task` show the paper's ordering (both > each single > original), by point estimate and by CI?"""
    by = {r.strategy: r.evaluation for r in results if r.task == task}
    if set(by) != set(BY_NAME):
        return "not all four strategies ran"
    o, i, u, b = (by[s.name] for s in STRATEGIES)
    singles_above = i.rate > o.rate and u.rate > o.rate
    both_above = b.rate > i.rate and b.rate > u.rate
    separated = b.ci95[0] > o.ci95[1]
    return (
        f"inner+outer above each single loop: {'yes' if both_above else 'no'}; each single loop above the "
        f"original: {'yes' if singles_above else 'no'}; inner+outer's 95% CI clear of the original's: "
        f"{'yes' if separated else 'no'}"
    )


def markdown(results: Sequence[RunResult], meta: dict[str, Any]) -> str:
    cfg = meta["config"]
    load0, load1 = meta["load_start"], meta["load_end"]
    tasks = list(dict.fromkeys(r.task for r in results))
    lines = [
        "# Inner-outer loop RL comparison (simulation)",
        "",
        "Four strategies, the same stack of real processes and the same budget of training episodes on split "
        f"`{cfg['split']}` (object positions beyond the post-training region), each final policy evaluated "
        "without the operator on the same held-out seeds (paired). Produced by `deploy/experiment.py`; its "
        "docstring describes the switches.",
        "",
        f"- command: `{meta['command']}`",
        f"- finished {meta.get('finished', '?')} on {meta.get('machine', '?')}",
        f"- wall time {meta['wall_s'] / 60:.1f} min on {meta['cpus']} CPU cores shared with other jobs; load average "
        f"(1/5/15 min) {load0[0]:.1f}/{load0[1]:.1f}/{load0[2]:.1f} at the start, "
        f"{load1[0]:.1f}/{load1[1]:.1f}/{load1[2]:.1f} at the end, 1-min load {meta['load_1min']['mean']:.1f} on "
        f"average (max {meta['load_1min']['max']:.1f}) over the run",
        f"- starter VLWA `{meta['checkpoint']}`; post-training demonstrations `{meta['post_training']}`",
        f"- budget per task and strategy: {cfg['episodes']} training episodes ({cfg['envs']} envs, simulated "
        f"operator after {cfg['stall_decisions']} stalled decisions), outer-loop round after "
        f"{_pct(cfg['round_at'])} of them ({cfg['finetune_steps']} steps at lr {cfg['finetune_lr']} on "
        f"{cfg['finetune_samples']} samples, distillation anchor {cfg['anchor']}, merge {cfg['merge']}; published "
        f"by the tasks gate on {cfg['gate_seeds']} seeds per suite of its own, guards "
        f"{', '.join(cfg['guard_tasks']) or 'none'} on seen), "
        f"{cfg['eval_seeds']} evaluation seeds; residual bound {cfg['bound']}, gated phases "
        f"{', '.join(cfg['gate'])}",
        "",
        "## Success rate of the final policy (no operator)",
        "",
        "| task | strategy | success | 95% Wilson CI | n | task score | paper, real robot: mouse / headphones |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        e, k = r.evaluation, [s.name for s in STRATEGIES].index(r.strategy)
        lo, hi = e.ci95
        lines.append(
            f"| {r.task} | {BY_NAME[r.strategy].label} | {_pct(e.rate)} ({e.successes}/{e.n}) | {_pct(lo)}-{_pct(hi)} "
            f"| {e.n} | {e.mean_score:.1f} | {PAPER['mouse'][k]:.0f}% / {PAPER['headphones'][k]:.0f}% |"
        )
    lines += ["", "Shape of the paper's result (inner+outer > each single loop > original):", ""]
    lines += [f"- {task}: {shape_check(results, task)}" for task in tasks]
    if all(r.evaluation.successes == 0 for r in results):
        lines += [
            "",
            "Every final policy failed every evaluation episode: the comparison is at the floor (the starter does "
            "not solve these tasks at these positions, and neither loop lifted it within this budget).",
        ]
    lines += [
        "",
        "## Training episodes (with the simulated operator)",
        "",
        "| task | strategy | episodes | succeeded | without intervention | with an intervention "
        "| VLWA version: episodes | wall time |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        t = r.training
        versions = ", ".join(f"v{v}: {n}" for v, n in t.by_version) or "-"
        lines.append(
            f"| {r.task} | {BY_NAME[r.strategy].label} | {t.episodes} | {t.successes} | {t.autonomous} | "
            f"{t.with_intervention} | {versions} | {r.seconds / 60:.1f} min |"
        )
    rounds = [(r, x) for r in results for x in r.rounds]
    if rounds:
        lines += [
            "",
            "## Outer-loop rounds",
            "",
            "| task | strategy | outcome | candidate | candidate / current success on the round's seeds | samples "
            "| seconds |",
            "|---|---|---|---|---|---|---|",
        ]
        for r, x in rounds:
            cand, base = x.get("candidate_scores", {}), x.get("base_scores", {})
            scores = (
                f"{_pct(cand['success_rate'])} / {_pct(base['success_rate'])}" if cand and base else x.get("reason", "")
            )
            samples = ", ".join(f"{k} {v}" for k, v in x.get("samples", {}).items())
            lines.append(
                f"| {r.task} | {BY_NAME[r.strategy].label} | {x['outcome']} | v{x.get('candidate_version')} | "
                f"{scores} | {samples} | {sum(x.get('seconds', {}).values()):.0f} |"
            )
    lines += ["", "![RL comparison](rl_experiment.png)", ""]
    return "\n".join(lines)


def plot(results: Sequence[RunResult], path: Path, *, split: str = "stg") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    tasks = list(dict.fromkeys(r.task for r in results))
    by = {(r.task, r.strategy): r.evaluation for r in results}
    colors = ("#9e9e9e", "#64b5f6", "#ffb74d", "#e53935")
    width = 0.8 / len(STRATEGIES)
    fig, (ax, ref) = plt.subplots(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [max(2, len(tasks)), 2]})
    for k, (s, c) in enumerate(zip(STRATEGIES, colors, strict=True)):
        xs = np.arange(len(tasks)) + (k - (len(STRATEGIES) - 1) / 2) * width
        evals = [by.get((t, s.name)) for t in tasks]
        ys = np.array([100 * e.rate if e else np.nan for e in evals])
        lo = np.array([100 * (e.rate - e.ci95[0]) if e else 0 for e in evals])
        hi = np.array([100 * (e.ci95[1] - e.rate) if e else 0 for e in evals])
        ax.bar(xs, ys, width, color=c, label=s.label, yerr=[lo, hi], capsize=3, error_kw={"lw": 0.8})
        for x, y, top in zip(xs, ys, hi, strict=True):
            if not np.isnan(y):  # above the error bar
                ax.text(x, y + top + 1, f"{y:.0f}", ha="center", va="bottom", fontsize=7)
        rx = np.arange(len(PAPER)) + (k - (len(STRATEGIES) - 1) / 2) * width
        ry = [v[k] for v in PAPER.values()]
        ref.bar(rx, ry, width, color=c)
        for x, y in zip(rx, ry, strict=True):
            ref.text(x, y + 1, f"{y:.0f}", ha="center", va="bottom", fontsize=7)
    n = sorted({e.n for e in by.values()})
    ax.set(xticks=range(len(tasks)), xticklabels=tasks, ylim=(0, 105), ylabel="success rate (%)",
           title=f"This run: simulation, split {split} (n = {', '.join(map(str, n))} per bar, 95% Wilson)")  # fmt: skip
    ref.set(xticks=range(len(PAPER)), xticklabels=list(PAPER), ylim=(0, 105), title="Paper: real robot")
    ax.legend(loc="upper left", fontsize=8)
    for a in (ax, ref):
        a.spines[["top", "right"]].set_visible(False)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_report(out: Path, results: Sequence[RunResult], meta: dict[str, Any]) -> list[Path]:
    """rl_experiment.json, .md and .png under `out`; returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "rl_experiment.json", out / "rl_experiment.md", out / "rl_experiment.png"]
    paths[0].write_text(json.dumps(to_json(results, meta), indent=1) + "\n")
    paths[1].write_text(markdown(results, meta))
    plot(results, paths[2], split=meta["config"]["split"])
    return paths
