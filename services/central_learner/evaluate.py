"""Benchmark a policy checkpoint in simulation: ``python -m services.central_learner.evaluate --checkpoint PATH``.

Closed-loop trials of the policy in process (`shared.evaluation`): per-task scores,
per-category averages (PnP-Easy, PnP-Hard, Long-horizon), seen and unseen averages as JSON (on
``ocag`` and ``big`` also the mean score of the trials that show a value no ``broad`` corpus holds,
`shared.sim.variation.HELD_OUT`, against the others), the main-results bar chart and GIFs of a few
trials. ``--expert`` runs the scripted expert instead of a
policy (the harness's reference: it scores 100 on every split).
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Sequence
from pathlib import Path

SPLITS = ("seen", "stg", "ocag", "big")
"""The paper's splits, which ``all`` stands for; ``near`` (the RL experiments' setting) is asked by name."""


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m services.central_learner.evaluate", description=__doc__.split("\n")[0])
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", type=Path, help="a policy directory (VLWAPolicy.save)")
    src.add_argument("--expert", action="store_true", help="evaluate the scripted expert (noise 0)")
    p.add_argument("--split", action="append", choices=[*SPLITS, "near", "all"], help="a split, or all (repeatable)")
    p.add_argument("--trials", type=int, default=20, help="trials per task and split (default 20)")
    p.add_argument("--tasks", nargs="+", default=None, help="only these tasks (default: every arm7 task)")
    p.add_argument("--chunk-steps", type=int, default=8, help="steps of each chunk played before replanning")
    p.add_argument("--flow-steps", type=int, default=None, help="Euler steps per chunk (default: the policy's)")
    p.add_argument(
        "--noise-scale", type=float, default=1.0, help="scale of the flow's starting noise, in [0, 1] (default 1)"
    )
    p.add_argument("--videos", type=int, default=1, help="trials per task and split saved as GIF")
    p.add_argument("--seed-base", type=int, default=None, help="variation seed of trial 0 (default 10,000,000)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: <checkpoint>/../eval)")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads (1 is fastest on shared cores)")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    if a.trials < 1:
        p.error("--trials must be >= 1")
    if a.chunk_steps < 1:
        p.error("--chunk-steps must be >= 1")
    if not 0.0 <= a.noise_scale <= 1.0:
        p.error("--noise-scale must lie in [0, 1]")
    return a


def main(argv: Sequence[str] | None = None) -> dict:
    os.environ.setdefault("MUJOCO_GL", "egl")
    a = parse_args(argv)
    import torch

    from shared.evaluation.harness import SEED_BASE, HarnessConfig, run_benchmark
    from shared.evaluation.trials import ExpertController, PolicyController

    torch.set_num_threads(a.threads)
    splits = SPLITS if not a.split or "all" in a.split else tuple(dict.fromkeys(a.split))
    if a.expert:
        controller, label, image_size, meta = ExpertController(), "scripted expert", 64, {"checkpoint": None}
        out = a.out or Path("runs/eval/expert")
    else:
        from shared.vlwa import VLWAPolicy

        if not (a.checkpoint / "manifest.json").is_file():
            raise SystemExit(f"--checkpoint {a.checkpoint}: not a policy directory (no manifest.json)")
        policy = VLWAPolicy.load(a.checkpoint)
        controller = PolicyController(policy, flow_steps=a.flow_steps, noise_scale=a.noise_scale)
        label, image_size = policy.info.version, policy.config.vlm.vision.image_size
        meta = {"checkpoint": str(a.checkpoint), "version": policy.info.version, "noise_scale": a.noise_scale}
        out = a.out or a.checkpoint.parent / "eval"
    config = HarnessConfig(
        splits=splits,
        trials=a.trials,
        tasks=tuple(a.tasks) if a.tasks else None,
        chunk_steps=a.chunk_steps,
        videos=a.videos,
        seed_base=SEED_BASE if a.seed_base is None else a.seed_base,
        image_size=image_size,
        progress=not a.no_progress,
    )
    rep = run_benchmark(controller, config, out, label, **meta)
    held = {name: split["held_out"] for name, split in rep["splits"].items() if "held_out" in split}
    print(json.dumps({"out": str(out), **rep["headline"], "held_out": held, "seconds": rep["seconds"]}, indent=1))
    return rep


if __name__ == "__main__":
    main()
