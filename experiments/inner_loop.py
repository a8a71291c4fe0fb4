"""The inner loop's RL experiment: does the edge's residual raise success beyond the post-training region?

The paper's setting (Sec. "Inner-Outer Loop Reinforcement Learning"): a pick-and-place task whose object
positions lie outside the post-training region (sim split ``near``: a ring just outside each seen box,
the task otherwise as trained; ``stg`` also reverses the objects' relation), the VLWA frozen, a fixed budget of
training episodes with a (simulated) operator in the loop. Everything runs as real processes on
loopback: redis-server, the Zenoh router, ``python -m services.inference --checkpoint DIR``,
``python -m services.edge_actor`` (demonstrations of the seen split in its prior buffer) and
``python -m services.sim_env`` rollout workers with the simulated operator taking over through the
edge's API. Evaluation episodes run in this process without an operator (their own seeds, the same
seeds and policy-noise seeds for every evaluation, so the comparisons are paired): the base policy
first, then the policy with the edge's adapter at each `--eval-at` point (training paused meanwhile).
In evaluation the residual acts only in the gated phases (`--gate`), as the design intends. Before each
evaluation the rollouts pause until the learner has made every update the update-to-data ratio owes
(`--no-drain`: evaluate at once), so a learner slower than the rollouts (a larger critic ensemble, a loaded
machine) is compared at the same number of updates per transition.

Prints the success curve and the final rates with 95% Wilson intervals, writes ``inner_loop.png`` and
``inner_loop.json`` under `--out`. Target: +20 points over the base policy within 150 episodes.

    .venv/bin/python experiments/inner_loop.py --checkpoint DIR [--episodes 150] [--eval-episodes 30]
    .venv/bin/python experiments/inner_loop.py --random-init --episodes 4 --eval-episodes 2   # smoke run

The setting that meets the target (+35.6 points over twelve seeds when measured):
``--operator-hold subtask --stall-decisions 3 --operator-budget 300 --train-max-steps 200 --explore-std 0.1
--intervention-bc 10 --chunk-steps 4``; the defaults (K = 8 among them) are the first experiments'.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
from tqdm import tqdm

from deploy.rl_stack import RLStack, generate_demos
from services.central_learner.training.recipe import set_dotted
from shared.evaluation.remote import Evaluation, Evaluator, eval_seeds
from shared.evaluation.scoring import operator_share
from shared.vlwa.checkpoint import read_manifest
from shared.vlwa.config import PolicyConfig, from_dict
from shared.wire.schemas.transition import EpisodeSummary


@dataclass(frozen=True)
class EvalPoint:
    episodes: int
    """training episodes done when this evaluation ran"""
    policy: str
    """base or residual"""
    evaluation: Evaluation


def served_config(checkpoint: Path | None) -> PolicyConfig:
    """The served policy's config (random init: the default), for the residual's shapes and the image size."""
    if checkpoint is None:
        return PolicyConfig()
    return from_dict(PolicyConfig, read_manifest(checkpoint, "policy")["config"])


def drained(status: dict[str, Any]) -> bool:
    """The edge has spent its update-to-data budget (less than one update left) and finished warming up."""
    return status["budget"] < 1.0 and status["warmup_left"] == 0


def td3_fields(pairs: list[str]) -> dict[str, Any]:
    """``FIELD=VALUE`` pairs (values read as YAML, as the recipes' ``--set``) -> the fields they name."""
    fields: dict[str, Any] = {}
    for pair in pairs:
        set_dotted(fields, pair)
    return fields


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", type=Path, help="trained VLWA policy directory (the frozen base policy)")
    src.add_argument("--random-init", action="store_true", help="an untrained VLWA (smoke runs only)")
    p.add_argument("--task", default="cube_in_bin", help="a PnP task")
    p.add_argument("--split", default="near", help="split of training and evaluation episodes (positions beyond)")
    p.add_argument("--episodes", type=int, default=150, help="training episode budget (with the operator)")
    p.add_argument("--eval-episodes", type=int, default=30, help="episodes per evaluation (no operator)")
    p.add_argument("--eval-at", type=int, nargs="*", default=[50, 100], help="extra evaluations after N episodes")
    p.add_argument("--envs", type=int, default=2, help="environments of the rollout worker")
    p.add_argument("--chunk-steps", type=int, default=8, help="K: executed steps per chunk")
    p.add_argument(
        "--demos",
        type=int,
        default=20,
        help="post-training demonstrations (seen split) for the prior (0: none, the prior holds interventions only)",
    )
    p.add_argument("--gate", nargs="+", default=["approach", "grasp", "place"], help="phases the residual acts in")
    p.add_argument("--bound", type=float, default=0.05, help="residual bound (m / gripper fraction)")
    p.add_argument(
        "--bounds", type=float, nargs="*", default=[],
        help="per-dimension bounds (ee x, y, z in m, gripper fraction); default: --bound for each",
    )  # fmt: skip
    p.add_argument("--explore-std", type=float, default=0.3, help="explore-mode residual noise (fraction of bound)")
    p.add_argument(
        "--noise-scale", type=float, default=1.0,
        help="VLWA flow-noise scale of every POST /act: rollouts, labels and evaluations (1: sample the policy)",
    )  # fmt: skip
    p.add_argument("--utd", type=float, default=2.0, help="gradient updates per rollout transition")
    p.add_argument(
        "--intervention-bc", type=float, default=0.0, help="TD3Config.intervention_bc (pull toward operator actions)"
    )
    p.add_argument(
        "--td3", action="append", default=[], metavar="FIELD=VALUE",
        help="another TD3Config field, e.g. --td3 actor_lr=1e-4 (repeatable; the edge validates it)",
    )  # fmt: skip
    p.add_argument("--stall-decisions", type=int, default=6, help="the simulated operator takes over after")
    p.add_argument(
        "--operator-hold", choices=("subtask", "episode"), default="subtask",
        help="the simulated operator drives to the end of the subtask, or of the task",
    )  # fmt: skip
    p.add_argument("--operator-budget", type=int, default=60, help="most env steps one takeover drives")
    p.add_argument(
        "--takeover-penalty", type=float, default=0.0,
        help="reward subtracted from the policy's decision before each takeover (SimSettings.takeover_penalty)",
    )  # fmt: skip
    p.add_argument(
        "--train-max-steps", type=int, default=None,
        help="step limit of training episodes (default: the task's); evaluation keeps the task's limit",
    )  # fmt: skip
    p.add_argument(
        "--drain", action=argparse.BooleanOptionalAction, default=True,
        help="before each evaluation, pause the rollouts until the learner has made every update the "
        "update-to-data ratio owes (a learner slower than the rollouts otherwise enters it with fewer updates)",
    )  # fmt: skip
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("runs/inner_loop"))
    return p.parse_args()


