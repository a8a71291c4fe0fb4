"""POST /act latency: the in-process policy call (the floor), HTTP at concurrency 1/4/16/64, p99 during swaps.

Starts a Zenoh router, a redis-server, the central learner's weights service and `python -m services.inference`
(random init, default settings), the services as child processes; this process is the load (closed-loop clients of
`shared.wire.inference_client.AsyncInferenceClient`, msgpack, 64x64 raw views, arm7). Then:

1. floor: `VLWAPolicy.act_batch` on one request in this process (same architecture), median of many, and
   at batch 8 and 16 (what batching can gain with this policy on this machine, whatever the server does);
2. HTTP p50/p99 and throughput at 1, 4, 16 and 64 concurrent clients (interleaved rounds, so that a
   drift in the machine's speed hits every level alike), with the mean batch size the service reports
   and its own timing split (decode, queue, model) at concurrency 1, and the CPU the load generator
   itself takes per request (it shares the cores with the service);
3. weight swaps under load: at 16 clients, versions uploaded beforehand are published through the weights
   service's admin API (its publisher announces them, nodes fetch them over Zenoh); every
   request in flight between a publish and the first answer from the new version counts as "during the
   swap" (the fetch over Zenoh, unpacking, loading and the smoke test all fall in that window). The
   window ends at the first answer the load itself gets from the new version: nothing else asks the
   service anything meanwhile (polling `/version` every 20 ms, as this script once did, slowed the
   batches it was measuring). Then 1 and 16 clients again: a swap must leave serving as fast as before.

Targets: p50 overhead over the floor <= 3 ms at concurrency 1 (the floor for this: the service's own
median policy time in the same run, `timing.model_ms`); throughput at 16 clients >= 3x the
single-client throughput; p99 during a swap <= 2x the p99 without (at 16 clients). The machine's load
average is printed first and last: the figures mean little when other work shares the cores.

    .venv/bin/python benchmarks/act_latency.py [--seconds 8] [--rounds 3] [--swaps 3] [--torch-threads N]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import time

import numpy as np
import torch
from act_common import ActWorld, Load, act_request, closed_loop, load_average, policy_blob

from shared.vlwa import PolicyRequest, VLWAPolicy

CONCURRENCY = (1, 4, 16, 64)
SWAP_CLIENTS = 16


def floor_ms(threads: int, batches: tuple[int, ...] = (1, 8, 16), repeats: int = 30) -> dict[int, float]:
    """Median in-process `act_batch` time (decoded views, no HTTP) per batch size, with the service's torch threads.

    Batch 1 is the floor; the larger batches bound what any server can reach with this policy on this machine."""
    torch.set_num_threads(threads)
    policy = VLWAPolicy.random_init(seed=0)
    req = act_request()
    views = {name: np.frombuffer(img.data, np.uint8).reshape(img.shape) for name, img in req.images.items()}
    one = PolicyRequest(views, req.instruction, np.asarray(req.state), req.embodiment)
    out = {}
    for b in batches:
        batch = [one] * b
        for _ in range(3):
            policy.act_batch(batch)
        times = []
        for _ in range(repeats if b == 1 else max(5, repeats // b)):
            t = time.perf_counter()
            policy.act_batch(batch)
            times.append(time.perf_counter() - t)
        out[b] = float(np.median(times) * 1000)
    return out


async def swaps(world: ActWorld, count: int, seconds_between: float) -> tuple[Load, list[tuple[float, float]]]:
    """Closed-loop load at SWAP_CLIENTS while `count` new versions are published; returns the load and the
    (publish, first new answer) windows."""
    versions = [world.upload(policy_blob(seed)) for seed in range(1, count + 1)]  # stored before the load starts
    loop = asyncio.get_running_loop()
    windows: list[tuple[float, float]] = []
    stop = asyncio.Event()
    load = Load()
    load_task = asyncio.ensure_future(
        closed_loop(world.url, act_request(), SWAP_CLIENTS, 0.0, warmup_s=1.0, stop=stop, load=load)
    )
    await asyncio.sleep(1.0 + seconds_between)
    for version in versions:
        seen = len(load.versions)
        t_pub = loop.time()
        await asyncio.to_thread(world.publish, version)
        while version not in load.versions[seen:]:
            await asyncio.sleep(0.005)  # no request to the service: this only reads what the clients got
        first = load.versions.index(version, seen)
        windows.append((t_pub, load.done[first]))
        await asyncio.sleep(seconds_between)
    stop.set()
    return await load_task, windows


def split_by_swaps(load: Load, windows: list[tuple[float, float]]) -> tuple[np.ndarray, np.ndarray]:
    """Latencies of the requests in flight during a swap window, and of all the others (same run)."""
    lat = load.latencies_ms
    sent, done = np.array(load.sent), np.array(load.done)
    hit = np.zeros(len(sent), bool)
    for a, b in windows:
        hit |= (sent <= b) & (done >= a)
    return lat[hit], lat[~hit]


def verdict(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=8.0, help="measured seconds per concurrency level")
    parser.add_argument("--swaps", type=int, default=3, help="weight swaps under load")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds over the concurrency levels")
    parser.add_argument(
        "--torch-threads",
        type=int,
        default=os.cpu_count() or 1,
        help="the service's (and the floor's) torch threads; default one per core, as on an inference host of its "
        "own (the service's own default, 1, suits cores shared with simulators, as under `make up`)",
    )
    args = parser.parse_args()
    print(f"start: {load_average()}; torch threads {args.torch_threads}")
    results: dict[int, Load] = {}
    with ActWorld(env={"TANDEM_INFERENCE_TORCH_THREADS": str(args.torch_threads)}) as world:
        in_process = floor_ms(args.torch_threads)  # right before the HTTP runs, the services idle
        floor = in_process[1]
        # Interleaved rounds (1, 4, 16, 64, 1, 4, ...): on shared cores the machine's speed drifts, and
        # the 16-vs-1 ratio should compare levels measured under the same drift.
        batches = dict.fromkeys(CONCURRENCY, 0.0)
        items = dict.fromkeys(CONCURRENCY, 0.0)
        for _ in range(args.rounds):
            for c in CONCURRENCY:
                before = world.metrics()
                load = asyncio.run(closed_loop(world.url, act_request(), c, args.seconds / args.rounds))
                after = world.metrics()
                batches[c] += after["tandem_inference_batch_size_count"] - before["tandem_inference_batch_size_count"]
                items[c] += after["tandem_inference_batch_size_sum"] - before["tandem_inference_batch_size_sum"]
                results[c] = load if c not in results else results[c].merged(load)
        for c, r in results.items():
            r.mean_batch = items[c] / max(batches[c], 1)
        swap_load, windows = asyncio.run(swaps(world, args.swaps, seconds_between=2.5))
        after = {c: asyncio.run(closed_loop(world.url, act_request(), c, args.seconds / args.rounds)) for c in (1, 16)}
    base = results[1]
    print(f"\nin-process policy call (floor): p50 {floor:.1f} ms")
    for b, ms in in_process.items():
        if b > 1:
            gain = (b / ms) / (1 / floor)
            print(f"  in-process batch of {b}: {ms:.1f} ms = {b / ms * 1000:.0f} chunks/s, {gain:.2f}x batch 1")
    header = ("clients", "p50 ms", "p99 ms", "req/s", "batch", "errors", "client CPU ms/req")
    print(" ".join(f"{h:>{w}}" for h, w in zip(header, (8, 8, 8, 8, 6, 7, 18), strict=True)))
    for c, r in results.items():
        client_ms = r.client_cpu_s / max(len(r.done), 1) * 1000
        print(
            f"{c:>8} {r.pct(50):>8.1f} {r.pct(99):>8.1f} {r.throughput:>8.1f} {r.mean_batch:>6.1f} {len(r.errors):>7}"
            f" {client_ms:>18.2f}"
        )
    dec, queue, model, total = np.median(np.array(base.server_ms), axis=0)
    print(
        f"server timing at 1 client (median): decode {dec:.2f} ms, queue {queue:.2f} ms, model {model:.1f} ms, "
        f"handler total {total:.1f} ms"
    )

    swap_lat, calm_lat = split_by_swaps(swap_load, windows)
    p99_swap, p99_calm = (float(np.percentile(x, 99)) if len(x) else float("nan") for x in (swap_lat, calm_lat))
    window_s = [b - a for a, b in windows]
    print(
        f"swaps at {SWAP_CLIENTS} clients: {len(windows)} swaps, publish-to-served {np.mean(window_s):.2f} s mean; "
        f"p99 of the {len(swap_lat)} requests during them {p99_swap:.1f} ms, of the {len(calm_lat)} others in the "
        f"same run {p99_calm:.1f} ms (the {SWAP_CLIENTS}-client run above: {results[SWAP_CLIENTS].pct(99):.1f} ms); "
        f"errors {len(swap_load.errors)}, versions seen {sorted(set(swap_load.versions))}"
    )
    print(
        f"after the swaps: 1 client p50 {after[1].pct(50):.1f} ms ({base.pct(50):.1f} before), "
        f"16 clients {after[16].throughput:.1f} req/s ({results[16].throughput:.1f} before)"
    )
    # The floor the overhead is measured against is the policy call inside the service during the same run
    # (`timing.model_ms`): the standalone floor above ran in another process at another moment, and on
    # shared cores that difference alone was larger than the target (both are printed).
    overhead = base.pct(50) - model
    ratio = results[16].throughput / base.throughput
    swap_ratio = p99_swap / p99_calm
    print("\ntargets:")
    print(
        f"  p50 overhead at 1 client: {overhead:.1f} ms over the service's own policy call "
        f"({base.pct(50) - floor:.1f} ms over the standalone floor) (target <= 3 ms): {verdict(overhead <= 3)}"
    )
    print(f"  throughput 16 vs 1 client: {ratio:.2f}x (target >= 3x): {verdict(ratio >= 3)}")
    print(f"  p99 during swap / without, same run: {swap_ratio:.2f}x (target <= 2x): {verdict(swap_ratio <= 2)}")
    errors = sum(len(r.errors) for r in [*results.values(), *after.values(), swap_load])
    print(f"  errors: {errors}")
    print(f"end: {load_average()}")


if __name__ == "__main__":
    main()
