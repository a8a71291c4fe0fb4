"""Stage 1 on a generated corpus: train the frame AE, the LAM and the LAC-WM, print the issue-5 figures.

    .venv/bin/python benchmarks/stage1.py [--config configs/full.yaml] [--out runs/bench-stage1] [--set KEY=VALUE]

Generates the recipe's missing episodes first (not counted), then runs stage 1 of the recipe (budget:
30 CPU-minutes) and prints, with its target:

- the LAM's next-frame error with the inferred latent versus a zeroed and a shuffled one (motion
  pixels; target: inferred <= half of shuffled), over all sources and per source;
- the linear probe's R^2 from z to the true end-effector translation, per source and across sources
  (target: >= 0.5 on arm7);
- the latent's effective rank;
- the LAC-WM's future-prediction error with the latent-action condition versus without (target: lower
  with it), next to the "nothing moves" baseline. The verdict uses the model's mean prediction (its
  clean-future estimate at tau = 0, `LACWM.predict(steps=1)`), the squared-error-optimal one; errors of
  sampled futures are printed too (they add the model's spread, twice the variance for a perfect model).

Figures come from held-out clips (the probe splits its own rows). A run directory that already holds a
finished stage 1 is reported without retraining (delete it to measure again).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import torch

from services.central_learner.training.data_jobs import run_jobs
from services.central_learner.training.recipe import load_recipe
from services.central_learner.training.stage1 import run_stage1

BUDGET_CPU_S = 30 * 60


def verdict(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--config", type=Path, default=Path("configs/full.yaml"))
    p.add_argument("--out", type=Path, default=Path("runs/bench-stage1"))
    p.add_argument("--set", dest="overrides", action="append", default=[])
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args()
    torch.set_num_threads(1)
    recipe = load_recipe(a.config, a.overrides)
    run_jobs(recipe.data.generate, progress=not a.no_progress)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    manifest = run_stage1(recipe, a.out, progress=not a.no_progress)
    m = manifest["metrics"]
    cpu = manifest["seconds"]["cpu"]
    data = manifest["data"]
    budget = verdict(cpu <= BUDGET_CPU_S)
    print(
        f"\nstage 1 of {recipe.name}: {data['clips']} clips {data['clips_per_source']}, {data['frames']} frames; "
        f"this run {time.process_time() - cpu0:.0f} CPU-s, {time.perf_counter() - wall0:.0f} s wall; stage total "
        f"{cpu:.0f} CPU-s (budget {BUDGET_CPU_S} s: {budget}), load average {os.getloadavg()[0]:.1f}"
    )
    print("\nLAM next-frame L1 on moving pixels (all pixels), held-out pairs:")
    print(f"  {'source':8s} {'inferred':>18s} {'zeroed':>18s} {'shuffled':>18s}  inferred/shuffled")
    for source, g in m["lam_reconstruction_gap"].items():
        ratio = g["inferred_over_shuffled_motion"]
        print(
            f"  {source:8s} {g['inferred_motion_l1']:8.4f} ({g['inferred_l1']:.4f}) {g['zeroed_motion_l1']:8.4f} "
            f"({g['zeroed_l1']:.4f}) {g['shuffled_motion_l1']:8.4f} ({g['shuffled_l1']:.4f})  {ratio:.2f} "
            f"[target <= 0.5: {verdict(ratio <= 0.5)}]"
        )
    print("\nlinear probe z -> true ee translation (head-camera frame), R^2 mean over dimensions:")
    for source, r in m["probe_r2"].items():
        if r is None:
            continue
        target = f" [target >= 0.5: {verdict(r['r2_mean'] >= 0.5)}]" if source == "arm7" else ""
        dims = ", ".join(f"{v:.2f}" for v in r["r2_per_dim"])
        print(f"  {source:8s} {r['r2_mean']:.3f} (per dim {dims}; {r['rows']} rows){target}")
    across = m["probe_r2_across_sources"]
    print(f"  {'across':8s} {across['r2_mean']:.3f} (right side pooled over sources; {across['rows']} rows)")
    print(f"\neffective rank of z: {m['effective_rank']:.2f} of {m['z_dim']}")
    w = m["wm_prediction"]
    lower = w["future_mse_mean_with_latent"] < w["future_mse_mean_without_latent"]
    print(
        f"\nLAC-WM future latents MSE, mean prediction: with latent condition {w['future_mse_mean_with_latent']:.4f}, "
        f"without {w['future_mse_mean_without_latent']:.4f} [target lower with it: {verdict(lower)}]; "
        f"'nothing moves' baseline {w['future_mse_copy_current']:.4f}\n"
        f"  sampled (10 Euler steps from noise, mean of 2 draws): with {w['future_mse_with_latent']:.4f}, "
        f"without {w['future_mse_without_latent']:.4f}"
    )
    print(f"\nmanifest: {a.out / 'stage1' / 'manifest.json'}; curves: {a.out / 'stage1' / 'loss.png'}")
    print(json.dumps({"cpu_s": cpu, "wall_s": manifest["seconds"]["wall"]}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
