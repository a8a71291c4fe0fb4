"""The human-corpus scaling study (paper, Experiments: scaling with ego-centric human video).

    python -m services.central_learner.scaling --config configs/broad.yaml --shares 0.1 0.25 0.5 1.0 \\
        --validation data/broad/human_val [--trials 20] [--out runs/scaling]

One recipe, the human corpus at several shares. Share s trains the whole recipe with
``stage1.data.shares.human = s`` and ``stage2.data.shares.human = s`` (the first s of each task's human
clips by file name, so every share holds the smaller ones) into ``<out>/share-<s>``, then measures:

- the stage-2 validation loss: the stage-2 policy's objective (and its flow-matching term) on the
  explicit samples of `--validation`, human clips no share trains on, under fixed noise;
- seen and unseen task scores: `evaluate` on the recipe's evaluation splits, `--trials` per task and split;
- coverage of the action-representation space: every human clip of the full corpus and of the validation
  set described by the mean and spread of its latent actions under one LAM (the largest share's); a
  share covers a validation clip when one of its own training clips lies within the radius (the median
  distance from a validation clip to its nearest clip of the full corpus). A t-SNE map per share shows it.

Writes ``scaling.json``, ``scaling.md``, ``scaling.png`` (scores and validation loss against the share) and
``coverage.png`` under `--out`. Training resumes where it stopped; finished shares are not retrained.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from services.central_learner.curation.coverage import coverage, nn_radius, tsne_map

SOURCE = "human"
STAGES = ("stage1", "stage2", "stage3")
VALIDATION_SAMPLES = 512
"""explicit validation samples the stage-2 loss is averaged over (drawn evenly from the clips)"""


def share_dir(out: Path, share: float) -> Path:
    return out / f"share-{share:g}"


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m services.central_learner.scaling", description=__doc__.split("\n")[0])
    p.add_argument("--config", type=Path, required=True, help="the recipe (its stages 1-2 must read human clips)")
    p.add_argument("--shares", type=float, nargs="+", default=[0.1, 0.25, 0.5, 1.0], help="human shares in (0, 1]")
    p.add_argument("--validation", type=Path, required=True, help="held-out human clips (a directory of MCAP)")
    p.add_argument("--trials", type=int, default=20, help="evaluation trials per task and split")
    p.add_argument("--splits", nargs="+", default=None, help="evaluation splits (default: the recipe's)")
    p.add_argument("--out", type=Path, default=Path("runs/scaling"))
    p.add_argument("--set", dest="overrides", action="append", default=[], help="recipe override key=value")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    if not a.shares or any(not 0 < s <= 1 for s in a.shares):
        p.error("--shares: each share must lie in (0, 1]")
    a.shares = sorted(set(a.shares))
    return a


def train_share(a: argparse.Namespace, share: float) -> Path:
    from services.central_learner import train

    run = share_dir(a.out, share)
    argv = ["all", "--config", str(a.config), "--out", str(run), "--threads", str(a.threads)]
    for item in [*a.overrides, f"stage1.data.shares.{SOURCE}={share}", f"stage2.data.shares.{SOURCE}={share}"]:
        argv += ["--set", item]
    if a.no_progress:
        argv.append("--no-progress")
    if not (run / "stage3" / "policy" / "manifest.json").is_file():
        train.main(argv)
    return run


def validation_loss(policy_dir: Path, validation: Path, progress: bool) -> dict[str, float]:
    """The stage objective of `policy_dir` on the explicit samples of the validation clips (fixed noise)."""
    from services.central_learner.training.episodes import select_episodes
    from services.central_learner.training.policy_data import collect, to_batch
    from services.central_learner.training.recipe import DataSource, Selection
    from shared.sim import SPLITS
    from shared.vlwa import VLWAPolicy
    from shared.vlwa.action_space import ActionSpace

    policy = VLWAPolicy.load(policy_dir)
    selection = Selection(sources=(SOURCE,), channel="explicit", splits=tuple(SPLITS))
    refs = select_episodes(DataSource(dirs=(validation,)), selection)
    config = policy.config
    data = collect(
        refs, ActionSpace(config.action_space), horizon=config.expert.horizon,
        image_size=config.vlm.vision.image_size, stride=2, vqa_per_episode=0, seed=0, progress=progress,
    )  # fmt: skip
    pick = np.linspace(0, len(data.chunks) - 1, min(VALIDATION_SAMPLES, len(data.chunks))).round().astype(int)
    batch = to_batch(policy, [data.chunks[i] for i in pick], progress=progress)
    policy.model.eval()
    totals: dict[str, float] = {}
    with torch.no_grad():
        for start in range(0, len(batch), 64):
            part = batch[start : start + 64]
            _, terms = policy.loss(part, generator=torch.Generator().manual_seed(start))
            for k, v in terms.items():
                totals[k] = totals.get(k, 0.0) + v * len(part)
    return {k: v / len(batch) for k, v in totals.items()} | {"samples": float(len(batch)), "clips": float(len(refs))}


def latent_descriptors(lam_dir: Path, refs: Sequence[Any], gap: int, progress: bool) -> NDArray[np.float32]:
    """(clips, 2 z_dim): the mean and standard deviation of each clip's latent actions under one LAM."""
    from services.central_learner.training.stage1_data import label_clips, load_clips
    from shared.vlwa.checkpoint import load_component

    lam, _ = load_component(lam_dir, "lam")
    lam.eval()
    clips = load_clips(refs, lam.config.image_size, gap, progress)
    labels = label_clips(lam, clips, gap)  # type: ignore[arg-type]
    return np.stack([torch.cat([z.mean(0), z.std(0)]).numpy() for z in labels]).astype(np.float32)


