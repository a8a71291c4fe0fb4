"""Real-time chunking over the network: success, waiting and boundary smoothness under injected wire delay.

Starts a Zenoh router and `python -m services.inference` serving `--checkpoint` (a child process), with a
`shared.testing.wire_delay.WireDelay` proxy in front of it that holds every response for the injected delay.
For each delay (default 0, 50, 100, 200, 300 ms) and execution (sync, naive async, RTC) it runs the same
`--seeds` variation seeds of one seen task through `shared.evaluation.realtime.run_realtime_trial`: a robot at
the env's control rate (10 Hz), whose clock is simulated but whose every request really crosses the wire;
each request's measured latency becomes the control steps it was in flight.

Per cell: success (with a 95% Wilson interval), the time the robot stood still waiting for chunks per episode
and per chunk boundary (the first chunk of an episode excluded: nothing can run before it), the steps in
flight, and the boundary discontinuity: the jump in commanded end-effector position (mm) and in commanded
velocity (mm/s) where two chunks meet, median and p95 over all boundaries. Writes a markdown table, a JSON
file and a PNG.

Targets (issue 38): RTC waits 0 at every delay below the chunk's remaining execution time (sync waits the
whole delay at each boundary); RTC's success at 200 ms is within 5 points of sync at 0 ms; RTC's boundary
discontinuity is below naive async's at every delay (median and p95).

    .venv/bin/python benchmarks/rtc.py --checkpoint runs/fit/stage3/policy [--seeds 50] [--task cube_in_bin]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import queue
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from deploy.zenoh_router import open_router
from shared.core.realtime import EXECUTIONS
from shared.evaluation.realtime import RealTimeConfig, RealTimeTrial, run_realtime_trial
from shared.evaluation.remote import eval_seeds
from shared.evaluation.scoring import wilson
from shared.runtime.ports import free_port
from shared.sim import make_env
from shared.testing.stack import start_inference
from shared.testing.wire_delay import WireDelay
from shared.wire.inference_client import InferenceClient


@contextmanager
def served(checkpoint: Path, torch_threads: int) -> Iterator[int]:
    """The inference service on `checkpoint`, as a child process; yields its port."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    port = free_port()
    router = open_router([endpoint])
    with tempfile.TemporaryDirectory(prefix="rtc-bench-") as tmp:
        env = {
            "TANDEM_INFERENCE_CHECKPOINT": str(checkpoint.resolve()),
            "TANDEM_INFERENCE_TORCH_THREADS": str(torch_threads),
            "TANDEM_INFERENCE_LOG_LEVEL": "WARNING",
        }
        service = start_inference(endpoint, port, Path(tmp), timeout_s=180, env=env)
        try:
            yield port
        finally:
            service.stop()
            router.close()


