"""What the POST /act benchmarks share: a running service to measure, requests, a closed-loop load generator.

`ActWorld` starts an in-process Zenoh router, a private redis-server, the central learner's weights service
(`python -m services.central_learner.weights_service`, for swaps) and `python -m services.inference`, each
as a child process, so the services' CPU time is their own; the load generator (this process) uses the
shared client, `AsyncInferenceClient`.
"""

from __future__ import annotations

import asyncio
import json
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType

import httpx
import numpy as np

from deploy.zenoh_router import open_router
from shared.core.embodiments import get_embodiment
from shared.runtime.ports import free_port
from shared.runtime.processes import ServiceProcess
from shared.runtime.redis_server import RedisServer
from shared.vlwa import VLWAPolicy
from shared.weights.artifacts import bundle
from shared.wire.inference_client import AsyncInferenceClient, build_request
from shared.wire.schemas.act import ActRequestBase

KEY = "benchmark-manifest-key"
ADMIN_TOKEN = "benchmark-admin-token"


def load_average() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f} {five:.2f} {fifteen:.2f} on {os.cpu_count()} cores"


def act_request(embodiment: str = "arm7", seed: int = 0) -> ActRequestBase:
    """A typical rollout request: 64x64 raw views of the embodiment, a plausible state."""
    rng = np.random.default_rng(seed)
    emb = get_embodiment(embodiment)
    return build_request(
        embodiment=embodiment,
        instruction="pick up the red cube and put it in the bin",
        state=rng.normal(scale=0.2, size=emb.native_dim),
        views={v: rng.integers(0, 256, (64, 64, 3), dtype=np.uint8) for v in emb.views},
        mode="explore",
    )


def policy_blob(seed: int) -> bytes:
    """A bundled random-init checkpoint (what the central learner publishes)."""
    with tempfile.TemporaryDirectory() as d:
        VLWAPolicy.random_init(seed=seed, version=f"bench-{seed}").save(Path(d))
        return bundle(Path(d))


class ActWorld:
    """Router, redis-server, the central learner's weights service and the inference service, each a process
    of its own (the router runs in this one); `url` is the inference service."""

    def __init__(self, *, env: dict[str, str] | None = None) -> None:
        self._tmp = tempfile.TemporaryDirectory(prefix="act-bench-")
        tmp = Path(self._tmp.name)
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.url = f"http://127.0.0.1:{free_port()}"
        self.weights_url = f"http://127.0.0.1:{free_port()}"
        self._router = open_router([self.endpoint])
        self._redis = RedisServer(tmp / "redis").start()
        common = {"TANDEM_MANIFEST_KEY": KEY, "TANDEM_ZENOH_CONNECT": json.dumps([self.endpoint])}
        self.weights = ServiceProcess(
            "services.central_learner.weights_service",
            env={
                **common,
                "TANDEM_CENTRAL_PORT": self.weights_url.rsplit(":", 1)[1],
                "TANDEM_CENTRAL_DATA_DIR": str(tmp / "central"),
                "TANDEM_REDIS_URL": self._redis.url,
                "TANDEM_ADMIN_TOKEN": ADMIN_TOKEN,
                "TANDEM_CENTRAL_LOG_LEVEL": "WARNING",
            },
            log_path=tmp / "weights.log",
        )
        self.service = ServiceProcess(
            "services.inference",
            env={
                **common,
                "TANDEM_INFERENCE_PORT": self.url.rsplit(":", 1)[1],
                "TANDEM_INFERENCE_LOG_LEVEL": "WARNING",
                **(env or {}),
            },
            log_path=tmp / "inference.log",
        )
        self._admin = httpx.Client(
            base_url=self.weights_url, headers={"Authorization": f"Bearer {ADMIN_TOKEN}"}, timeout=120
        )

    def __enter__(self) -> ActWorld:
        self.weights.start()
        self.weights.wait_until(lambda: _answers(f"{self.weights_url}/healthz"), timeout_s=180, what="healthy")
        self.service.start()
        self.service.wait_until(lambda: _answers(f"{self.url}/readyz"), timeout_s=180, what="ready")
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.service.stop()
        self.weights.stop()
        self._admin.close()
        self._redis.stop()
        self._router.close()
        self._tmp.cleanup()

    def upload(self, blob: bytes) -> int:
        """Store a candidate with the central learner (not announced yet); returns its version."""
        r = self._admin.post("/admin/weights/candidates", content=blob)
        r.raise_for_status()
        return int(r.json()["version"])

    def publish(self, version: int) -> None:
        self._admin.post(f"/admin/weights/{version}/publish").raise_for_status()

    def metrics(self) -> dict[str, float]:
        """The service's unlabelled metric samples, by name."""
        out = {}
        for line in httpx.get(f"{self.url}/metrics", timeout=10).text.splitlines():
            if line and not line.startswith("#") and "{" not in line:
                name, value = line.rsplit(" ", 1)
                out[name] = float(value)
        return out

    def served_version(self) -> int | None:
        return httpx.get(f"{self.url}/version", timeout=10).json()["model_version"]