def measure_coverage(a: argparse.Namespace, recipe: Any) -> dict[str, Any]:
    """Per share, its coverage of the validation clips' latent actions, and a 2-D map of them all."""
    from services.central_learner.training.episodes import select_episodes
    from services.central_learner.training.recipe import DataSource, Selection
    from shared.sim import SPLITS

    stage1 = recipe.stage1
    full = Selection(**{**stage1.data.model_dump(), "sources": (SOURCE,), "shares": {}})
    corpus = select_episodes(recipe.data, full)
    probe_sel = Selection(sources=(SOURCE,), channel="implicit", splits=tuple(SPLITS))
    probe = select_episodes(DataSource(dirs=(a.validation,)), probe_sel)
    lam_dir = share_dir(a.out, max(a.shares)) / "stage1" / "lam"
    vec_corpus = latent_descriptors(lam_dir, corpus, stage1.gap, not a.no_progress)
    vec_probe = latent_descriptors(lam_dir, probe, stage1.gap, not a.no_progress)
    radius = nn_radius(vec_corpus, vec_probe)
    index = {str(r.path): i for i, r in enumerate(corpus)}
    members: dict[float, list[int]] = {}
    for share in a.shares:
        chosen = select_episodes(recipe.data, full.model_copy(update={"shares": {SOURCE: share}}))
        members[share] = [index[str(r.path)] for r in chosen]
    both = np.concatenate([vec_corpus, vec_probe])
    xy = tsne_map(both)
    return {
        "radius": radius,
        "by_share": {s: coverage(vec_corpus[m], vec_probe, radius) for s, m in members.items()},
        "clips": {s: len(m) for s, m in members.items()},
        "map": {"corpus": xy[: len(corpus)], "probe": xy[len(corpus) :], "members": members},
    }


