"""The outer loop's update, offline: which fine-tuning lifts the target without forgetting the rest?

One collection, many updates, all judged on the same seeds. The collection runs the real stack on
loopback (redis-server, the Zenoh router, the central learner with its outer loop off so it only stores
what the edge forwards, inference, the edge with the inner loop on, a rollout worker with the simulated
operator) for `--episodes` operator-assisted episodes of `--task` on `--split`. Then, in this process,
each `--variant` draws a training set from those episodes and the post-training demonstrations with the
central learner's own `AggregatedDataset` (autonomous finishes of successes, post-takeover intervention
segments), runs `services.central_learner.update.run_update` on the base, and is evaluated without an
operator on the target suite (`--task` on `--split`) and on every guard task on the post-training split
`seen`, `--seeds` seeds each (the same seeds for every policy: paired), playing `--chunk-steps` of each
chunk: pick the base's best (`services.central_learner.evaluate --chunk-steps`), since a base that plays a
chunk length badly starts at the floor, where forgetting cannot show. `shared.evaluation.gate.judge`
decides as the outer loop's tasks gate would.

    .venv/bin/python experiments/outer_update.py --checkpoint DIR --post-training DIR [--episodes 150] \\
        [--chunk-steps 8] [--variant 'NAME:steps=2000,lr=3e-4,samples=5000,ratios=0/1/1,anchor=1,merge=0.5' ...]

A variant sets `FinetuneConfig` fields and `ratios` (post_training/rollouts/interventions). Writes
``outer_update.{json,md,png}`` under `--out` (default runs/outer_update); the collection and every
candidate are kept there, so a rerun with more variants evaluates only the new ones.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch
from tqdm import tqdm

from deploy.experiment import machine, task_demos
from deploy.rl_stack import RLStack
from services.central_learner.dataset import SOURCES, AggregatedDataset, post_training_from_dir
from services.central_learner.intake import EpisodeStore
from services.central_learner.settings import FinetuneConfig
from services.central_learner.training.recipe import set_dotted
from services.central_learner.update import run_update
from shared.evaluation.gate import judge, task_counts
from shared.evaluation.outer import HarnessEvaluate
from shared.evaluation.scoring import wilson
from shared.vlwa import VLWAPolicy

SEED0 = 300_000
"""first evaluation seed (disjoint from the rollout worker's training seeds and the experiment's)"""
DEFAULT_VARIANTS = (
    "target:steps=2000,lr=3e-4,samples=5000,ratios=0/1/1",
    "anchored:steps=2000,lr=3e-4,samples=5000,ratios=1/1/1,anchor=1",
)


def parse_variant(text: str) -> tuple[str, FinetuneConfig, dict[str, float]]:
    """``NAME:key=value,...`` -> (name, its FinetuneConfig, its mixing ratios)."""
    name, _, body = text.partition(":")
    fields: dict[str, Any] = {}
    for pair in filter(None, body.split(",")):
        set_dotted(fields, pair)  # values read as YAML, as the recipes' --set
    ratios = str(fields.pop("ratios", "0/1/1")).split("/")
    return name, FinetuneConfig(**fields), dict(zip(SOURCES, map(float, ratios), strict=True))


def collect(args: argparse.Namespace, out: Path) -> Path:
    """The operator-assisted episodes, stored by a real central learner; returns its data directory."""
    central = out / "collect" / "central"
    if (out / "collect" / "done").is_file():
        return central
    image_size = VLWAPolicy.load(args.checkpoint).config.vlm.vision.image_size
    with RLStack(out / "collect") as stack:
        stack.start_central(
            initial_checkpoint=args.checkpoint, post_training_dir=None, outer_loop={"enabled": False},
            finetune={"nproc": 1}, evaluation={"task": args.task, "split": args.split},
        )  # fmt: skip
        stack.start_inference()
        demos = task_demos(args.post_training, args.task, stack.work / "demos")
        stack.start_edge({"TANDEM_EDGE_DEMOS_DIR": str(demos), "TANDEM_EDGE_SEED": str(args.seed)})
        stack.wait_ready()
        stack.wait(lambda: stack.edge_status()["demos_loaded"], 900, "demonstrations labelled")
        per_env = -(-args.episodes // args.envs)
        stack.start_worker(
            ["--num-envs", str(args.envs), "--episodes", str(per_env), "--tasks", json.dumps([args.task]),
             "--split", args.split, "--seed", str(args.seed + 1), "--image-size", str(image_size),
             "--max-steps", str(args.train_max_steps)]
        )  # fmt: skip
        total = per_env * args.envs
        bar = tqdm(total=total, desc="stored episodes")

        def stored() -> bool:
            n = stack.central_state()["dataset"]["episodes"]
            bar.update(n - bar.n)
            return n >= total

        stack.wait(stored, 7200, f"{total} episodes stored by the central learner")
        bar.close()
    (out / "collect" / "done").write_text(str(total))
    return central


def candidate(args: argparse.Namespace, out: Path, central: Path, variant: str) -> Path:
    """The variant's updated policy (trained once, then read back)."""
    name, config, ratios = parse_variant(variant)
    path = out / "candidates" / name
    if (path / "manifest.json").is_file():
        return path
    store = EpisodeStore(central / "episodes")
    stored = [(r, store.path(r)) for r in store.records()]
    dataset = AggregatedDataset(post_training_from_dir(args.post_training), ratios)
    tset = dataset.training_set(stored, config.samples, seed=config.seed)
    policy = VLWAPolicy.load(args.checkpoint)
    t0 = time.monotonic()
    result = run_update(policy, tset.samples, config)
    print(f"{name}: {tset.summary.notes}; loss {result.losses[0]:.3f} -> {result.losses[-1]:.3f}, "
          f"{time.monotonic() - t0:.0f} s")  # fmt: skip
    policy.save(path)
    (path / "update.json").write_text(json.dumps({"variant": variant, "mix": tset.summary.notes,
                                                  "first_loss": result.losses[0], "last_loss": result.losses[-1],
                                                  "seconds": time.monotonic() - t0}))  # fmt: skip
    return path


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", type=Path, required=True, help="the base VLWA")
    p.add_argument("--post-training", type=Path, required=True, help="the post-training demonstrations (seen)")
    p.add_argument("--task", default="cube_in_bin")
    p.add_argument("--split", default="near", help="the target's split (beyond the post-training region)")
    p.add_argument("--guards", nargs="*", default=["cube_in_bin", "block_on_mat"], help="guard tasks, on seen")
    p.add_argument("--episodes", type=int, default=150)
    p.add_argument("--envs", type=int, default=2)
    p.add_argument("--train-max-steps", type=int, default=200, help="step limit of the collected episodes")
    p.add_argument("--seeds", type=int, default=30, help="evaluation seeds per suite")
    p.add_argument("--chunk-steps", type=int, default=8, help="steps of each chunk the evaluations play")
    p.add_argument("--variant", action="append", help=f"NAME:key=value,... (default: {DEFAULT_VARIANTS})")
    p.add_argument("--threads", type=int, default=2, help="torch threads of the updates and evaluations")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("runs/outer_update"))
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    central = collect(args, out)
    suites = ((args.task, args.split), *((g, "seen") for g in args.guards))
    evaluate = HarnessEvaluate(suites=suites, chunk_steps=args.chunk_steps)
    seeds = [SEED0 + i for i in range(args.seeds)]
    cache = out / f"scores_chunk{args.chunk_steps}.json"  # scores depend on the chunk played
    scores: dict[str, dict[str, float]] = json.loads(cache.read_text()) if cache.is_file() else {}
    policies = {"base": args.checkpoint.resolve()}
    for variant in args.variant or DEFAULT_VARIANTS:
        policies[variant.partition(":")[0]] = candidate(args, out, central, variant)
    for name, path in policies.items():
        if name not in scores:
            print(f"evaluating {name} on {len(evaluate.suites)} suites x {len(seeds)} seeds")
            scores[name] = evaluate(path, seeds)
            cache.write_text(json.dumps(scores, indent=1))
    report(out, args, scores, evaluate.target, variants=list(args.variant or DEFAULT_VARIANTS),
           minutes=(time.monotonic() - t0) / 60)  # fmt: skip


