"""One round of representation-guided data acquisition: analyse, acquire, retrain, re-evaluate.

    python -m services.central_learner.acquire --config configs/fit.yaml --base runs/fit --episodes 40 \\
        --plan targeted|random [--round 0] [--splits seen stg ocag big] [--trials 20] [--out runs/acquisition]

1. Analyse: the recipe's corpus (`data.dirs`) in the base policy's representation (`coverage`), joined
   with the base's own evaluation on `--splits` (run once, kept in ``<out>/base_eval``), gives the gaps.
2. Acquire: ``targeted`` turns the first gaps into `--episodes` episodes whose scenes show them;
   ``random`` is the control (the targeted plan's sources and counts, scenes at random). They are
   generated with their provenance under ``<out>/<plan>-r<round>/episodes``, screened and routed by
   curation, and only the kept ones join the corpus.
3. Retrain: the recipe's stages 2-3 from the base's stage 1, the kept episodes added to `data.dirs` and
   their splits to the stages' selections; the same steps as the base, so the same budget.
4. Re-evaluate on the same seeds. Coverage is measured in the base's representation both times: the
   share of the evaluation scenes (first frame of every trial) with a corpus episode within the radius
   (the median distance from an evaluation scene to its nearest base-corpus episode).

Writes ``round.json`` and ``round.md`` (success per factor value before and after, the weakest value's
lift, coverage before and after) in the round's folder.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from services.central_learner.curation.acquisition import Request, random_requests, targeted_requests
from services.central_learner.curation.coverage import coverage, find_gaps, knn_density, nn_radius, vocabulary


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m services.central_learner.acquire", description=__doc__.split("\n")[0])
    p.add_argument("--config", type=Path, required=True, help="the recipe the base was trained with")
    p.add_argument("--base", type=Path, required=True, help="the base's run directory (stage1/, stage3/policy)")
    p.add_argument("--episodes", type=int, required=True, help="episodes acquired this round (N)")
    p.add_argument("--plan", choices=("targeted", "random"), required=True)
    p.add_argument("--round", type=int, default=0, help="round number (seeds and provenance)")
    p.add_argument("--top", type=int, default=4, help="gaps the targeted plan fills")
    p.add_argument("--splits", nargs="+", default=["seen", "stg", "ocag", "big"], help="evaluation splits")
    p.add_argument("--trials", type=int, default=20, help="evaluation trials per task and split")
    p.add_argument("--out", type=Path, default=Path("runs/acquisition"))
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    if a.episodes < 1:
        p.error("--episodes must be >= 1")
    return a


def evaluate_policy(policy_dir: Path, splits: Sequence[str], trials: int, out: Path, progress: bool) -> Path:
    from services.central_learner import evaluate

    scores = out / "scores.json"
    if not scores.is_file():
        argv = ["--checkpoint", str(policy_dir), "--trials", str(trials), "--videos", "0", "--out", str(out)]
        evaluate.main([*argv, *(x for s in splits for x in ("--split", s)), *([] if progress else ["--no-progress"])])
    return scores


def scene_embeddings(policy: Any, scores: Path) -> np.ndarray:
    """The policy's embedding of the first frame of every trial of an evaluation (the scenes to cover)."""
    from shared.sim import make_env

    trials = json.loads(scores.read_text())["trials"]
    envs: dict[tuple[str, str], Any] = {}
    out = []
    try:
        for t in trials:
            key = (t["task"], t["split"])
            if key not in envs:
                envs[key] = make_env("arm7", t["task"], split=t["split"], image_size=64)
            obs, _ = envs[key].reset(options={"variation_seed": int(t["seed"])})
            views = {v: obs[v] for v in envs[key].embodiment.views}
            out.append(policy.embedding(views, obs["instruction"], obs["state"], "arm7"))
    finally:
        for env in envs.values():
            env.close()
    return np.asarray(out, np.float32)


def generate_requests(requests: Sequence[Request], out: Path, image_size: int, progress: bool) -> list[Path]:
    from shared.sim.generate import GenerateConfig, generate

    paths: list[Path] = []
    for i, r in enumerate(requests):
        config = GenerateConfig(
            source=r.source, task=r.task, episodes=r.episodes, out=out / f"{i:02d}-{r.source}", split=r.split,
            seed=1000 + i, noise=0.3, image_size=image_size, variation_seeds=r.variation_seeds,
            provenance=r.provenance, show_progress=progress,
        )  # fmt: skip
        paths += generate(config)
    return paths


def kept_after_curation(episodes: Path, progress: bool) -> tuple[list[Path], dict[str, Any]]:
    from services.central_learner.curation.pipeline import curate

    manifest = curate(episodes, progress=progress).manifest
    manifest.save(episodes / "manifest.json")
    kept = [manifest.episode_path(r, episodes / "manifest.json") for r in manifest.kept()]
    return kept, {"generated": len(manifest.episodes), "kept": len(kept)}