def main() -> None:
    args = parse_args()
    out = args.out.resolve()
    t_start = time.monotonic()
    config = served_config(args.checkpoint)
    image_size = config.vlm.vision.image_size
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; output in {out}")
    demos = (
        generate_demos(out / "demos", args.task, args.demos, seed=args.seed + 7, image_size=image_size)
        if args.demos
        else None
    )
    evaluator: Evaluator | None = None
    with RLStack(out) as stack:
        try:
            stack.start_inference(None if args.random_init else args.checkpoint)
            stack.start_edge(
                {
                    **({} if demos is None else {"TANDEM_EDGE_DEMOS_DIR": str(demos)}),
                    "TANDEM_EDGE_DEMO_STRIDE": str(args.chunk_steps),
                    "TANDEM_EDGE_GATE_PHASES": json.dumps(args.gate),
                    "TANDEM_EDGE_RESIDUAL": json.dumps(
                        {"bound": args.bound, "bounds": args.bounds, "explore_std": args.explore_std,
                         "horizon": config.expert.horizon, "embedding_dim": config.vlm.dim}
                    ),
                    "TANDEM_EDGE_TD3": json.dumps(
                        {"utd_ratio": args.utd, "intervention_bc": args.intervention_bc, **td3_fields(args.td3)}
                    ),
                    "TANDEM_EDGE_PUBLISH_EVERY": "50",
                    "TANDEM_EDGE_LABEL_NOISE_SCALE": str(args.noise_scale),
                    "TANDEM_EDGE_SEED": str(args.seed),
                }
            )  # fmt: skip
            stack.wait_ready()
            if demos is not None:
                stack.wait(lambda: stack.edge_status()["demos_loaded"], 900, "demonstrations labelled")
            evaluator = Evaluator(
                stack.inference_url, args.task, args.split, chunk_steps=args.chunk_steps, gate=args.gate,
                image_size=image_size, noise_scale=args.noise_scale,
            )  # fmt: skip
            seeds = eval_seeds(args.eval_episodes)
            points = [EvalPoint(0, "base", evaluator.run(seeds, None, "base @ 0"))]
            print(f"base policy: {points[0].evaluation.successes}/{points[0].evaluation.n} successes")
            per_env = -(-args.episodes // args.envs)
            stack.start_worker(
                [
                    "--num-envs", str(args.envs), "--episodes", str(per_env), "--tasks", json.dumps([args.task]),
                    "--split", args.split, "--chunk-steps", str(args.chunk_steps), "--seed", str(args.seed + 1),
                    "--image-size", str(image_size), "--operator.stall-decisions", str(args.stall_decisions),
                    "--operator.hold", args.operator_hold, "--operator.budget-steps", str(args.operator_budget),
                    "--takeover-penalty", str(args.takeover_penalty), "--noise-scale", str(args.noise_scale),
                    *([] if args.train_max_steps is None else ["--max-steps", str(args.train_max_steps)]),
                ]
            )  # fmt: skip
            summaries = stack.summaries()
            total = per_env * args.envs
            bar = tqdm(total=total, desc="training episodes")
            for at in sorted({*(a for a in args.eval_at if 0 < a < total), total}):

                def reached(at: int = at) -> bool:
                    bar.update(summaries.count() - bar.n)
                    return summaries.count() >= at

                stack.wait(reached, 7200, f"{at} training episodes")
                final = at == total
                if not final or args.drain:
                    stack.operator("pause")
                if args.drain:
                    stack.wait(lambda: drained(stack.edge_status()), 3600, f"the learner's budget after {at} episodes")
                done = summaries.count()
                points.append(EvalPoint(done, "residual", evaluator.run(seeds, stack.edge_id, f"residual @ {done}")))
                e = points[-1].evaluation
                print(f"after {done} episodes: {e.successes}/{e.n} successes (adapter v{e.adapter_version})")
                if not final:
                    stack.operator("resume")
            bar.close()
            status = stack.edge_status()
            report(args, out, points, summaries.complete(), status=status, seconds=time.monotonic() - t_start)
        finally:
            if evaluator is not None:
                evaluator.close()


def point_json(p: EvalPoint) -> dict[str, Any]:
    e = p.evaluation
    return {
        "episodes": p.episodes, "policy": p.policy, "successes": e.successes, "n": e.n, "rate": e.rate,
        "wilson95": e.ci95, "mean_score": e.mean_score, "adapter_version": e.adapter_version, "per_seed": asdict(e),
    }  # fmt: skip


def report(
    args: argparse.Namespace,
    out: Path,
    points: list[EvalPoint],
    episodes: list[EpisodeSummary],
    *,
    status: dict[str, Any],
    seconds: float,
) -> None:
    base, final = points[0].evaluation, points[-1].evaluation
    print("\nevaluation (no operator, paired seeds):")
    print(
        f"{'training episodes':>18} {'policy':>9} {'success':>9} {'95% Wilson':>15} {'task score':>10} {'adapter':>7}"
    )
    for p in points:
        e = p.evaluation
        lo, hi = e.ci95
        print(f"{p.episodes:>18} {p.policy:>9} {e.rate:>9.2f} {f'[{lo:.2f}, {hi:.2f}]':>15} {e.mean_score:>10.1f} "
              f"{e.adapter_version if e.adapter_version is not None else '-':>7}")  # fmt: skip
    complete = [e for e in episodes if e.complete]
    train_success = np.array([e.success for e in complete], float)
    autonomous = np.array([e.success and e.interventions == 0 for e in complete], float)
    interventions = np.array([e.interventions > 0 for e in complete], float)
    delta = final.rate - base.rate
    print(
        f"\ntraining episodes: {len(complete)} complete, success (with operator) {train_success.mean():.2f}, "
        f"without any intervention {autonomous.mean():.2f}, with an intervention {interventions.mean():.2f}, "
        f"operator's share of steps {operator_share(complete):.0%}"
    )
    print(f"final: base {base.rate:.2f} -> residual {final.rate:.2f} ({delta * 100:+.0f} points; target +20)")
    print(
        f"edge: {status['online_rows']} online rows, {status['prior_rows']} prior rows, {status['updates']} updates "
        f"({status['actor_updates']} actor, {status['budget']:.0f} owed), adapter v{status['adapter_version']}; "
        f"{seconds / 60:.1f} min"
    )
    results = {
        "args": {k: str(v) for k, v in vars(args).items()},
        "evaluations": [point_json(p) for p in points],
        "training": [e.model_dump(mode="json") for e in complete],
        "edge_status": status,
        "delta_points": delta * 100,
        "minutes": seconds / 60,
    }
    (out / "inner_loop.json").write_text(json.dumps(results, indent=1))
    plot(out / "inner_loop.png", points, train_success, autonomous=autonomous, interventions=interventions, args=args)
    print(f"wrote {out / 'inner_loop.png'} and {out / 'inner_loop.json'}")


def plot(
    path: Path,
    points: list[EvalPoint],
    train_success: np.ndarray,
    *,
    autonomous: np.ndarray,
    interventions: np.ndarray,
    args: argparse.Namespace,
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    base = points[0].evaluation
    lo, hi = base.ci95
    ax1.axhspan(lo, hi, color="grey", alpha=0.2, label=f"base policy 95% CI (n={base.n})")
    ax1.axhline(base.rate, color="grey")
    res = points[1:]
    if res:
        x = [p.episodes for p in res]
        y = [p.evaluation.rate for p in res]
        ci = np.array([p.evaluation.ci95 for p in res])
        ax1.errorbar(x, y, yerr=[np.subtract(y, ci[:, 0]), np.subtract(ci[:, 1], y)], marker="o", capsize=4,
                     label="base + residual (95% Wilson)")  # fmt: skip
    ax1.set(xlabel="training episodes", ylabel="success rate (eval, no operator)", ylim=(-0.02, 1.02),
            title=f"{args.task} / {args.split}: evaluation")  # fmt: skip
    ax1.legend(loc="upper left", fontsize=8)
    if len(train_success):
        w = min(20, len(train_success))
        kernel = np.ones(w) / w
        xs = np.arange(w, len(train_success) + 1)
        for series, label in ((train_success, "success (with operator)"), (autonomous, "success, no intervention"),
                              (interventions, "episodes with an intervention")):  # fmt: skip
            ax2.plot(xs, np.convolve(series, kernel, mode="valid"), marker="." if len(xs) < 30 else None, label=label)
    ax2.set(xlabel="training episode", ylabel=f"rate (rolling {min(20, max(1, len(train_success)))})",
            ylim=(-0.02, 1.02), title="training episodes")  # fmt: skip
    ax2.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
