"""`make experiment`: the paper's inner-outer loop RL comparison, in simulation, on the real services.

Paper (Sec. "RL Results"): on PnP tasks whose object positions lie beyond the post-training region, the
same budget of RL training episodes for four strategies: the original VLWA, the inner loop only, the
outer loop only, and both. Here every strategy is the same stack of processes (`RLStack`: redis-server,
the Zenoh router, central learner, inference, edge actor, a rollout worker on split `--split` (``near``:
objects in a ring just outside the post-training region) with the simulated operator taking over when the
policy stalls), started afresh for each task and strategy and differing only in two switches:

- inner loop: on, the worker names the edge's residual adapter in ``POST /act`` (the edge trains it
  from rollouts, interventions and the task's post-training demonstrations in its prior) and the
  evaluation applies it in the gated phases; off, the worker runs ``--use-residual false`` and the
  evaluation asks for no adapter (the edge still hosts the operator API and forwards episodes; it gets
  no demonstrations and drops, rather than relabels, its unused buffers after a VLWA sync).
- outer loop: on, after `--round-at` of the episodes the envs are paused, the central learner runs one
  fine-tuning round on the aggregated dataset (post-training demonstrations, forwarded successes and
  intervention segments) through ``POST /admin/outer-loop/round``, evaluates the candidate against the
  current version on its own `--gate-seeds` seeds, on the task and on every `--guard-tasks` task on
  ``seen``, and publishes it only if the tasks gate passes (`shared.evaluation.gate`); once
  the inference service serves it and the edge has refreshed (relabel and warm-up), the envs resume, so
  the rest of the budget runs on the new version. Off: ``outer_loop.enabled = false``.

The original VLWA is the configuration with both switches off; it learns nothing from rollouts, so its
training episodes are not run (its final policy is the starter by construction). Each strategy's final
policy is then evaluated without the operator on the same held-out seeds (paired: same scenes, same
policy-noise seeds). Success rates with 95% Wilson intervals go to `--out`: ``rl_experiment.json``,
``rl_experiment.md`` (with the paper's real-robot numbers beside them) and ``rl_experiment.png``.

    make experiment                         # base: configs/fit_more.yaml, trained once (var/experiment/fit_more)
    make experiment ARGS="--checkpoint DIR --post-training DIR --episodes 40 --eval-seeds 40"
    make experiment ARGS="--smoke"                    # one task, 2 episodes, 2 seeds: a plumbing check
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shlex
import shutil
import sys
import threading
import time
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

from tqdm import tqdm

from deploy import bootstrap
from deploy.experiment_report import STRATEGIES, RunResult, Strategy, TrainingStats, write_report
from deploy.rl_stack import RLStack
from shared.evaluation.remote import Evaluator, eval_seeds
from shared.recording.reader import read_episode
from shared.vlwa.checkpoint import read_manifest
from shared.vlwa.config import PolicyConfig, from_dict
from shared.wire.schemas.transition import EpisodeSummary

DEFAULT_DATA = Path("var/experiment")
"""where bases are trained once and cached, one `deploy.bootstrap` data root per profile, apart from `make up`'s"""
GATE_SEED0 = 200_000
"""first seed of the outer loop's own evaluation (disjoint from the held-out evaluation's)"""


@dataclass(frozen=True)
class ExperimentConfig:
    """Budgets and switches shared by every task and strategy."""

    checkpoint: Path
    post_training: Path
    tasks: tuple[str, ...] = ("cube_in_bin", "block_on_mat")
    strategies: tuple[str, ...] = tuple(s.name for s in STRATEGIES)
    split: str = "near"
    guard_tasks: tuple[str, ...] = ("cube_in_bin", "block_on_mat")
    """post-training tasks the outer loop's candidate must not forget (evaluated on seen)"""
    episodes: int = 150
    """training episodes per strategy (with the simulated operator)"""
    eval_seeds: int = 40
    envs: int = 2
    chunk_steps: int = 4
    """K, the inner loop's measured best (as the services' defaults)"""
    round_at: float = 0.5
    """fraction of the episodes after which the outer loop's round runs"""
    finetune_steps: int = 2000
    finetune_samples: int = 5000
    finetune_lr: float = 3e-4
    anchor: float = 1.0
    """distillation toward the base on the round's post-training samples (FinetuneConfig.anchor)"""
    merge: float = 1.0
    gate_seeds: int = 20
    """seeds per suite of the outer loop's candidate-versus-current evaluation (the tasks gate)"""
    gate: tuple[str, ...] = ("approach", "grasp", "place")
    bound: float = 0.05
    explore_std: float = 0.1
    intervention_bc: float = 10.0
    utd: float = 2.0
    publish_every: int = 50
    stall_decisions: int = 3
    operator_budget: int = 300
    train_max_steps: int = 200
    """step limit of the training episodes (evaluation keeps the task's)"""
    seed: int = 0
    work: Path = Path("runs/experiment")