def retrain(a: argparse.Namespace, kept_dir: Path, splits: Sequence[str], run: Path) -> Path:
    from services.central_learner import train
    from services.central_learner.training.recipe import load_recipe

    recipe = load_recipe(a.config)
    run.mkdir(parents=True, exist_ok=True)
    if not (run / "stage1").exists():
        (run / "stage1").symlink_to((a.base / "stage1").resolve(), target_is_directory=True)
    dirs = [*map(str, recipe.data.dirs), str(kept_dir)]
    sets = [f"data.dirs={json.dumps(dirs)}"]
    for stage in ("stage2", "stage3"):
        cfg = getattr(recipe, stage)
        if cfg is not None:
            sets.append(f"{stage}.data.splits={json.dumps(sorted({*cfg.data.splits, *splits}))}")
    common = ["--config", str(a.config), "--out", str(run), "--threads", str(a.threads)]
    common += [x for s in sets for x in ("--set", s)] + (["--no-progress"] if a.no_progress else [])
    for stage in ("stage2", "stage3"):  # stage 1 is the base's, read through the link, never rewritten
        if getattr(recipe, stage) is not None and not (run / stage / "policy" / "manifest.json").is_file():
            train.main([stage, *common])
    return run / "stage3" / "policy"


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    os.environ.setdefault("MUJOCO_GL", "egl")
    a = parse_args(argv)
    import torch

    from services.central_learner.coverage import embed_corpus, joined_success
    from services.central_learner.training.recipe import load_recipe
    from shared.recording import episode_files
    from shared.vlwa import VLWAPolicy

    torch.set_num_threads(a.threads)
    t0 = time.perf_counter()
    progress = not a.no_progress
    recipe = load_recipe(a.config)
    base_policy_dir = a.base / "stage3" / "policy"
    policy = VLWAPolicy.load(base_policy_dir)
    folder = a.out / f"{a.plan}-r{a.round}"
    folder.mkdir(parents=True, exist_ok=True)
    # 1. analyse
    base_scores = evaluate_policy(base_policy_dir, a.splits, a.trials, a.out / "base_eval", progress)
    corpus_paths = sorted(p for d in recipe.data.dirs for p in episode_files(d))
    x, factors = embed_corpus(policy, corpus_paths, 4, progress)
    success_before, _ = joined_success([base_scores])
    gaps = find_gaps(knn_density(x), factors, vocabulary(), success=success_before)
    # 2. acquire (the random control follows the targeted plan's sources and counts)
    targeted = targeted_requests(gaps, a.episodes, round_id=a.round, top=a.top)
    requests = targeted if a.plan == "targeted" else random_requests(targeted, round_id=a.round, seed=a.round)
    episodes = folder / "episodes"
    if not (episodes / "manifest.json").is_file():
        shutil.rmtree(episodes, ignore_errors=True)
        generate_requests(requests, episodes, policy.config.vlm.vision.image_size, progress)
    kept, curation = kept_after_curation(episodes, progress)
    kept_dir = folder / "kept"
    kept_dir.mkdir(exist_ok=True)
    for path in kept:
        link = kept_dir / path.name
        if not link.exists():
            link.symlink_to(path.resolve())
    # 3. retrain, 4. re-evaluate on the same seeds
    new_policy = retrain(a, kept_dir, sorted({r.split for r in requests}), folder / "run")
    after_scores = evaluate_policy(new_policy, a.splits, a.trials, folder / "eval", progress)
    success_after, _ = joined_success([after_scores])
    scenes = scene_embeddings(policy, base_scores)
    x_new, _ = embed_corpus(policy, kept, 4, progress)
    radius = nn_radius(x, scenes)
    cov_before = coverage(x, scenes, radius)
    cov_after = coverage(np.concatenate([x, x_new]) if len(x_new) else x, scenes, radius)
    weakest = min(success_before, key=lambda k: (success_before[k], k))
    result = {
        "command": "python -m services.central_learner.acquire " + " ".join(argv or sys.argv[1:]),
        "plan": a.plan, "round": a.round, "episodes": a.episodes, "curation": curation,
        "requests": [{"source": r.source, "task": r.task, "split": r.split, "episodes": r.episodes,
                      "provenance": r.provenance} for r in requests],
        "gaps": [g.as_dict() for g in gaps[: a.top * 2]],
        "weakest": {"factor": weakest[0], "value": weakest[1], "before": success_before[weakest],
                    "after": success_after.get(weakest, float("nan"))},
        "coverage": {"radius": radius, "before": cov_before, "after": cov_after},
        "success_before": {f"{f}={v}": s for (f, v), s in success_before.items()},
        "success_after": {f"{f}={v}": s for (f, v), s in success_after.items()},
        "seconds": time.perf_counter() - t0,
    }  # fmt: skip
    (folder / "round.json").write_text(json.dumps(result, indent=1, default=float))
    (folder / "round.md").write_text(markdown(result))
    w = result["weakest"]
    print(
        f"{a.plan} round {a.round}: weakest {w['factor']}={w['value']} {w['before']:.2f} -> {w['after']:.2f}, "
        f"coverage {cov_before:.3f} -> {cov_after:.3f}; {folder}/round.md"
    )
    return result


def markdown(r: dict[str, Any]) -> str:
    w, c = r["weakest"], r["coverage"]
    lines = [
        f"# Acquisition round {r['round']} ({r['plan']}, {r['episodes']} episodes)",
        "",
        f"`{r['command']}`",
        "",
        f"Curation kept {r['curation']['kept']} of {r['curation']['generated']} generated episodes. "
        f"Weakest factor value before the round: {w['factor']} = {w['value']}, success {w['before']:.2f} -> "
        f"{w['after']:.2f}. Coverage of the evaluation scenes {c['before']:.3f} -> {c['after']:.3f} "
        f"(radius {c['radius']:.3f}). {r['seconds'] / 60:.0f} minutes.",
        "",
        "| request | source | task | split | episodes |",
        "|---|---|---|---|---|",
        *(
            f"| {q['provenance'].get('gap', 'random')} | {q['source']} | {q['task']} | {q['split']} | {q['episodes']} |"
            for q in r["requests"]
        ),
        "",
        "| factor value | success before | after |",
        "|---|---|---|",
        *(
            f"| {k} | {v:.2f} | {r['success_after'].get(k, float('nan')):.2f} |"
            for k, v in sorted(r["success_before"].items())
        ),
    ]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
