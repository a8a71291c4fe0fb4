"""Train the VLWA: ``python -m services.central_learner.train data|stage1|stage2|stage3|all --config RECIPE``.

data: generate the episodes the recipe lists that are not on disk yet; stage1: frame autoencoder,
latent action model, LAC-WM (implicit alignment); stage2: cross-embodiment pretraining; stage3:
target-robot post-training; all: the three stages in order, skipping stages the recipe leaves out.
Every stage resumes from its last checkpoint when run again on the same run directory (``--out`` or
the recipe's ``run_dir``). See docs/training.md for the recipes and the layout.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

STAGES = ("stage1", "stage2", "stage3")
COMMANDS = ("data", *STAGES, "all")


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m services.central_learner.train", description=__doc__.split("\n")[0])
    p.add_argument("stage", choices=COMMANDS, help="data: generate the recipe's missing episodes")
    p.add_argument("--config", type=Path, required=True, help="a YAML recipe (configs/*.yaml)")
    p.add_argument("--out", type=Path, default=None, help="run directory (default: the recipe's run_dir)")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a recipe field, e.g. --set stage3.optim.steps=100 (repeatable)",
    )
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads (1 is fastest on shared cores)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    return p.parse_args(argv)


def run(stage: str, recipe: Any, run_dir: Path, progress: bool) -> dict[str, Any]:
    from services.central_learner.training.policy_stage import run_policy_stage
    from services.central_learner.training.stage1 import run_stage1

    if stage == "stage1":
        return run_stage1(recipe, run_dir, progress)
    return run_policy_stage(recipe, stage, run_dir, progress)  # type: ignore[arg-type]


def stages_of(recipe: Any, stage: str) -> list[str]:
    if stage != "all":
        return [stage]
    return [s for s in STAGES if getattr(recipe, s) is not None and not (s == "stage1" and recipe.model.wm is None)]


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    os.environ.setdefault("MUJOCO_GL", "egl")
    a = parse_args(argv)
    import torch

    from services.central_learner.training.recipe import load_recipe

    torch.set_num_threads(a.threads)
    recipe = load_recipe(a.config, a.overrides)
    run_dir = a.out or recipe.run_dir
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "recipe.json").write_text(recipe.model_dump_json(indent=1))
    if a.stage == "data":
        from services.central_learner.training.data_jobs import run_jobs

        written = run_jobs(recipe.data.generate, progress=not a.no_progress)
        print(json.dumps({"episodes_written": written}, indent=1))
        return written
    results = {}
    for stage in stages_of(recipe, a.stage):
        wall0, cpu0 = time.perf_counter(), time.process_time()
        manifest = run(stage, recipe, run_dir, not a.no_progress)
        results[stage] = {
            "wall_s": round(time.perf_counter() - wall0, 1),
            "cpu_s": round(time.process_time() - cpu0, 1),
            "metrics": manifest.get("metrics", {}),
        }
        print(json.dumps({stage: results[stage]}, indent=1, default=float), flush=True)
    return results


if __name__ == "__main__":
    main()
