"""How fast a rollout worker recovers from inference and Zenoh router restarts, and its steady throughput.

Starts `python -m deploy.zenoh_router`, `python -m services.inference` (random init) and
`python -m services.sim_env` (arm7 cube_in_bin, K = 8) as child processes; this process stands in for the
edge actor (a Zenoh subscriber). Then:

- throughput: decisions and env steps per second over `--seconds`, from the worker's heartbeats;
- inference restarts (`--inference-restarts` times): SIGKILL the service, wait until the worker reports
  the outage, restart it; time from the restarted service answering /readyz to the next transition;
- router restarts, one per outage length in `--outages`: SIGKILL the router, keep it down that long,
  restart it; time from the router process start to the next transition;

and checks that no transition was lost or duplicated (decision indices 0, 1, 2, ... in every episode).

    .venv/bin/python benchmarks/rollout_recovery.py [--envs 2] [--seconds 30] [--outages 0.5 5 15]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from deploy.zenoh_router import start_router
from shared.runtime.ports import free_port
from shared.runtime.processes import ServiceProcess
from shared.testing.stack import start_inference
from shared.wire import keys
from shared.wire.schemas.heartbeat import Heartbeat
from shared.wire.schemas.transition import Transition
from shared.wire.settings import ZenohSettings
from shared.wire.transport import Subscription, open_session

EDGE, NODE = "edge-bench", "sim-bench"


def wait(cond: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what} not met after {timeout_s}s")
        time.sleep(0.01)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", type=int, default=2)
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--inference-restarts", type=int, default=3)
    parser.add_argument("--outages", type=float, nargs="*", default=[0.5, 5.0, 15.0])
    args = parser.parse_args()
    one, five, _ = os.getloadavg()
    print(f"start: load average {one:.2f} {five:.2f} on {os.cpu_count()} cores")

    with tempfile.TemporaryDirectory() as tmp:
        logs = Path(tmp)
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        router = start_router(endpoint, logs)
        port = free_port()
        inference = start_inference(endpoint, port, logs)
        session = open_session(ZenohSettings(mode="client", connect=[endpoint]))
        arrivals: list[tuple[float, Transition]] = []
        beats: list[Heartbeat] = []

        def arrived(msg: Transition, key: str) -> None:
            arrivals.append((time.monotonic(), msg))

        subs = [
            Subscription(session, keys.transitions_of_edge(EDGE), Transition, arrived),
            Subscription(session, keys.heartbeat("sim_env", NODE), Heartbeat, lambda m, k: beats.append(m)),
        ]
        worker = ServiceProcess(
            "services.sim_env",
            ["--node-id", NODE, "--edge-id", EDGE, "--inference-url", f"http://127.0.0.1:{port}",
             "--data-dir", str(logs / "data"), "--num-envs", str(args.envs), "--max-steps", "2000",
             "--heartbeat-interval-s", "0.5"],
            env={"TANDEM_ZENOH_CONNECT": json.dumps([endpoint])},
            log_path=logs / "worker.log",
        ).start()  # fmt: skip
        try:
            wait(lambda: len(arrivals) >= args.envs, 120, "first transitions")
            # The last heartbeat may predate the first decision, and a counter appears only once counted.
            t0, s0 = time.monotonic(), {"decisions": 0.0, "steps": 0.0, **beats[-1].stats}
            time.sleep(args.seconds)  # the measurement window itself
            t1, s1 = time.monotonic(), dict(beats[-1].stats)
            dt = t1 - t0
            print(
                f"throughput, {args.envs} envs: {(s1['decisions'] - s0['decisions']) / dt:.2f} decisions/s, "
                f"{(s1['steps'] - s0['steps']) / dt:.1f} env steps/s over {dt:.0f} s"
            )

            for i in range(args.inference_restarts):
                outages = beats[-1].stats.get("inference_outages", 0)
                inference.kill()
                wait(lambda o=outages: beats[-1].stats.get("inference_outages", 0) > o, 60, "outage noticed")
                n, start = len(arrivals), time.monotonic()
                inference = start_inference(endpoint, port, logs)
                ready = time.monotonic()
                wait(lambda n=n: len(arrivals) > n, 60, "a transition after the restart")
                first = arrivals[n][0]
                print(
                    f"inference restart {i + 1}: service ready after {ready - start:.1f} s; next transition "
                    f"{first - ready:.2f} s after ready"
                )

            for outage in args.outages:
                router.kill()
                wait(lambda: not session.info.routers_zid(), 30, "router loss noticed")
                time.sleep(outage)  # the outage being simulated
                n, start = len(arrivals), time.monotonic()
                router = start_router(endpoint, logs)
                wait(lambda n=n: len(arrivals) > n, 60, "a transition after the restart")
                print(f"router outage {outage:4.1f} s: next transition {arrivals[n][0] - start:.2f} s after restart")

            steps: dict[str, list[int]] = {}
            for _, t in arrivals:
                steps.setdefault(t.episode_id, []).append(t.step)
            gaps = {e: s for e, s in steps.items() if s != list(range(len(s)))}
            print(f"transitions: {len(arrivals)} in {len(steps)} episodes; lost or duplicated: {len(gaps)} episodes")
            print(f"worker zenoh counters: { {k: v for k, v in beats[-1].stats.items() if k.startswith('zenoh')} }")
        finally:
            worker.stop()
            for s in subs:
                s.close()
            session.close()
            inference.stop()
            router.stop()
    one, five, _ = os.getloadavg()
    print(f"end: load average {one:.2f} {five:.2f}")


if __name__ == "__main__":
    main()