def report(
    out: Path, args: argparse.Namespace, scores: dict[str, dict[str, float]], target: str, *, variants: list[str],
    minutes: float,
) -> None:  # fmt: skip
    suites = list(task_counts(scores["base"]))
    rows = []
    for name, s in scores.items():
        counts = task_counts(s)
        verdict = None if name == "base" else judge(scores["base"], s, [target])
        rows.append({"policy": name, "counts": counts, "publish": None if verdict is None else verdict.publish,
                     "reason": "" if verdict is None else verdict.reason})  # fmt: skip
    lines = [
        "# The outer loop's update, offline", "",
        f"Ran {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} on {machine()}, {minutes:.0f} minutes.",
        f"Base `{args.checkpoint}`; {args.episodes} operator-assisted `{args.split}` {args.task} episodes; "
        f"{args.seeds} paired seeds per suite (from {SEED0}), {args.chunk_steps} steps of each chunk played; "
        f"target `{target}`.", "",
        f"    .venv/bin/python experiments/outer_update.py --checkpoint {args.checkpoint} --post-training "
        f"{args.post_training} --episodes {args.episodes} --seeds {args.seeds} --chunk-steps {args.chunk_steps}"
        + "".join(f" --variant '{v}'" for v in variants), "",
        "| policy | " + " | ".join(suites) + " | tasks gate |", "|---" * (len(suites) + 2) + "|",
    ]  # fmt: skip
    for r in rows:
        cells = []
        for suite in suites:
            k, n = r["counts"][suite]
            lo, hi = wilson(k, n)
            cells.append(f"{k}/{n} [{lo:.2f}, {hi:.2f}]")
        gate = "" if r["publish"] is None else ("publish" if r["publish"] else "reject")
        lines.append(f"| {r['policy']} | " + " | ".join(cells) + f" | {gate} |")
    lines += ["", "Variants (FinetuneConfig fields; ratios post_training/rollouts/interventions):", ""]
    lines += [f"- `{v}`" for v in variants]
    lines += ["", "Gate reasons:", ""] + [f"- {r['policy']}: {r['reason']}" for r in rows if r["reason"]]
    (out / "outer_update.md").write_text("\n".join(lines) + "\n")
    (out / "outer_update.json").write_text(json.dumps({"target": target, "rows": rows, "scores": scores}, indent=1))
    fig, ax = plt.subplots(figsize=(2 + 1.6 * len(rows), 3.5))
    width = 0.8 / len(suites)
    for j, suite in enumerate(suites):
        rates = [r["counts"][suite][0] / r["counts"][suite][1] for r in rows]
        errs = [[rate - wilson(*r["counts"][suite])[0] for r, rate in zip(rows, rates, strict=True)],
                [wilson(*r["counts"][suite])[1] - rate for r, rate in zip(rows, rates, strict=True)]]  # fmt: skip
        ax.bar([i + j * width for i in range(len(rows))], rates, width, yerr=errs, capsize=3, label=suite)
    ax.set_xticks([i + width * (len(suites) - 1) / 2 for i in range(len(rows))], [r["policy"] for r in rows])
    ax.set_ylabel("success (95% Wilson)")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "outer_update.png", dpi=120)
    print((out / "outer_update.md").read_text())


if __name__ == "__main__":
    main()