def run_cell(
    url: str, task: str, split: str, seeds: list[int], config: RealTimeConfig, *, workers: int, bar: tqdm
) -> list[RealTimeTrial]:
    """The seeds' trials, `workers` episodes side by side; each thread makes, uses and closes its own env (an
    env's GL context belongs to the thread that made it) and its own client."""
    todo = queue.SimpleQueue[tuple[int, int]]()
    for item in enumerate(seeds):
        todo.put(item)
    trials: dict[int, RealTimeTrial] = {}
    errors: list[BaseException] = []

    def work() -> None:
        env = make_env("arm7", task, split)
        client = InferenceClient(url, timeout_s=60.0, retry_for_s=60.0)
        try:
            while not errors:
                try:
                    i, seed = todo.get_nowait()
                except queue.Empty:
                    return
                trials[i] = run_realtime_trial(env, client, seed, config)
                bar.update()
        except BaseException as exc:
            errors.append(exc)
        finally:
            client.close()
            env.close()

    threads = [threading.Thread(target=work, name=f"robot-{k}") for k in range(workers)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if errors:
        raise errors[0]
    return [trials[i] for i in range(len(seeds))]


def summarise(trials: list[RealTimeTrial], delay_ms: float) -> dict[str, Any]:
    k, n = sum(t.result.success for t in trials), len(trials)
    low, high = wilson(k, n)
    jumps = np.concatenate([t.jumps for t in trials]) if trials else np.zeros((0, 2))
    boundaries = sum(len(t.in_flight) for t in trials)
    latencies = np.concatenate([t.latencies_s for t in trials]) * 1000
    sent = [d for t in trials for d in t.sent_delays]
    flight = [f for t in trials for f in t.in_flight]
    return {
        "delay_ms": delay_ms, "n": n, "successes": k, "success": k / n, "ci95": [low, high],
        "wait_s_per_episode": float(np.mean([t.wait_s for t in trials])),
        "wait_ms_per_boundary": float(sum(t.wait_s for t in trials) / max(boundaries, 1) * 1000),
        "boundaries": boundaries,
        "latency_ms_p50": float(np.percentile(latencies, 50)), "latency_ms_p95": float(np.percentile(latencies, 95)),
        "steps_in_flight_mean": float(np.mean(flight)) if flight else 0.0,
        "sent_delay_mean": float(np.mean(sent)) if sent else None,
        "jump_mm_p50": float(np.percentile(jumps[:, 0], 50) * 1000),
        "jump_mm_p95": float(np.percentile(jumps[:, 0], 95) * 1000),
        "vjump_mm_s_p50": float(np.percentile(jumps[:, 1], 50) * 1000),
        "vjump_mm_s_p95": float(np.percentile(jumps[:, 1], 95) * 1000),
        "steps_mean": float(np.mean([t.result.steps for t in trials])),
    }  # fmt: skip


def verdicts(cells: dict[str, dict[str, dict[str, Any]]], remaining_s: float) -> list[str]:
    """The issue's targets, each judged where the cells it compares were run."""
    out = []
    empty: dict[str, dict[str, Any]] = {}
    rtc, naive, sync = cells.get("rtc", empty), cells.get("async", empty), cells.get("sync", empty)
    if rtc:
        waits = {d: rtc[d]["wait_ms_per_boundary"] for d in rtc if float(d) / 1000 < remaining_s}
        out.append(
            f"RTC waits 0 at every delay below the chunk's remaining execution ({remaining_s * 1000:.0f} ms): "
            f"{'yes' if all(w == 0 for w in waits.values()) else 'NO'} (ms per boundary: {waits})"
        )
    if "0" in sync and "200" in rtc:
        gap = (rtc["200"]["success"] - sync["0"]["success"]) * 100
        beside = f"; naive async at 200 ms: {naive['200']['success'] * 100:.1f}" if "200" in naive else ""
        out.append(
            f"RTC at 200 ms vs sync at 0 ms: {rtc['200']['success'] * 100:.1f} vs {sync['0']['success'] * 100:.1f} "
            f"({gap:+.1f} points; target within 5): {'yes' if abs(gap) <= 5 or gap > 0 else 'NO'}{beside}"
        )
    shared = [d for d in rtc if d in naive]
    if shared:
        quantiles = ("jump_mm_p50", "jump_mm_p95", "vjump_mm_s_p50", "vjump_mm_s_p95")
        smoother = all(rtc[d][q] < naive[d][q] for d in shared for q in quantiles)
        out.append(
            f"RTC's boundary jumps below naive async's at every delay (median and p95): {'yes' if smoother else 'NO'}"
        )
    trained, own_sync = cells.get("rtc (training-time)"), cells.get("sync (training-time)")
    if trained and own_sync and "0" in own_sync:
        for d in (d for d in ("200", "300") if d in trained and d in rtc):
            out.append(
                f"at {d} ms, training-time RTC {trained[d]['success'] * 100:.1f} (its own sync at 0 ms: "
                f"{own_sync['0']['success'] * 100:.1f}) against inference-time RTC {rtc[d]['success'] * 100:.1f}; "
                f"position jump p95 {trained[d]['jump_mm_p95']:.1f} against {rtc[d]['jump_mm_p95']:.1f} mm, "
                f"latency p50 {trained[d]['latency_ms_p50']:.0f} against {rtc[d]['latency_ms_p50']:.0f} ms"
            )
    return out


def plot(cells: dict[str, dict[str, dict[str, Any]]], out: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(17, 3.8))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, (execution, by_delay) in enumerate(cells.items()):
        c = colours[k % len(colours)]
        delays = [float(d) for d in by_delay]
        rows = list(by_delay.values())
        axes[0].errorbar(
            delays, [r["success"] * 100 for r in rows],
            yerr=np.array([[(r["success"] - r["ci95"][0]) * 100, (r["ci95"][1] - r["success"]) * 100] for r in rows]).T,
            marker="o", capsize=3, color=c, label=execution,
        )  # fmt: skip
        axes[1].plot(delays, [r["wait_ms_per_boundary"] for r in rows], marker="o", color=c, label=execution)
        for ax, key in ((axes[2], "jump_mm"), (axes[3], "vjump_mm_s")):
            ax.plot(delays, [r[f"{key}_p95"] for r in rows], marker="o", color=c, label=f"{execution} p95")
            ax.plot(delays, [r[f"{key}_p50"] for r in rows], marker=".", ls="--", color=c, label=f"{execution} p50")
    labels = ("success (%)", "waiting per boundary (ms)", "position jump at boundaries (mm)", "velocity jump (mm/s)")
    for ax, label in zip(axes, labels, strict=True):
        ax.set_xlabel("injected delay (ms)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend()
    axes[2].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)


def table(cells: dict[str, dict[str, dict[str, Any]]]) -> list[str]:
    lines = [
        "| execution | delay (ms) | success | 95% CI | wait / episode (s) | wait / boundary (ms) "
        "| latency p50 / p95 (ms) | steps in flight | position jump p50 / p95 (mm) | velocity jump p50 / p95 (mm/s) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for execution, by_delay in cells.items():
        for d, r in by_delay.items():
            lines.append(
                f"| {execution} | {d} | {r['successes']}/{r['n']} ({r['success'] * 100:.0f}%) "
                f"| {r['ci95'][0] * 100:.0f}-{r['ci95'][1] * 100:.0f} | {r['wait_s_per_episode']:.2f} "
                f"| {r['wait_ms_per_boundary']:.1f} | {r['latency_ms_p50']:.0f} / {r['latency_ms_p95']:.0f} "
                f"| {r['steps_in_flight_mean']:.2f} | {r['jump_mm_p50']:.1f} / {r['jump_mm_p95']:.1f} "
                f"| {r['vjump_mm_s_p50']:.0f} / {r['vjump_mm_s_p95']:.0f} |"
            )
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, required=True, help="policy directory (e.g. runs/fit/stage3/policy)")
    ap.add_argument("--task", default="cube_in_bin")
    ap.add_argument("--split", default="seen")
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--delays", type=float, nargs="+", default=[0, 50, 100, 200, 300], help="injected, ms")
    ap.add_argument("--executions", nargs="+", default=list(EXECUTIONS), choices=EXECUTIONS)
    ap.add_argument("--execute-steps", type=int, default=8, help="actions of each chunk before the next takes over")
    ap.add_argument("--workers", type=int, default=4, help="episodes run side by side (threads)")
    ap.add_argument("--torch-threads", type=int, default=1)
    ap.add_argument(
        "--trained-rtc", type=Path, default=None,
        help="also a policy trained with training-time RTC (stage3.train_prefix): its sync and RTC rows",
    )  # fmt: skip
    ap.add_argument("--out", type=Path, default=Path("docs/results/rtc.md"))
    args = ap.parse_args()

    seeds = eval_seeds(args.seeds)
    grids = [(args.checkpoint, "", tuple(args.executions))]
    if args.trained_rtc is not None:
        grids.append((args.trained_rtc, " (training-time)", ("sync", "rtc")))
    cells: dict[str, dict[str, dict[str, Any]]] = {}
    load_before = os.getloadavg()
    t0 = time.perf_counter()
    total = sum(len(executions) for _, _, executions in grids) * len(args.delays) * len(seeds)
    bar = tqdm(total=total, desc="episodes", unit="ep")
    horizons: set[int] = set()
    try:
        for checkpoint, label, executions in grids:
            with served(checkpoint, args.torch_threads) as port, WireDelay(port) as wire:
                for delay in args.delays:
                    wire.delay_s = delay / 1000
                    for execution in executions:
                        config = RealTimeConfig(execution, execute_steps=args.execute_steps)
                        trials = run_cell(wire.url, args.task, args.split, seeds, config, workers=args.workers, bar=bar)
                        horizons.update(t.horizon for t in trials)
                        cell = summarise(trials, delay)
                        cells.setdefault(execution + label, {})[f"{delay:g}"] = cell
                        bar.set_postfix_str(f"{execution}{label}@{delay:g}ms {cell['success'] * 100:.0f}%")
    finally:
        bar.close()
    elapsed = time.perf_counter() - t0
    env = make_env("arm7", args.task, args.split)
    dt = env.control_dt
    env.close()
    (horizon,) = horizons
    # What is left of a chunk when the next request leaves: at least horizon - execute_steps steps.
    remaining_s = (horizon - args.execute_steps) * dt
    lines = [
        "# Real-time chunking over the network",
        "",
        f"Command: `.venv/bin/python benchmarks/rtc.py --checkpoint {args.checkpoint} --seeds {args.seeds} "
        f"--task {args.task} --execute-steps {args.execute_steps} --workers {args.workers}"
        + (f" --trained-rtc {args.trained_rtc}`" if args.trained_rtc else "`"),
        "",
        f"Task {args.task} on split {args.split}, {args.seeds} variation seeds per cell (the same seeds in every "
        f"cell), control at {1 / dt:.0f} Hz, horizon {horizon}, {args.execute_steps} actions per chunk; the delay is "
        f"added to every response on the wire. Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} "
        f"cores, load average {load_before[0]:.2f} at the start; {elapsed / 60:.1f} minutes.",
        "",
        *table(cells),
        "",
        "Wait: time the robot stood still for a chunk (the episode's first excluded), per episode and per chunk "
        "boundary. Steps in flight: control steps a request was out (latency / 100 ms, rounded up). Jumps: at each "
        "boundary, the step in commanded end-effector position from the old chunk's last executed target to the new "
        "chunk's first, and the change in commanded velocity there. Sync's rows do not depend on the delay except "
        "its waits: its robot stands still and then runs the same chunks.",
        "",
        "Against the issue's targets:",
        "",
        *[f"- {v}" for v in verdicts(cells, remaining_s)],
        "",
        f"![rtc]({args.out.with_suffix('.png').name})",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    record = {"args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}, "cells": cells}
    args.out.with_suffix(".json").write_text(json.dumps(record, indent=1))
    plot(cells, args.out.with_suffix(".png"), f"{args.task} ({args.split}), {args.seeds} seeds per point")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
