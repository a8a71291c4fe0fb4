"""The inner-outer loop as real processes on loopback, for the RL benchmarks and `make experiment`.

`RLStack` starts a private redis-server and the Zenoh router, then, on request and in this order,
``python -m services.central_learner`` (optional: without it the inference service serves a start-up
checkpoint), ``python -m services.inference``, ``python -m services.edge_actor`` and
``python -m services.sim_env`` rollout workers with the simulated operator. Each part gets fresh
credentials and its own directory under the stack's work directory; `close()` stops everything, last
started first. Every wait fails fast with the log tail of a service that died.
"""

from __future__ import annotations

import json
import secrets
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import httpx

from deploy.zenoh_router import start_router
from shared.runtime.ports import free_port
from shared.runtime.processes import ServiceProcess
from shared.runtime.redis_server import RedisServer
from shared.wire import keys
from shared.wire.schemas.transition import EpisodeSummary
from shared.wire.settings import ZenohSettings
from shared.wire.transport import Subscription, open_session


def http_ok(url: str) -> bool:
    try:
        return httpx.get(url, timeout=2.0).status_code == 200
    except httpx.HTTPError:
        return False


def wait_for(cond: Callable[[], Any], timeout_s: float, what: str, procs: Sequence[ServiceProcess] = ()) -> None:
    """Poll `cond` until true; raise with the log tail of any of `procs` that exits meanwhile."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        for p in procs:
            if not p.alive():
                raise RuntimeError(f"{p.module} exited while waiting for {what}:\n{p.log_tail()}")
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what} not met after {timeout_s}s")
        time.sleep(0.2)


def generate_demos(out: Path, task: str, episodes: int, *, seed: int, image_size: int = 64) -> Path:
    """Scripted-expert demonstrations of the seen split (``shared.sim.generate``) unless present."""
    if not any(out.glob("*.mcap")):
        subprocess.run(
            [sys.executable, "-m", "shared.sim.generate", "--source", "arm7", "--task", task, "--split", "seen",
             "--episodes", str(episodes), "--out", str(out), "--seed", str(seed), "--image-size", str(image_size),
             "--no-progress"],
            check=True, stdout=subprocess.DEVNULL,
        )  # fmt: skip
    return out


class Summaries:
    """The episode summaries a worker sends to its edge (this process listens too)."""

    def __init__(self, endpoint: str, edge_id: str) -> None:
        self._session = open_session(ZenohSettings(mode="client", connect=[endpoint]))
        self._lock = threading.Lock()
        self._items: list[EpisodeSummary] = []
        self._sub = Subscription(self._session, keys.episodes_of_edge(edge_id), EpisodeSummary, self._on)

    def _on(self, s: EpisodeSummary, key: str) -> None:
        with self._lock:
            self._items.append(s)

    def complete(self) -> list[EpisodeSummary]:
        with self._lock:
            return [s for s in self._items if s.complete]

    def count(self) -> int:
        return len(self.complete())

    def close(self) -> None:
        self._sub.close()
        self._session.close()


class RLStack:
    """redis-server and the Zenoh router from construction on; the services as they are started."""

    def __init__(
        self, work: Path, *, logs: Path | None = None, edge_id: str = "edge-0", worker_id: str = "sim-0"
    ) -> None:
        self.work = work.resolve()
        self.logs = (logs or self.work / "logs").resolve()
        self.logs.mkdir(parents=True, exist_ok=True)
        self.edge_id, self.worker_id = edge_id, worker_id
        self.operator_token, self.admin_token = secrets.token_urlsafe(24), secrets.token_urlsafe(24)
        self.services: list[ServiceProcess] = []
        """what must stay up (a worker exits after its episodes, so it is not one)"""
        self.workers: list[ServiceProcess] = []
        self.central_url = self.inference_url = self.edge_url = ""
        self._summaries: Summaries | None = None
        self.redis = RedisServer(self.work / "redis").start()
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        try:
            self.router = start_router(self.endpoint, self.logs)
        except BaseException:
            self.redis.stop()
            raise
        self.env = {
            "TANDEM_ZENOH_CONNECT": json.dumps([self.endpoint]),
            "TANDEM_MANIFEST_KEY": secrets.token_urlsafe(24),
            "OMP_NUM_THREADS": "1",
        }

    # ----- starting the parts ---------------------------------------------------------------------

    def _start(self, module: str, args: Sequence[str], env: Mapping[str, str], name: str) -> ServiceProcess:
        proc = ServiceProcess(module, args, env={**self.env, **env}, log_path=self.logs / f"{name}.log").start()
        self.services.append(proc)
        return proc

    def start_central(
        self,
        *,
        initial_checkpoint: Path,
        post_training_dir: Path | None,
        outer_loop: Mapping[str, Any],
        finetune: Mapping[str, Any],
        evaluation: Mapping[str, Any],
        timeout_s: float = 300.0,
    ) -> None:
        """The central learner (registry, intake, outer loop), publishing `initial_checkpoint` as v1; waits for it."""
        port = free_port()
        self.central_url = f"http://127.0.0.1:{port}"
        env = {
            "TANDEM_REDIS_URL": self.redis.url, "TANDEM_ADMIN_TOKEN": self.admin_token,
            "TANDEM_CENTRAL_PORT": str(port), "TANDEM_CENTRAL_DATA_DIR": str(self.work / "central"),
            "TANDEM_CENTRAL_INITIAL_CHECKPOINT": str(initial_checkpoint.resolve()),
            "TANDEM_CENTRAL_HEARTBEAT_INTERVAL_S": "0.5", "TANDEM_CENTRAL_OUTER_LOOP": json.dumps(outer_loop),
            "TANDEM_CENTRAL_FINETUNE": json.dumps(finetune), "TANDEM_CENTRAL_EVALUATION": json.dumps(evaluation),
        }  # fmt: skip
        if post_training_dir is not None:
            env["TANDEM_CENTRAL_POST_TRAINING_DIR"] = str(post_training_dir.resolve())
        self._start("services.central_learner", [], env, "central")
        self.wait(lambda: http_ok(f"{self.central_url}/readyz"), timeout_s, "central learner ready")

    def start_inference(self, checkpoint: Path | None = None) -> None:
        """The inference service: it follows the central learner's announcements if one runs, else it serves
        `checkpoint` (None: a random init) and nothing else. Not waited for (see `wait_ready`)."""
        port = free_port()
        self.inference_url = f"http://127.0.0.1:{port}"
        args = ["--port", str(port), "--heartbeat-interval-s", "0.5"]
        if self.central_url:
            args += ["--startup-wait-s", "60"]
        else:
            args += ["--startup-wait-s", "0", "--weights-resync-s", "null"]
            args += [] if checkpoint is None else ["--checkpoint", str(checkpoint.resolve())]
        self._start("services.inference", args, {}, "inference")

    def start_edge(self, settings: Mapping[str, str] | None = None) -> None:
        """The edge actor with extra ``TANDEM_EDGE_*`` `settings`; not waited for (see `wait_ready`)."""
        port = free_port()
        self.edge_url = f"http://127.0.0.1:{port}"
        env = {
            "TANDEM_REDIS_URL": self.redis.url, "TANDEM_OPERATOR_TOKEN": self.operator_token,
            "TANDEM_EDGE_NODE_ID": self.edge_id, "TANDEM_EDGE_PORT": str(port),
            "TANDEM_EDGE_DATA_DIR": str(self.work / "edge"), "TANDEM_EDGE_INFERENCE_URL": self.inference_url,
            "TANDEM_EDGE_RECORDINGS_DIR": str(self.work / "rollouts"),  # recordings: <worker>/<episode>.mcap under it
            "TANDEM_EDGE_HEARTBEAT_INTERVAL_S": "0.5", **(settings or {}),
        }  # fmt: skip
        self._start("services.edge_actor", [], env, "edge")

    def wait_ready(self, timeout_s: float = 300.0) -> None:
        """Until the inference service and the edge answer /readyz."""
        urls = [u for u in (self.inference_url, self.edge_url) if u]
        self.wait(lambda: all(http_ok(f"{u}/readyz") for u in urls), timeout_s, "inference and edge ready")

    def start_worker(self, args: Sequence[str]) -> ServiceProcess:
        """A rollout worker feeding the edge, with the simulated operator on; `args` adds or overrides flags."""
        base = [
            "--node-id", self.worker_id, "--edge-id", self.edge_id, "--inference-url", self.inference_url,
            "--data-dir", str(self.work / "rollouts"), "--heartbeat-interval-s", "0.5",
            "--operator.enabled", "true", "--operator.api-url", self.edge_url,
        ]  # fmt: skip
        self.summaries()  # listening before the first episode can end
        proc = ServiceProcess(
            "services.sim_env", [*base, *args], env={**self.env, "TANDEM_OPERATOR_TOKEN": self.operator_token},
            log_path=self.logs / f"{self.worker_id}.log",
        ).start()  # fmt: skip
        self.workers.append(proc)
        return proc

    # ----- using them -----------------------------------------------------------------------------

    def summaries(self) -> Summaries:
        if self._summaries is None:
            self._summaries = Summaries(self.endpoint, self.edge_id)
        return self._summaries

    def wait(self, cond: Callable[[], Any], timeout_s: float, what: str) -> None:
        wait_for(cond, timeout_s, what, self.services)

    def edge_status(self) -> dict[str, Any]:
        return httpx.get(f"{self.edge_url}/status", timeout=30).json()

    def central_state(self) -> dict[str, Any]:
        return httpx.get(f"{self.central_url}/api/state", timeout=30).json()

    def served_version(self) -> int | None:
        return httpx.get(f"{self.inference_url}/version", timeout=30).json()["model_version"]

    def operator(self, command: str) -> None:
        """POST /operator/<command> (pause, resume, estop) on every environment of the edge."""
        httpx.post(
            f"{self.edge_url}/operator/{command}", json={"operator": "rl-stack"},
            headers={"authorization": f"Bearer {self.operator_token}"}, timeout=30,
        ).raise_for_status()  # fmt: skip

    def request_round(self) -> None:
        httpx.post(
            f"{self.central_url}/admin/outer-loop/round", headers={"authorization": f"Bearer {self.admin_token}"},
            timeout=30,
        ).raise_for_status()  # fmt: skip

    # ----- stopping -------------------------------------------------------------------------------

    def close(self) -> None:
        if self._summaries is not None:
            self._summaries.close()
        for p in reversed([*self.services, *self.workers]):
            p.stop()
        self.router.stop()
        self.redis.stop()

    def __enter__(self) -> RLStack:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
