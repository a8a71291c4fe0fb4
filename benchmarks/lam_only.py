"""The LAM of a recipe alone: train it and print the issue-5 LAM figures, for comparing LAM settings quickly.

    .venv/bin/python benchmarks/lam_only.py [--config configs/medium.yaml] [--set KEY=VALUE ...] [--out DIR]

Trains only stage 1's LAM (the same clips, hold-out split, sampler and loss as `run_stage1`; no frame
autoencoder, no LAC-WM) and prints the inferred / shuffled next-frame error on moving pixels per source,
on held-out and on training clips (the difference shows over- or underfitting), and the linear probe's
R^2 per source. `--set` takes recipe overrides, e.g. `--set model.lam.beta=1e-4 --set stage1.gap=2`.
The table in docs/results/training_medium_v3.md was made with it. Data must exist (`train data`).
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from services.central_learner.training.episodes import select_episodes
from services.central_learner.training.loop import TrainLoop
from services.central_learner.training.recipe import load_recipe, model_configs
from services.central_learner.training.stage1 import split_holdout
from services.central_learner.training.stage1_data import ClipSampler, load_clips, pairs_batch
from services.central_learner.training.stage1_metrics import lam_gap, probe
from shared.vlwa.lam import LatentActionModel


def ratios(gap: dict[str, dict[str, float]]) -> str:
    return " ".join(f"{s} {g['inferred_over_shuffled_motion']:.3f}" for s, g in gap.items())


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--config", type=Path, default=Path("configs/medium.yaml"))
    p.add_argument("--set", dest="overrides", action="append", default=[])
    p.add_argument("--out", type=Path, default=Path("runs/lam-only"))
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    recipe = load_recipe(a.config, a.overrides)
    cfg = recipe.stage1
    if cfg is None:
        raise SystemExit(f"recipe {recipe.name} has no stage1")
    ae_cfg, lam_cfg, _, _ = model_configs(recipe)
    print(f"{lam_cfg}\ngap {cfg.gap}, {cfg.lam.steps} steps, batch {cfg.lam.batch_size}, lr {cfg.lam.lr}")
    clips = load_clips(select_episodes(recipe.data, cfg.data), ae_cfg.image_size, cfg.gap, not a.no_progress)
    train, held = split_holdout(clips, cfg.holdout_fraction, recipe.seed)
    torch.manual_seed(recipe.seed + 1)
    lam = LatentActionModel(lam_cfg)
    pairs = ClipSampler(train, cfg.gap)

    def step(rng: np.random.Generator, generator: torch.Generator) -> tuple[Tensor, dict[str, float]]:
        o_t, o_t1, present, depth = pairs_batch(train, pairs.draw(rng, cfg.lam.batch_size), cfg.gap)
        loss, terms = lam.loss(o_t, o_t1, present, depth, generator)
        return loss, {k: float(v.detach()) for k, v in terms.items()}

    shutil.rmtree(a.out, ignore_errors=True)  # a fresh measurement every time
    t0 = time.perf_counter()
    result = TrainLoop(
        "lam-only", {"lam": lam}, list(lam.parameters()), cfg.lam, a.out / "train_state", recipe.seed + 1,
        not a.no_progress,
    ).run(step)  # fmt: skip
    lam.eval()
    print(f"trained in {time.perf_counter() - t0:.0f} s wall, {result.cpu_s:.0f} CPU-s; last: {result.history[-1]}")
    held_gap = lam_gap(lam, held, cfg.gap, cfg.diagnostics_batch, recipe.seed)
    train_gap = lam_gap(lam, train, cfg.gap, cfg.diagnostics_batch, recipe.seed)
    print(f"inferred / shuffled, moving pixels, held-out: {ratios(held_gap)}")
    print(f"inferred / shuffled, moving pixels, training: {ratios(train_gap)}")
    r2 = probe(lam, clips, cfg.gap, recipe.seed)
    print("probe R^2: " + " ".join(f"{s} {r['r2_mean']:.3f}" for s, r in r2["probe_r2"].items() if r))
    print(f"effective rank of z: {r2['effective_rank']:.2f} of {r2['z_dim']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
