"""Weight sync on loopback: publish VLWA-sized blobs to three node processes and time it.

    python benchmarks/weight_sync.py [--sizes-mb 1 20 100] [--repeats 3] [--nodes 3]

A Zenoh router and a redis-server run as their own processes; the publisher (`WeightPublisher`) runs here;
each node is `python -m shared.testing.weight_node` with its own Zenoh session, doing what a node does with
a new version: fetch the blob in chunks, check its size, sha256 and signatures, unpack the bundle and load
the safetensors into numpy arrays. For each size the script prints the time from `publish()` (manifest and
pointer to Redis, then the announcement) until the last node has loaded it, the payload bytes served, and
the floors measured in the same run: copying the blob once per node in memory, and one sha256 pass (each
node must hash what it received). Storing the blob (write, fsync, rename) happens before `publish()` and is
timed separately. Target: <= 0.5 s for 20 MB to three nodes.

Whether frequent syncs destabilise the edge's success (the paper's question) is an experiment, not a
benchmark: `experiments/sync_stability.py`.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from tqdm import tqdm

from shared.runtime.ports import free_port, wait_for_port
from shared.runtime.processes import ServiceProcess
from shared.runtime.redis_server import RedisServer
from shared.testing.weight_node import fake_checkpoint, read_events
from shared.weights.artifacts import ArtifactStore
from shared.weights.publisher import WeightPublisher
from shared.weights.registry import WeightRegistry
from shared.wire import redis_client
from shared.wire.settings import RedisSettings, ZenohSettings
from shared.wire.transport import open_session

KEY = b"benchmark-manifest-key"
MB = 1 << 20


def _wait_loaded(events: list[Path], version: int, nodes: list[ServiceProcess], timeout_s: float) -> list[float]:
    """Wall times at which every node had loaded `version` (fails fast if a node dies or refuses)."""
    deadline = time.monotonic() + timeout_s
    while True:
        done = []
        for path, proc in zip(events, nodes, strict=True):
            evs = read_events(path)
            failures = [e for e in evs if e["event"] == "failure"]
            if failures:
                raise RuntimeError(f"{path.name}: {failures[-1]}")
            if not proc.alive():
                raise RuntimeError(f"node died:\n{proc.log_tail()}")
            done += [e["t_loaded"] for e in evs if e["event"] == "loaded" and e["version"] == version]
        if len(done) == len(nodes):
            return done
        if time.monotonic() > deadline:
            raise TimeoutError(f"v{version}: {len(done)}/{len(nodes)} nodes loaded after {timeout_s}s")
        time.sleep(0.001)


def _floor_s(fn: Callable[[], object], repeats: int = 5) -> float:
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes-mb", type=int, nargs="+", default=[1, 20, 100])
    parser.add_argument("--repeats", type=int, default=3, help="publishes per size (median and max reported)")
    parser.add_argument("--nodes", type=int, default=3)
    parser.add_argument("--chunk-kib", type=int, default=1024, help="chunk size served by the queryable")
    parser.add_argument("--window", type=int, default=8, help="chunk requests in flight per node")
    args = parser.parse_args(argv)
    transfer(args)


def transfer(args: argparse.Namespace) -> None:
    """Publish-to-all-loaded latency and bytes served, per model size, next to the floors."""
    with tempfile.TemporaryDirectory(prefix="tandem-weight-sync-") as tmp_str:
        tmp = Path(tmp_str)
        port = free_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        router = ServiceProcess("deploy.zenoh_router", ["--listen", endpoint], log_path=tmp / "router.log").start()
        redis = RedisServer(tmp / "redis").start()
        nodes: list[ServiceProcess] = []
        session = None
        try:
            wait_for_port(port)
            session = open_session(ZenohSettings(mode="client", connect=[endpoint]))
            registry = WeightRegistry(redis_client.connect(RedisSettings(url=redis.url)), KEY)
            publisher = WeightPublisher(
                session, registry, ArtifactStore(tmp / "artifacts"), KEY, chunk_size=args.chunk_kib * 1024
            )
            publisher.start()
            events = [tmp / f"node-{i}.jsonl" for i in range(args.nodes)]
            for i, path in enumerate(events):
                nodes.append(
                    ServiceProcess(
                        "shared.testing.weight_node",
                        ["--connect", endpoint, "--events", str(path), "--window", str(args.window)],
                        env={"TANDEM_MANIFEST_KEY": KEY.decode()},
                        log_path=tmp / f"node-{i}.log",
                    ).start()
                )
            for path, proc in zip(events, nodes, strict=True):
                proc.wait_until(lambda p=path: any(e["event"] == "ready" for e in read_events(p)), what="ready")

            rows = []
            runs = [(size, r) for size in args.sizes_mb for r in range(args.repeats)]
            latencies: dict[int, list[float]] = {s: [] for s in args.sizes_mb}
            stores: dict[int, list[float]] = {s: [] for s in args.sizes_mb}
            served: dict[int, list[int]] = {s: [] for s in args.sizes_mb}
            blob_sizes: dict[int, int] = {}
            for size, r in tqdm(runs, desc="publishing", unit="publish"):
                blob = fake_checkpoint(size * MB, seed=1000 * size + r)
                blob_sizes[size] = len(blob)
                t = time.perf_counter()
                candidate = publisher.add_candidate(blob)
                stores[size].append(time.perf_counter() - t)
                served_before = publisher.served_bytes
                t0 = time.time()
                publisher.publish(candidate.version)
                loaded = _wait_loaded(events, candidate.version, nodes, timeout_s=120)
                latencies[size].append(max(loaded) - t0)
                served[size].append(publisher.served_bytes - served_before)
            for size in args.sizes_mb:
                blob = os.urandom(blob_sizes[size])
                copy_s = _floor_s(lambda b=blob: [bytearray(b) for _ in range(args.nodes)])
                sha_s = _floor_s(lambda b=blob: hashlib.sha256(b).digest())
                lat = latencies[size]
                rows.append(
                    (size, blob_sizes[size], statistics.median(lat), max(lat), statistics.median(served[size]),
                     copy_s, sha_s, statistics.median(stores[size]))
                )  # fmt: skip
        finally:
            for proc in nodes:
                proc.stop()
            if session is not None:
                session.close()
            redis.stop()
            router.stop()

    print(
        f"\nweight sync to {args.nodes} node processes on loopback (chunk {args.chunk_kib} KiB, window "
        f"{args.window}, {args.repeats} publishes per size, {os.cpu_count()} CPUs, python {sys.version.split()[0]})"
    )
    header = (
        f"{'model':>7} {'blob bytes':>12} {'publish->all loaded':>20} {'max':>8} {'bytes served':>13} "
        f"{'memcpy x' + str(args.nodes):>10} {'sha256 x1':>10} {'store (fsync)':>14}"
    )
    print(header)
    for size, nbytes, med, worst, moved, copy_s, sha_s, store_s in rows:
        print(
            f"{size:>5}MB {nbytes:>12,} {med * 1000:>18.1f}ms {worst * 1000:>6.1f}ms {int(moved):>13,} "
            f"{copy_s * 1000:>8.1f}ms {sha_s * 1000:>8.1f}ms {store_s * 1000:>12.1f}ms"
        )
    for size, _, med, worst, *_ in rows:
        if size == 20:
            verdict = "met" if worst <= 0.5 else "NOT met"
            print(f"target <= 0.5 s for 20 MB to {args.nodes} nodes: {verdict} (median {med:.3f} s, max {worst:.3f} s)")


if __name__ == "__main__":
    main()