def _shown(path: Path) -> str:
    """`path` relative to the working directory when inside it: results are committed, machines differ."""
    try:
        return str(path.relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def policy_config(checkpoint: Path) -> PolicyConfig:
    return from_dict(PolicyConfig, read_manifest(checkpoint, "policy")["config"])


def task_demos(post_training: Path, task: str, out: Path) -> Path:
    """A folder of links to the post-training demonstrations of `task` (the edge's prior for that task)."""
    out.mkdir(parents=True, exist_ok=True)
    for path in sorted(post_training.glob("*.mcap")):
        if read_episode(path, images=False).meta.task == task and not (out / path.name).exists():
            (out / path.name).symlink_to(path.resolve())
    if not any(out.glob("*.mcap")):
        raise SystemExit(f"no post-training demonstrations of {task} in {post_training}")
    return out


def edge_settings(cfg: ExperimentConfig, policy: PolicyConfig, demos: Path | None) -> dict[str, str]:
    """The edge's residual and TD3 settings; `demos` (the inner loop's prior) None: the inner loop is off."""
    residual = {"bound": cfg.bound, "explore_std": cfg.explore_std, "horizon": policy.expert.horizon,
                "embedding_dim": policy.vlm.dim}  # fmt: skip
    settings = {
        "TANDEM_EDGE_GATE_PHASES": json.dumps(list(cfg.gate)), "TANDEM_EDGE_RESIDUAL": json.dumps(residual),
        "TANDEM_EDGE_TD3": json.dumps({"utd_ratio": cfg.utd, "intervention_bc": cfg.intervention_bc}),
        "TANDEM_EDGE_PUBLISH_EVERY": str(cfg.publish_every), "TANDEM_EDGE_SEED": str(cfg.seed),
        "TANDEM_EDGE_DEMO_STRIDE": str(cfg.chunk_steps),
    }  # fmt: skip
    if demos is not None:
        settings["TANDEM_EDGE_DEMOS_DIR"] = str(demos)
    else:  # its buffers feed no one: nothing to relabel after a sync
        settings["TANDEM_EDGE_REFRESH_MODE"] = "drop"
    return settings


def outer_round(stack: RLStack, strategy: Strategy, timeout_s: float = 1800.0) -> dict[str, Any]:
    """One fine-tuning round with the envs paused; returns its report once the new version serves everywhere."""
    stack.operator("pause")

    def forwarded() -> bool:  # the round must see every episode the edge has forwarded so far
        edge = stack.edge_status()
        return edge["forward_pending"] == 0 and stack.central_state()["dataset"]["episodes"] >= edge["forwarded"]

    stack.wait(forwarded, 300, "forwarded episodes stored by the central learner")
    stack.request_round()

    def finished() -> bool:
        loop = stack.central_state()["outer_loop"]
        return loop["rounds"] >= 1 and loop["phase"] == "idle"

    stack.wait(finished, timeout_s, "the outer loop's round")
    report = stack.central_state()["outer_loop"]["history"][-1]
    if report["outcome"] == "published":
        version = report["candidate_version"]
        stack.wait(lambda: stack.served_version() == version, 300, f"inference serving v{version}")

        def refreshed() -> bool:
            edge = stack.edge_status()
            warm = edge["warmup_left"] == 0 or starved(edge)
            return edge["trained_against"] == version and (not strategy.inner or warm)

        stack.wait(refreshed, timeout_s, f"edge refreshed to v{version}")
    stack.operator("resume")
    return report


def machine() -> str:
    """What the report says it ran on: CPU model, cores, accelerator."""
    import torch

    cpuinfo = Path("/proc/cpuinfo")
    lines = cpuinfo.read_text().splitlines() if cpuinfo.is_file() else []
    names = [line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")]
    model = names[0] if names else platform.processor() or platform.machine()
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
    return f"{model}, {os.cpu_count()} cores, {gpu}"


def starved(edge: dict[str, Any]) -> bool:
    """Too few rows for the edge to learn at all (a tiny run): neither warm-up nor updates will happen."""
    return edge["online_rows"] + edge["prior_rows"] < edge["learning_starts"]


def learner_idle(stack: RLStack) -> bool:
    """No rows queued and no update due: the adapter the edge last published is its final one."""
    s = stack.edge_status()
    return s["queued"] == 0 and (starved(s) or (s["budget"] < 1.0 and s["warmup_left"] == 0))


def start_stack(stack: RLStack, cfg: ExperimentConfig, task: str, strategy: Strategy, policy: PolicyConfig) -> None:
    """Central learner (outer loop switched), inference following it, edge (demonstrations only for the inner loop)."""
    stack.start_central(
        initial_checkpoint=cfg.checkpoint, post_training_dir=cfg.post_training,
        outer_loop={"enabled": strategy.outer, "every_successes": 1_000_000, "every_minutes": None,
                    "gate": "tasks", "check_interval_s": 0.5},  # rounds only when asked (round_at)
        finetune={"samples": cfg.finetune_samples, "steps": cfg.finetune_steps, "lr": cfg.finetune_lr,
                  "anchor": cfg.anchor, "merge": cfg.merge, "nproc": 1},
        evaluation={"task": task, "split": cfg.split, "seeds": [GATE_SEED0 + i for i in range(cfg.gate_seeds)],
                    "chunk_steps": cfg.chunk_steps, "guard_tasks": list(cfg.guard_tasks)},
    )  # fmt: skip
    stack.start_inference()
    demos = task_demos(cfg.post_training, task, stack.work / "demos") if strategy.inner else None
    stack.start_edge(edge_settings(cfg, policy, demos))
    stack.wait_ready()
    if strategy.inner:
        stack.wait(lambda: stack.edge_status()["demos_loaded"], 900, "demonstrations labelled")


def train(
    stack: RLStack, cfg: ExperimentConfig, task: str, strategy: Strategy, policy: PolicyConfig
) -> tuple[list[EpisodeSummary], list[dict[str, Any]]]:
    """The training episodes (and the outer loop's round among them); returns their summaries and the rounds."""
    per_env = math.ceil(cfg.episodes / cfg.envs)
    total = per_env * cfg.envs
    stack.start_worker(
        [
            "--num-envs", str(cfg.envs), "--episodes", str(per_env), "--tasks", json.dumps([task]),
            "--split", cfg.split, "--chunk-steps", str(cfg.chunk_steps), "--seed", str(cfg.seed + 1),
            "--image-size", str(policy.vlm.vision.image_size), "--use-residual", str(strategy.inner).lower(),
            "--operator.stall-decisions", str(cfg.stall_decisions), "--operator.budget-steps", str(cfg.operator_budget),
            "--max-steps", str(cfg.train_max_steps),
        ]
    )  # fmt: skip
    summaries = stack.summaries()
    bar = tqdm(total=total, desc=f"{task} / {strategy.name}: training episodes", leave=False)

    def reached(n: int) -> bool:
        done = summaries.count()
        if done > bar.n:
            bar.update(done - bar.n)
        return done >= n

    rounds = []
    if strategy.outer:
        stack.wait(lambda: reached(round(cfg.round_at * total)), 7200, "the round's episodes")
        rounds.append(outer_round(stack, strategy))
    stack.wait(lambda: reached(total), 7200, f"{total} training episodes")
    bar.close()
    if strategy.inner:
        stack.wait(lambda: learner_idle(stack), 600, "the edge's learner done with its budget")
    return summaries.complete(), rounds


def run_one(cfg: ExperimentConfig, task: str, strategy: Strategy, policy: PolicyConfig) -> RunResult:
    """A fresh stack for one task and strategy: train (unless both loops are off), then evaluate."""
    t0 = time.monotonic()
    work = (cfg.work / task / strategy.name).resolve()
    shutil.rmtree(work, ignore_errors=True)
    episodes: list[EpisodeSummary] = []
    rounds: list[dict[str, Any]] = []
    with RLStack(work) as stack:
        start_stack(stack, cfg, task, strategy, policy)
        if strategy.inner or strategy.outer:
            episodes, rounds = train(stack, cfg, task, strategy, policy)
        evaluator = Evaluator(
            stack.inference_url, task, cfg.split, chunk_steps=cfg.chunk_steps, gate=list(cfg.gate),
            image_size=policy.vlm.vision.image_size,
        )  # fmt: skip
        try:
            evaluation = evaluator.run(
                eval_seeds(cfg.eval_seeds), stack.edge_id if strategy.inner else None, f"{task} / {strategy.name}"
            )
        finally:
            evaluator.close()
    return RunResult(
        task=task, strategy=strategy.name, evaluation=evaluation, training=TrainingStats.of(episodes),
        rounds=tuple(rounds), seconds=time.monotonic() - t0,
    )  # fmt: skip


def parse_args(argv: list[str] | None = None) -> tuple[ExperimentConfig, argparse.Namespace]:
    d = ExperimentConfig(Path(), Path())
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "--data", type=Path, default=DEFAULT_DATA, help="where bases are trained and cached (<data>/<profile>)"
    )
    p.add_argument("--profile", default="fit_more", choices=bootstrap.PROFILES, help="the base's training recipe")
    p.add_argument(
        "--checkpoint", type=Path, help="base VLWA (default <data>/<profile>/checkpoints/starter, trained once)"
    )
    p.add_argument(
        "--post-training", type=Path, help="post-training demos (default <data>/<profile>/datasets/post_training)"
    )
    p.add_argument("--tasks", nargs="+", default=list(d.tasks), help="PnP tasks")
    p.add_argument("--split", default=d.split, help="the training and evaluation split of the tasks")
    p.add_argument("--guard-tasks", nargs="*", default=list(d.guard_tasks), help="the tasks gate's guards (seen)")
    p.add_argument("--chunk-steps", type=int, default=d.chunk_steps, help="K: executed prefix of every chunk")
    p.add_argument("--explore-std", type=float, default=d.explore_std, help="the residual's exploration noise")
    p.add_argument("--intervention-bc", type=float, default=d.intervention_bc, help="BC weight on interventions")
    p.add_argument("--operator-budget", type=int, default=d.operator_budget, help="most steps one takeover drives")
    p.add_argument("--train-max-steps", type=int, default=d.train_max_steps, help="training episodes' step limit")
    p.add_argument("--strategies", nargs="+", default=list(d.strategies), choices=list(d.strategies))
    p.add_argument("--episodes", type=int, default=d.episodes, help="training episodes per strategy and task")
    p.add_argument("--eval-seeds", type=int, default=d.eval_seeds, help="held-out evaluation episodes per run")
    p.add_argument("--envs", type=int, default=d.envs, help="environments of the rollout worker")
    p.add_argument("--round-at", type=float, default=d.round_at, help="fraction of the episodes before the round")
    p.add_argument("--finetune-steps", type=int, default=d.finetune_steps, help="optimiser steps of the round")
    p.add_argument("--finetune-samples", type=int, default=d.finetune_samples, help="samples the round draws")
    p.add_argument("--finetune-lr", type=float, default=d.finetune_lr, help="the round's learning rate")
    p.add_argument("--anchor", type=float, default=d.anchor, help="distillation weight toward the base (0: off)")
    p.add_argument("--merge", type=float, default=d.merge, help="candidate = base + merge (update - base)")
    p.add_argument("--gate-seeds", type=int, default=d.gate_seeds, help="seeds per suite of the round's own evaluation")
    p.add_argument("--stall-decisions", type=int, default=d.stall_decisions, help="simulated operator takes over")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--work", type=Path, default=d.work, help="logs and the services' data, per task and strategy")
    p.add_argument("--out", type=Path, default=Path("docs/results"), help="where the table and figure go")
    p.add_argument("--smoke", action="store_true", help="first task only, 2 episodes, 2 seeds, a 3-step round")
    args = p.parse_args(argv)
    profile = "quick" if args.smoke else args.profile
    root = args.data / profile  # a base per recipe: a smoke run's quick base never stands in for the real one
    checkpoint = args.checkpoint or bootstrap.starter_dir(root)
    post_training = args.post_training or bootstrap.post_training_dir(root)
    if args.checkpoint is None and not (checkpoint / "manifest.json").is_file():
        bootstrap.run(root, profile)
    cfg = ExperimentConfig(
        checkpoint=checkpoint.absolute(), post_training=post_training.absolute(), tasks=tuple(args.tasks),
        strategies=tuple(args.strategies), split=args.split, guard_tasks=tuple(args.guard_tasks),
        episodes=args.episodes, eval_seeds=args.eval_seeds, envs=args.envs, chunk_steps=args.chunk_steps,
        round_at=args.round_at, finetune_steps=args.finetune_steps, finetune_samples=args.finetune_samples,
        finetune_lr=args.finetune_lr, anchor=args.anchor, merge=args.merge, gate_seeds=args.gate_seeds,
        explore_std=args.explore_std, intervention_bc=args.intervention_bc, stall_decisions=args.stall_decisions,
        operator_budget=args.operator_budget, train_max_steps=args.train_max_steps, seed=args.seed, work=args.work,
    )  # fmt: skip
    if args.smoke:
        cfg = replace(
            cfg, tasks=cfg.tasks[:1], guard_tasks=cfg.guard_tasks[:1], episodes=2, eval_seeds=2, finetune_steps=3,
            finetune_samples=16, gate_seeds=1, train_max_steps=40,
        )  # fmt: skip
    return cfg, args


class LoadSampler:
    """The 1-minute load average every `interval_s` while the experiment runs (the machine is shared)."""

    def __init__(self, interval_s: float = 15.0) -> None:
        self.samples = [os.getloadavg()[0]]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(interval_s,), daemon=True)
        self._thread.start()

    def _run(self, interval_s: float) -> None:
        while not self._stop.wait(interval_s):
            self.samples.append(os.getloadavg()[0])

    def stop(self) -> dict[str, float]:
        self._stop.set()
        return {"mean": sum(self.samples) / len(self.samples), "max": max(self.samples), "samples": len(self.samples)}


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    cfg, args = parse_args(argv)
    t0, load0, sampler = time.monotonic(), os.getloadavg(), LoadSampler()
    policy = policy_config(cfg.checkpoint)
    strategies = [s for s in STRATEGIES if s.name in cfg.strategies]
    print(f"load average {load0[0]:.2f} on {os.cpu_count()} cores; {len(cfg.tasks)} tasks x {len(strategies)} "
          f"strategies, {cfg.episodes} training episodes and {cfg.eval_seeds} evaluation seeds each")  # fmt: skip
    results = []
    runs = [(task, s) for task in cfg.tasks for s in strategies]
    for task, strategy in tqdm(runs, desc="runs (task x strategy)"):
        results.append(run_one(cfg, task, strategy, policy))
        r = results[-1]
        tqdm.write(f"{task} / {strategy.name}: {r.evaluation.successes}/{r.evaluation.n} successes, task score "
                   f"{r.evaluation.mean_score:.1f} ({r.seconds / 60:.1f} min)")  # fmt: skip
    command = "make experiment" + (f' ARGS="{shlex.join(argv)}"' if argv else "")
    meta = {
        "command": command, "checkpoint": _shown(cfg.checkpoint), "post_training": _shown(cfg.post_training),
        "config": {k: str(v) if isinstance(v, Path) else v for k, v in cfg.__dict__.items()},
        "cpus": os.cpu_count(), "load_start": load0, "load_end": os.getloadavg(), "load_1min": sampler.stop(),
        "wall_s": time.monotonic() - t0, "finished": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "machine": machine(),
    }  # fmt: skip
    paths = write_report(args.out, results, meta)
    print(f"wrote {', '.join(str(p) for p in paths)} in {meta['wall_s'] / 60:.1f} min")


if __name__ == "__main__":
    main()
