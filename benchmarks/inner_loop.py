"""The inner loop's RL experiment: does the edge's residual raise success beyond the post-training region?

The paper's setting (Sec. "Inner-Outer Loop Reinforcement Learning"): a pick-and-place task whose object
positions lie outside the post-training region (sim split ``stg``), the VLWA frozen, a fixed budget of
training episodes with a (simulated) operator in the loop. Everything runs as real processes on
loopback: redis-server, the Zenoh router, ``python -m services.inference --checkpoint DIR``,
``python -m services.edge_actor`` (demonstrations of the seen split in its prior buffer) and
``python -m services.sim_env`` rollout workers with the simulated operator taking over through the
edge's API. Evaluation episodes run in this process without an operator (their own seeds, the same
seeds and policy-noise seeds for every evaluation, so the comparisons are paired): the base policy
first, then the policy with the edge's adapter at each `--eval-at` point (training paused meanwhile).
In evaluation the residual acts only in the gated phases (`--gate`), as the design intends.

Prints the success curve and the final rates with 95% Wilson intervals, writes ``inner_loop.png`` and
``inner_loop.json`` under `--out`. Target (issue 8): +20 points over the base policy within 150 episodes.

    .venv/bin/python benchmarks/inner_loop.py --checkpoint DIR [--episodes 150] [--eval-episodes 30]
    .venv/bin/python benchmarks/inner_loop.py --random-init --episodes 4 --eval-episodes 2   # smoke run
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import httpx
import numpy as np
from tqdm import tqdm

from services.sim_env import execute_chunk, make_env
from services.sim_env.rollout.stages import current_phase
from shared import keys
from shared.inference_client import InferenceClient
from shared.schemas.transition import EpisodeSummary
from shared.settings import ZenohSettings
from shared.testing.ports import free_port
from shared.testing.processes import ServiceProcess
from shared.testing.redis_server import RedisServer
from shared.testing.stack import start_router
from shared.transport import Subscription, open_session
from shared.vlwa.checkpoint import read_manifest
from shared.vlwa.config import PolicyConfig, from_dict

EDGE, WORKER = "edge-0", "sim-0"
TOKEN = "inner-loop-benchmark-token"
KEY = "inner-loop-benchmark-key"
EVAL_SEED0 = 1_000_000


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate k / n."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass(frozen=True)
class EvalPoint:
    episodes: int
    """training episodes done when this evaluation ran"""
    policy: str
    successes: int
    n: int
    mean_score: float
    adapter_version: int | None

    @property
    def rate(self) -> float:
        return self.successes / self.n if self.n else 0.0


class Evaluator:
    """Episodes without an operator, in this process: POST /act (mode eval), execute K steps, repeat."""

    def __init__(self, url: str, task: str, split: str, *, chunk_steps: int, gate: list[str], image_size: int) -> None:
        self.env = make_env("arm7", task, split, image_size=image_size)
        self.client = InferenceClient(url, timeout_s=60.0, retry_for_s=120.0)
        self.chunk_steps = chunk_steps
        self.gate = set(gate)

    def run(self, seeds: list[int], adapter: str | None, episodes_done: int, label: str) -> EvalPoint:
        successes, scores, version = 0, [], None
        emb = self.env.embodiment
        for seed in tqdm(seeds, desc=f"eval {label} @ {episodes_done}", leave=False):
            obs, info = self.env.reset(options={"variation_seed": seed})
            decision = 0
            while True:
                resp = self.client.act(
                    embodiment=emb.name, instruction=obs["instruction"], state=obs["state"],
                    views={v: obs[v] for v in emb.views}, mode="eval", residual_adapter=adapter,
                    seed=(seed * 1000 + decision) % (2**31 - 1), client_id="inner-loop-eval",
                )  # fmt: skip
                version = resp.residual_version if resp.residual_version is not None else version
                gated = "*" in self.gate or current_phase(self.env) in self.gate
                chunk = resp.canonical if gated or resp.base_canonical is None else resp.base_canonical
                results = execute_chunk(self.env, chunk, steps=self.chunk_steps)
                obs, info = results[-1].obs, results[-1].info
                decision += 1
                if results[-1].terminated or results[-1].truncated:
                    break
            successes += bool(info["success"])
            scores.append(float(info["task_score"]))
        return EvalPoint(episodes_done, label, successes, len(seeds), float(np.mean(scores)), version)

    def close(self) -> None:
        self.client.close()
        self.env.close()


class Summaries:
    """Episode summaries the worker sends to the edge (this process listens too)."""

    def __init__(self, settings: ZenohSettings) -> None:
        self._session = open_session(settings)
        self._lock = threading.Lock()
        self.items: list[EpisodeSummary] = []
        self._sub = Subscription(self._session, keys.episodes_of_edge(EDGE), EpisodeSummary, self._on)

    def _on(self, s: EpisodeSummary, key: str) -> None:
        with self._lock:
            self.items.append(s)

    def count(self) -> int:
        with self._lock:
            return sum(s.complete for s in self.items)

    def close(self) -> None:
        self._sub.close()
        self._session.close()


def wait(cond: Any, timeout_s: float, what: str, *procs: ServiceProcess) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        for p in procs:
            if not p.alive():
                raise RuntimeError(f"{p.module} exited while waiting for {what}:\n{p.log_tail()}")
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what} not met after {timeout_s}s")
        time.sleep(0.1)


def progress(bar: tqdm, summaries: Summaries) -> int:
    done = summaries.count()
    bar.update(done - bar.n)
    return done


def served_config(checkpoint: Path | None) -> PolicyConfig:
    """The served policy's config (random init: the default), for the residual's shapes and the image size."""
    if checkpoint is None:
        return PolicyConfig()
    return from_dict(PolicyConfig, read_manifest(checkpoint, "policy")["config"])


def ok(url: str) -> bool:
    try:
        return httpx.get(url, timeout=2.0).status_code == 200
    except httpx.HTTPError:
        return False


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", type=Path, help="trained VLWA policy directory (the frozen base policy)")
    src.add_argument("--random-init", action="store_true", help="an untrained VLWA (smoke runs only)")
    p.add_argument("--task", default="cube_in_bin", help="a PnP task")
    p.add_argument("--split", default="stg", help="split of training and evaluation episodes (positions beyond)")
    p.add_argument("--episodes", type=int, default=150, help="training episode budget (with the operator)")
    p.add_argument("--eval-episodes", type=int, default=30, help="episodes per evaluation (no operator)")
    p.add_argument("--eval-at", type=int, nargs="*", default=[50, 100], help="extra evaluations after N episodes")
    p.add_argument("--envs", type=int, default=2, help="environments of the rollout worker")
    p.add_argument("--chunk-steps", type=int, default=8, help="K: executed steps per chunk")
    p.add_argument("--demos", type=int, default=20, help="post-training demonstrations (seen split) for the prior")
    p.add_argument("--gate", nargs="+", default=["approach", "grasp", "place"], help="phases the residual acts in")
    p.add_argument("--bound", type=float, default=0.05, help="residual bound (m / gripper fraction)")
    p.add_argument("--explore-std", type=float, default=0.3, help="explore-mode residual noise (fraction of bound)")
    p.add_argument("--utd", type=float, default=2.0, help="gradient updates per rollout transition")
    p.add_argument("--stall-decisions", type=int, default=6, help="the simulated operator takes over after")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("runs/inner_loop"))
    return p.parse_args()


def main() -> None:
    args = parse_args()
    out = args.out.resolve()
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    t_start = time.monotonic()
    config = served_config(args.checkpoint)
    image_size = config.vlm.vision.image_size
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; output in {out}")
    demos = out / "demos"
    if not any(demos.glob("*.mcap")):
        subprocess.run(
            [sys.executable, "-m", "services.sim_env.generate", "--source", "arm7", "--task", args.task, "--split",
             "seen", "--episodes", str(args.demos), "--out", str(demos), "--seed", str(args.seed + 7),
             "--image-size", str(image_size)],
            check=True, stdout=subprocess.DEVNULL,
        )  # fmt: skip
    redis_server = RedisServer(out / "redis", port=free_port()).start()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = start_router(endpoint, logs)
    common = {"TANDEM_ZENOH_CONNECT": json.dumps([endpoint]), "TANDEM_MANIFEST_KEY": KEY, "OMP_NUM_THREADS": "1"}
    inf_port, edge_port = free_port(), free_port()
    inf_url, edge_url = f"http://127.0.0.1:{inf_port}", f"http://127.0.0.1:{edge_port}"
    ckpt = [] if args.random_init else ["--checkpoint", str(args.checkpoint.resolve())]
    inference = ServiceProcess(
        "services.inference", ["--port", str(inf_port), "--startup-wait-s", "0", "--weights-resync-s", "null", *ckpt],
        env=common, log_path=logs / "inference.log",
    ).start()  # fmt: skip
    procs = [inference]
    summaries: Summaries | None = None
    evaluator: Evaluator | None = None
    try:
        wait(lambda: ok(f"{inf_url}/readyz"), 300, "inference ready", inference)
        rollouts = out / "rollouts"
        edge_env = {
            **common,
            "TANDEM_REDIS_URL": redis_server.url,
            "TANDEM_OPERATOR_TOKEN": TOKEN,
            "TANDEM_EDGE_NODE_ID": EDGE,
            "TANDEM_EDGE_PORT": str(edge_port),
            "TANDEM_EDGE_DATA_DIR": str(out / "edge"),
            "TANDEM_EDGE_INFERENCE_URL": inf_url,
            "TANDEM_EDGE_RECORDINGS_DIR": str(rollouts),
            "TANDEM_EDGE_DEMOS_DIR": str(demos),
            "TANDEM_EDGE_DEMO_STRIDE": str(args.chunk_steps),
            "TANDEM_EDGE_GATE_PHASES": json.dumps(args.gate),
            "TANDEM_EDGE_RESIDUAL": json.dumps(
                {
                    "bound": args.bound,
                    "explore_std": args.explore_std,
                    "horizon": config.expert.horizon,
                    "embedding_dim": config.vlm.dim,
                }
            ),
            "TANDEM_EDGE_TD3": json.dumps({"utd_ratio": args.utd}),
            "TANDEM_EDGE_PUBLISH_EVERY": "50",
            "TANDEM_EDGE_SEED": str(args.seed),
        }
        edge = ServiceProcess("services.edge_actor", env=edge_env, log_path=logs / "edge.log").start()
        procs.append(edge)
        wait(lambda: ok(f"{edge_url}/readyz"), 300, "edge ready", edge)
        wait(lambda: httpx.get(f"{edge_url}/status").json()["demos_loaded"], 900, "demonstrations labelled", edge)
        evaluator = Evaluator(
            inf_url, args.task, args.split, chunk_steps=args.chunk_steps, gate=args.gate, image_size=image_size
        )
        seeds = [EVAL_SEED0 + i for i in range(args.eval_episodes)]
        points = [evaluator.run(seeds, None, 0, "base")]
        print(f"base policy: {points[0].successes}/{points[0].n} successes")

        summaries = Summaries(ZenohSettings(mode="client", connect=[endpoint]))
        per_env = -(-args.episodes // args.envs)
        worker = ServiceProcess(
            "services.sim_env",
            [
                "--node-id", WORKER, "--edge-id", EDGE, "--inference-url", inf_url, "--data-dir", str(rollouts),
                "--num-envs", str(args.envs), "--episodes", str(per_env), "--tasks", json.dumps([args.task]),
                "--split", args.split, "--chunk-steps", str(args.chunk_steps), "--seed", str(args.seed + 1),
                "--image-size", str(image_size),
                "--operator.enabled", "true", "--operator.api-url", edge_url,
                "--operator.stall-decisions", str(args.stall_decisions),
            ],
            env={**common, "TANDEM_OPERATOR_TOKEN": TOKEN}, log_path=logs / "worker.log",
        ).start()  # fmt: skip
        procs.append(worker)
        auth = {"authorization": f"Bearer {TOKEN}"}
        bar = tqdm(total=per_env * args.envs, desc="training episodes")
        for at in sorted({*(a for a in args.eval_at if 0 < a < per_env * args.envs), per_env * args.envs}):
            wait(lambda at=at: progress(bar, summaries) >= at, 7200, f"{at} training episodes", edge, inference)
            final = at == per_env * args.envs
            if not final:
                httpx.post(
                    f"{edge_url}/operator/pause", json={"operator": "benchmark"}, headers=auth
                ).raise_for_status()
            points.append(evaluator.run(seeds, EDGE, summaries.count(), "residual"))
            print(f"after {points[-1].episodes} episodes: {points[-1].successes}/{points[-1].n} successes "
                  f"(adapter v{points[-1].adapter_version})")  # fmt: skip
            if not final:
                httpx.post(
                    f"{edge_url}/operator/resume", json={"operator": "benchmark"}, headers=auth
                ).raise_for_status()
        bar.close()
        status = httpx.get(f"{edge_url}/status").json()
        report(args, out, points, summaries.items, status=status, seconds=time.monotonic() - t_start)
    finally:
        if summaries is not None:
            summaries.close()
        if evaluator is not None:
            evaluator.close()
        for p in reversed(procs):
            p.stop()
        router.stop()
        redis_server.stop()


def report(
    args: argparse.Namespace,
    out: Path,
    points: list[EvalPoint],
    episodes: list[EpisodeSummary],
    *,
    status: dict[str, Any],
    seconds: float,
) -> None:
    base, final = points[0], points[-1]
    print("\nevaluation (no operator, paired seeds):")
    print(
        f"{'training episodes':>18} {'policy':>9} {'success':>9} {'95% Wilson':>15} {'task score':>10} {'adapter':>7}"
    )
    for p in points:
        lo, hi = wilson(p.successes, p.n)
        print(f"{p.episodes:>18} {p.policy:>9} {p.rate:>9.2f} {f'[{lo:.2f}, {hi:.2f}]':>15} {p.mean_score:>10.1f} "
              f"{p.adapter_version if p.adapter_version is not None else '-':>7}")  # fmt: skip
    complete = [e for e in episodes if e.complete]
    train_success = np.array([e.success for e in complete], float)
    autonomous = np.array([e.success and e.interventions == 0 for e in complete], float)
    interventions = np.array([e.interventions > 0 for e in complete], float)
    delta = final.rate - base.rate
    print(
        f"\ntraining episodes: {len(complete)} complete, success (with operator) {train_success.mean():.2f}, "
        f"without any intervention {autonomous.mean():.2f}, with an intervention {interventions.mean():.2f}"
    )
    print(f"final: base {base.rate:.2f} -> residual {final.rate:.2f} ({delta * 100:+.0f} points; target +20)")
    print(
        f"edge: {status['online_rows']} online rows, {status['prior_rows']} prior rows, {status['updates']} updates "
        f"({status['actor_updates']} actor), adapter v{status['adapter_version']}; {seconds / 60:.1f} min"
    )
    results = {
        "args": {k: str(v) for k, v in vars(args).items()},
        "evaluations": [asdict(p) | {"rate": p.rate, "wilson95": wilson(p.successes, p.n)} for p in points],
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
    base = points[0]
    lo, hi = wilson(base.successes, base.n)
    ax1.axhspan(lo, hi, color="grey", alpha=0.2, label=f"base policy 95% CI (n={base.n})")
    ax1.axhline(base.rate, color="grey")
    res = points[1:]
    if res:
        x = [p.episodes for p in res]
        y = [p.rate for p in res]
        ci = np.array([wilson(p.successes, p.n) for p in res])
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
