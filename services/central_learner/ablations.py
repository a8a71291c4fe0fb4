"""The ablation table in one command: ``python -m services.central_learner.ablations --config RECIPE``.

Trains and benchmarks four variants of one recipe with the same data and the same budget (steps, batch
sizes, learning rates), then writes the table (JSON and Markdown) and the main-results figure with one
bar per variant:

- ``full``: the recipe as written;
- ``no_wm``: without the world model (C_t = U_t; no stage 1);
- ``standard_wm``: the world model trained without latent-action conditioning (no LAM);
- ``no_explicit``: without explicit alignment (native actions concatenated and zero-padded, absolute
  camera-frame ee poses: `ActionSpace("padded")`).

Stage-1 work is shared where it is identical: ``no_explicit`` uses the full model's stage 1 as it is,
and ``standard_wm`` its frame autoencoder and text tokenizer (it trains its own LAC-WM).

A variant that finished (``<out>/<variant>/ablation_row.json``, with the recipe and evaluation settings it
was measured with; a rerun with other ones stops with an error) is not trained again, and the table holds
every finished variant under `--out`: a rerun resumes, and variants can run as separate processes
(``--variants no_wm`` beside ``--variants full``; ``standard_wm`` and ``no_explicit`` need the full
model's stage 1 first) with the last one to finish writing the whole table.

``--seeds 0 1 2`` trains every variant once per training seed (stage 1 included: its seed is part of the
variant's spread); the recipe's own seed lives in ``<out>/<variant>``, any other in
``<out>/<variant>/seed<S>``. The table then gives each variant's mean and standard deviation over its
finished seeds: on the medium recipe the training seed alone moves seen PnP-Easy by 45 points, so one
seed per variant cannot rank the variants.
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

VARIANTS = ("full", "no_wm", "standard_wm", "no_explicit")
ROW_FILE = "ablation_row.json"
DESCRIPTIONS = {
    "full": "full model",
    "no_wm": "without world model",
    "standard_wm": "world model without latent-action conditioning",
    "no_explicit": "without explicit alignment",
}


def variant_recipe(recipe: Any, variant: str) -> Any:
    """The recipe of one variant (only the model changes; data and budgets stay)."""
    model = recipe.model
    if variant == "full":
        return recipe
    if variant == "no_wm":
        return recipe.model_copy(
            update={"model": model.model_copy(update={"wm": None}), "name": f"{recipe.name}-no_wm"}
        )
    if variant == "standard_wm":
        if model.wm is None:
            raise ValueError("standard_wm needs a recipe with a world model")
        wm = {**model.wm, "latent_conditioning": False}
        return recipe.model_copy(
            update={"model": model.model_copy(update={"wm": wm}), "name": f"{recipe.name}-standard_wm"}
        )
    if variant == "no_explicit":
        policy = {**model.policy, "action_space": "padded"}
        return recipe.model_copy(
            update={"model": model.model_copy(update={"policy": policy}), "name": f"{recipe.name}-no_explicit"}
        )
    raise ValueError(f"unknown variant {variant!r}; known: {VARIANTS}")


def share_stage1(variant: str, full_dir: Path, run_dir: Path) -> None:
    """Link the parts of the full model's stage 1 that this variant would train identically."""
    stage1 = run_dir / "stage1"
    parts = {"no_explicit": ("frame_ae", "lam", "wm", "text_tokenizer.json", "manifest.json"),
             "standard_wm": ("frame_ae", "text_tokenizer.json")}.get(variant, ())  # fmt: skip
    for name in parts:
        src, dst = full_dir / "stage1" / name, stage1 / name
        if src.exists() and not dst.exists():
            stage1.mkdir(parents=True, exist_ok=True)
            dst.symlink_to(os.path.relpath(src, stage1))


def row_dir(out: Path, variant: str, seed: int, recipe_seed: int) -> Path:
    return out / variant if seed == recipe_seed else out / variant / f"seed{seed}"


