"""POST /act under sustained load: 64 concurrent clients for 60 s against `python -m services.inference`.

Same setup as act_latency.py (router, redis-server + publisher, the service as a child process, this
process as closed-loop clients of `AsyncInferenceClient`, msgpack, arm7 with 64x64 raw views). Prints
errors (target: zero), p50, p99, max, throughput and the mean batch size, and the load average before
and after (the figures mean little when other work shares the cores).

    .venv/bin/python benchmarks/act_load.py [--clients 64] [--seconds 60]
"""

from __future__ import annotations

import argparse
import asyncio
from collections import Counter

import numpy as np
from act_common import ActWorld, act_request, closed_loop, load_average


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--clients", type=int, default=64)
    parser.add_argument("--seconds", type=float, default=60.0)
    args = parser.parse_args()
    print(f"start: {load_average()}")
    with ActWorld() as world:
        before = world.metrics()
        load = asyncio.run(closed_loop(world.url, act_request(), args.clients, args.seconds, warmup_s=2.0))
        after = world.metrics()
    batches = after["tandem_inference_batch_size_count"] - before["tandem_inference_batch_size_count"]
    items = after["tandem_inference_batch_size_sum"] - before["tandem_inference_batch_size_sum"]
    lat = load.latencies_ms
    print(f"\n{args.clients} clients for {load.seconds:.1f} s: {len(lat)} answered, {len(load.errors)} errors")
    if len(lat):
        p50, p99 = np.percentile(lat, [50, 99])
        print(f"latency p50 {p50:.1f} ms, p99 {p99:.1f} ms, max {lat.max():.1f} ms")
        print(f"throughput {load.throughput:.1f} req/s, mean batch {items / max(batches, 1):.1f}")
    for message, n in Counter(load.errors).most_common(5):
        print(f"  {n} x {message}")
    print(f"target: zero errors: {'PASS' if not load.errors and len(lat) else 'FAIL'}")
    print(f"end: {load_average()}")


if __name__ == "__main__":
    main()