def plot(out: Path, rows: list[dict[str, Any]], cov: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shares = [r["share"] for r in rows]
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    left.plot(shares, [r["seen_average"] for r in rows], "o-", label="seen average", color="#4c78a8")
    left.plot(shares, [r["unseen_average"] for r in rows], "o-", label="unseen average", color="#e45756")
    left.set(xscale="log", xlabel="human corpus share", ylabel="task score", title="scores after post-training")
    left.set_xticks(shares, [f"{s:g}" for s in shares])
    left.legend()
    right.plot(shares, [r["validation"]["fm"] for r in rows], "o-", color="#54a24b")
    right.set(xscale="log", xlabel="human corpus share", ylabel="flow-matching loss", title="stage-2 validation")
    right.set_xticks(shares, [f"{s:g}" for s in shares])
    fig.tight_layout()
    fig.savefig(out / "scaling.png", dpi=120)
    plt.close(fig)
    m = cov["map"]
    fig, axes = plt.subplots(1, len(shares), figsize=(3.2 * len(shares), 3.2), squeeze=False)
    for ax, share in zip(axes[0], shares, strict=True):
        mine = m["corpus"][m["members"][share]]
        ax.scatter(*m["corpus"].T, s=4, color="#dddddd", label="full corpus")
        ax.scatter(*mine.T, s=6, color="#4c78a8", label=f"share {share:g}")
        ax.scatter(*m["probe"].T, s=10, marker="x", color="#e45756", label="validation")
        ax.set(title=f"{share:g}: coverage {cov['by_share'][share]:.2f}", xticks=[], yticks=[])
    axes[0][0].legend(fontsize=7, loc="lower left")
    fig.suptitle("latent actions of the human clips (t-SNE)")
    fig.tight_layout()
    fig.savefig(out / "coverage.png", dpi=120)
    plt.close(fig)


def markdown(rows: list[dict[str, Any]], cov: dict[str, Any], command: str, seconds: float) -> str:
    splits = sorted({s for r in rows for s in r["unseen_by_split"]})
    head = ["share", "human clips", "seen avg", *splits, "unseen avg", "stage-2 val FM", "coverage", "CPU-min"]
    lines = [
        "# Scaling the human corpus",
        "",
        f"`{command}`",
        "",
        f"Coverage radius {cov['radius']:.3f} (median nearest-corpus distance of a validation clip); "
        f"{seconds / 60:.0f} minutes in all.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for r in rows:
        cells = [
            f"{r['share']:g}", str(cov["clips"][r["share"]]), f"{r['seen_average']:.1f}",
            *(f"{r['unseen_by_split'].get(s, math.nan):.1f}" for s in splits), f"{r['unseen_average']:.1f}",
            f"{r['validation']['fm']:.4f}", f"{cov['by_share'][r['share']]:.2f}", f"{r['cpu_minutes']:.0f}",
        ]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    os.environ.setdefault("MUJOCO_GL", "egl")
    a = parse_args(argv)
    from services.central_learner import evaluate
    from services.central_learner.ablations import training_seconds
    from services.central_learner.training.recipe import load_recipe

    torch.set_num_threads(a.threads)
    t0 = time.perf_counter()
    recipe = load_recipe(a.config, a.overrides)
    if recipe.stage1 is None or recipe.stage2 is None or SOURCE not in recipe.stage2.data.sources:
        raise SystemExit(f"--config {a.config}: the study needs stages 1 and 2 that read {SOURCE} clips")
    a.out.mkdir(parents=True, exist_ok=True)
    splits = a.splits or list(recipe.evaluation.splits)
    rows = []
    for share in a.shares:
        run = train_share(a, share)
        val = validation_loss(run / "stage2" / "policy", a.validation, not a.no_progress)
        eval_argv = ["--checkpoint", str(run / "stage3" / "policy"), "--trials", str(a.trials), "--videos", "0"]
        eval_argv += [x for s in splits for x in ("--split", s)] + ["--out", str(run / "eval")]
        rep = evaluate.main([*eval_argv, *(["--no-progress"] if a.no_progress else [])])
        rows.append({
            "share": share,
            "seen_average": float(rep.get("seen_average", math.nan)),
            "unseen_average": float(rep.get("unseen_average", math.nan)),
            "unseen_by_split": rep.get("unseen_by_split", {}),
            "held_out": {n: s["held_out"] for n, s in rep["splits"].items() if "held_out" in s},
            "validation": val,
            "cpu_minutes": training_seconds(run, STAGES)["train_cpu_s"] / 60,
        })  # fmt: skip
    cov = measure_coverage(a, recipe)
    seconds = time.perf_counter() - t0
    command = "python -m services.central_learner.scaling " + " ".join(argv if argv is not None else sys.argv[1:])
    plot(a.out, rows, cov)
    (a.out / "scaling.md").write_text(markdown(rows, cov, command, seconds))
    result = {
        "command": command,
        "config": str(a.config),
        "rows": rows,
        "coverage": {"radius": cov["radius"], "by_share": cov["by_share"], "clips": cov["clips"]},
        "seconds": seconds,
    }
    (a.out / "scaling.json").write_text(json.dumps(result, indent=1, default=float))
    print(f"wrote {a.out}/scaling.{{json,md,png}} and coverage.png in {seconds / 60:.1f} min")
    return result


if __name__ == "__main__":
    main()