def finished_rows(out: Path, variant: str) -> list[dict[str, Any]]:
    """Every finished row of one variant (one per training seed), the recipe's own seed first."""
    dirs = [out / variant, *sorted((out / variant).glob("seed*"))]
    return [json.loads((d / ROW_FILE).read_text()) for d in dirs if (d / ROW_FILE).is_file()]


def aggregate(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean, sample standard deviation (0 for one seed) and per-seed scores of one variant's rows."""
    import numpy as np

    columns = [c for c in rows[0]["scores"] if all(c in r["scores"] for r in rows)]
    values = {c: np.array([r["scores"][c] for r in rows], dtype=float) for c in columns}
    return {
        "mean": {c: float(v.mean()) for c, v in values.items()},
        "sd": {c: float(v.std(ddof=1)) if len(v) > 1 else 0.0 for c, v in values.items()},
        "seeds": [int(r["recipe"]["seed"]) for r in rows],
        "per_seed": {str(r["recipe"]["seed"]): r["scores"] for r in rows},
    }


def training_seconds(run_dir: Path, stages: Sequence[str]) -> dict[str, Any]:
    """The variant's training cost from its stage manifests, which count work done before a resume (this
    process's clock would not) and a stage 1 shared with the full model (the variant's recipe pays for it)."""
    cpu, wall = {}, {}
    for stage in stages:
        s = json.loads((run_dir / stage / "manifest.json").read_text())["seconds"]
        if stage == "stage1":
            cpu[stage], wall[stage] = s["cpu"], s["wall"]
        else:
            cpu[stage], wall[stage] = s["prepare_cpu"] + s["train_cpu"], s["prepare_wall"] + s["train_wall"]
    return {"train_cpu_s": sum(cpu.values()), "train_wall_s": sum(wall.values()), "stage_cpu_s": cpu}


def check_same_setup(row_file: Path, setup: dict[str, Any]) -> None:
    """A finished row is reused only for the recipe and evaluation it was measured with."""
    stored = json.loads(row_file.read_text())
    changed = [k for k, v in setup.items() if stored.get(k) != v]
    if changed:
        raise SystemExit(
            f"{row_file} was measured with another {' and '.join(changed)} than this run's; "
            "use another --out, or delete that variant's directory to measure it again"
        )


def markdown_table(rows: dict[str, dict[str, Any]]) -> str:
    """rows: variant -> `aggregate`. With more than one seed anywhere, cells read mean +- sd."""
    from shared.evaluation.figures import SEEN_COLUMNS, UNSEEN_COLUMNS

    cols = [c for c in (*SEEN_COLUMNS, *UNSEEN_COLUMNS) if any(c in r["mean"] for r in rows.values())]
    spread = any(len(r["seeds"]) > 1 for r in rows.values())
    head = "| variant | " + ("seeds | " if spread else "") + " | ".join(c.replace("/", " ") for c in cols) + " |"
    sep = "|---|" + "---|" * (len(cols) + spread)
    lines = [head, sep]
    for variant, row in rows.items():
        mean, sd = row["mean"], row["sd"]
        cells = ["" if c not in mean else f"{mean[c]:.1f} +- {sd[c]:.1f}" if spread else f"{mean[c]:.1f}" for c in cols]
        seeds = [", ".join(map(str, row["seeds"]))] if spread else []
        lines.append(f"| {DESCRIPTIONS.get(variant, variant)} | " + " | ".join([*seeds, *cells]) + " |")
    return "\n".join(lines)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m services.central_learner.ablations", description=__doc__.split("\n")[0])
    p.add_argument("--config", type=Path, required=True, help="the recipe of the full model")
    p.add_argument("--out", type=Path, default=None, help="default: <recipe run_dir>-ablation")
    p.add_argument("--variants", nargs="+", choices=VARIANTS, default=list(VARIANTS))
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--trials", type=int, default=None, help="trials per task and split (default: the recipe's)")
    p.add_argument("--splits", nargs="+", default=None, help="default: the recipe's evaluation splits")
    p.add_argument("--tasks", nargs="+", default=None, help="default: every arm7 task")
    p.add_argument("--seeds", nargs="+", type=int, default=None, help="training seeds (default: the recipe's)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--no-progress", action="store_true")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    os.environ.setdefault("MUJOCO_GL", "egl")
    a = parse_args(argv)
    import torch

    from services.central_learner.train import run, stages_of
    from services.central_learner.training.policy_stage import policy_dir
    from services.central_learner.training.recipe import load_recipe
    from shared.evaluation.figures import plot_main_results
    from shared.evaluation.harness import HarnessConfig, run_benchmark
    from shared.evaluation.trials import PolicyController
    from shared.vlwa import VLWAPolicy

    torch.set_num_threads(a.threads)
    base = load_recipe(a.config, a.overrides)
    out = a.out or base.run_dir.with_name(f"{base.run_dir.name}-ablation")
    ev = base.evaluation
    rows: dict[str, dict[str, Any]] = {}
    timings: dict[str, list[dict[str, float]]] = {}
    evaluation = {
        "splits": list(a.splits or ev.splits),
        "trials": a.trials or ev.trials,
        "tasks": list(a.tasks) if a.tasks else None,
        "chunk_steps": ev.chunk_steps,
    }
    runs = [(v, seed) for v in a.variants for seed in (a.seeds or [base.seed])]
    for variant, seed in runs:
        recipe = variant_recipe(base.model_copy(update={"seed": seed}), variant)
        run_dir = row_dir(out, variant, seed, base.seed)
        setup = {"recipe": recipe.model_dump(mode="json"), "evaluation": evaluation}
        if (run_dir / ROW_FILE).is_file():
            check_same_setup(run_dir / ROW_FILE, setup)
            print(f"{variant} seed {seed}: finished earlier ({run_dir / ROW_FILE})", flush=True)
            continue
        run_dir.mkdir(parents=True, exist_ok=True)
        share_stage1(variant, row_dir(out, "full", seed, base.seed), run_dir)
        stages = stages_of(recipe, "all")
        for stage in stages:
            if stage == "stage1" and (run_dir / "stage1" / "manifest.json").is_file():
                continue
            run(stage, recipe, run_dir, not a.no_progress)
        policy = VLWAPolicy.load(policy_dir(run_dir, "stage3"))
        config = HarnessConfig(
            splits=tuple(evaluation["splits"]),
            trials=evaluation["trials"],
            tasks=tuple(evaluation["tasks"]) if evaluation["tasks"] else None,
            chunk_steps=evaluation["chunk_steps"],
            videos=ev.videos,
            image_size=policy.config.vlm.vision.image_size,
            progress=not a.no_progress,
        )
        rep = run_benchmark(PolicyController(policy), config, run_dir / "eval", variant, version=policy.info.version)
        seconds = {**training_seconds(run_dir, stages), "eval_wall_s": rep["seconds"]["wall"]}
        row = {"scores": rep["headline"], "seconds": seconds, **setup}
        (run_dir / ROW_FILE).write_text(json.dumps(row, indent=1))
        print(json.dumps({f"{variant} seed {seed}": rep["headline"]}, indent=1), flush=True)
    for variant in VARIANTS:
        if finished := finished_rows(out, variant):
            rows[variant], timings[variant] = aggregate(finished), [r["seconds"] for r in finished]
    table = {
        "recipe": base.name,
        "variants": {v: DESCRIPTIONS[v] for v in rows},
        "scores": {v: r["mean"] for v, r in rows.items()},
        "sd": {v: r["sd"] for v, r in rows.items()},
        "seeds": {v: r["per_seed"] for v, r in rows.items()},
        "seconds": timings,
    }
    (out / "ablation.json").write_text(json.dumps(table, indent=1))
    (out / "ablation.md").write_text(markdown_table(rows) + "\n")
    names = {v: f"{DESCRIPTIONS[v]} (n={len(r['seeds'])})" for v, r in rows.items()}
    plot_main_results(
        {names[v]: r["mean"] for v, r in rows.items()},
        out / "ablation.png",
        f"{base.name}: ablations (same budget; mean and sd over training seeds)",
        errors={names[v]: r["sd"] for v, r in rows.items()},
    )
    print(markdown_table(rows))
    return table


if __name__ == "__main__":
    main()