def _answers(url: str) -> bool:
    try:
        return httpx.get(url, timeout=2).status_code == 200
    except httpx.TransportError:
        return False


@dataclass
class Load:
    """Closed-loop load: what every request did."""

    sent: list[float] = field(default_factory=list)
    done: list[float] = field(default_factory=list)
    versions: list[int] = field(default_factory=list)
    server_ms: list[tuple[float, float, float, float]] = field(default_factory=list)  # decode, queue, model, total
    errors: list[str] = field(default_factory=list)
    seconds: float = 0.0
    mean_batch: float = float("nan")
    """requests per policy batch, from the service's metrics"""
    client_cpu_s: float = 0.0
    """CPU time of this process (the load generator) over the run: what the clients take from the cores"""

    def merged(self, other: Load) -> Load:
        """Both runs as one (their seconds add up)."""
        return Load(
            sent=self.sent + other.sent,
            done=self.done + other.done,
            versions=self.versions + other.versions,
            server_ms=self.server_ms + other.server_ms,
            errors=self.errors + other.errors,
            seconds=self.seconds + other.seconds,
            client_cpu_s=self.client_cpu_s + other.client_cpu_s,
        )

    @property
    def latencies_ms(self) -> np.ndarray:
        return (np.array(self.done) - np.array(self.sent)) * 1000

    @property
    def throughput(self) -> float:
        return len(self.done) / self.seconds

    def pct(self, q: float) -> float:
        return float(np.percentile(self.latencies_ms, q)) if self.done else float("nan")


async def closed_loop(
    url: str,
    request: ActRequestBase,
    clients: int,
    seconds: float,
    *,
    warmup_s: float = 1.0,
    retry_for_s: float = 0.0,
    stop: asyncio.Event | None = None,
    load: Load | None = None,
) -> Load:
    """`clients` concurrent clients, each sending its next request when the last one is answered, for
    `seconds` after `warmup_s` (or, with `stop`, until it is set). Pass `load` to watch it fill while it runs."""
    client = AsyncInferenceClient(url, limits=clients + 4, timeout_s=60.0)
    load = Load() if load is None else load
    loop = asyncio.get_running_loop()
    start = loop.time() + warmup_s
    stop_at = start + seconds

    async def one() -> None:
        while True:
            now = loop.time()
            if (now >= stop_at) if stop is None else stop.is_set():
                return
            try:
                resp = await client.act_request(request, retry_for_s=retry_for_s)
            except Exception as exc:  # counted, not raised: a load test reports its errors
                if now >= start:
                    load.errors.append(f"{type(exc).__name__}: {exc}"[:300])
                continue
            if now >= start:
                load.sent.append(now)
                load.done.append(loop.time())
                load.versions.append(resp.model_version)
                t = resp.timing
                load.server_ms.append((t.decode_ms, t.queue_ms, t.model_ms, t.total_ms))

    cpu0 = time.process_time()
    await asyncio.gather(*(one() for _ in range(clients)))
    load.client_cpu_s = time.process_time() - cpu0
    load.seconds = (max(load.done) - start) if load.done else seconds
    await client.aclose()
    return load
