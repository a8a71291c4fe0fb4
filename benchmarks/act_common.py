"""What the POST /act benchmarks share: a running service to measure, requests, a closed-loop load generator.

`ActWorld` starts an in-process Zenoh router, a private redis-server with the central learner's weight
publisher (for swaps), and `python -m services.inference` as a child process, so the service's CPU time
is its own and the load generator (this process) uses the shared client, `AsyncInferenceClient`.
"""

from __future__ import annotations

import asyncio
import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType

import httpx
import numpy as np

from deploy.zenoh_router import open_router
from services.central_learner.publisher import WeightPublisher
from services.central_learner.registry import WeightRegistry
from shared import redis_client
from shared.artifacts import ArtifactStore, bundle
from shared.embodiments import get_embodiment
from shared.inference_client import AsyncInferenceClient, build_request
from shared.schemas.act import ActRequest
from shared.settings import RedisSettings, ZenohSettings
from shared.testing.ports import free_port
from shared.testing.processes import ServiceProcess
from shared.testing.redis_server import RedisServer
from shared.transport import open_session
from shared.vlwa import VLWAPolicy

KEY = "benchmark-manifest-key"


def load_average() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f} {five:.2f} {fifteen:.2f} on {os.cpu_count()} cores"


def act_request(embodiment: str = "arm7", seed: int = 0) -> ActRequest:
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
    """Router, redis-server + publisher, and the inference service process; `url` is the service."""

    def __init__(self, *, env: dict[str, str] | None = None) -> None:
        self._tmp = tempfile.TemporaryDirectory(prefix="act-bench-")
        tmp = Path(self._tmp.name)
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self._router = open_router([self.endpoint])
        self._redis = RedisServer(tmp / "redis").start()
        self._session = open_session(ZenohSettings(mode="client", connect=[self.endpoint]))
        registry = WeightRegistry(redis_client.connect(RedisSettings(url=self._redis.url)), KEY.encode())
        self.publisher = WeightPublisher(
            self._session, registry, ArtifactStore(tmp / "artifacts"), KEY.encode(), chunk_size=1 << 20
        )
        self.publisher.start()
        service_env = {
            "TANDEM_MANIFEST_KEY": KEY,
            "TANDEM_ZENOH_CONNECT": json.dumps([self.endpoint]),
            "TANDEM_INFERENCE_PORT": str(self.port),
            "TANDEM_INFERENCE_LOG_LEVEL": "WARNING",
            **(env or {}),
        }
        self.log_path = tmp / "inference.log"
        self.service = ServiceProcess("services.inference", env=service_env, log_path=self.log_path)

    def __enter__(self) -> ActWorld:
        self.service.start()
        self.service.wait_until(self._ready, timeout_s=180, what="ready")
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.service.stop()
        self.publisher.close()
        self._session.close()
        self._redis.stop()
        self._router.close()
        self._tmp.cleanup()

    def _ready(self) -> bool:
        try:
            return httpx.get(f"{self.url}/readyz", timeout=2).status_code == 200
        except httpx.TransportError:
            return False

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


@dataclass
class Load:
    """Closed-loop load: what every request did."""

    sent: list[float] = field(default_factory=list)
    done: list[float] = field(default_factory=list)
    versions: list[int] = field(default_factory=list)
    server_ms: list[tuple[float, float, float]] = field(default_factory=list)  # decode, queue, model
    errors: list[str] = field(default_factory=list)
    seconds: float = 0.0
    mean_batch: float = float("nan")
    """requests per policy batch, from the service's metrics"""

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
    request: ActRequest,
    clients: int,
    seconds: float,
    *,
    warmup_s: float = 1.0,
    retry_for_s: float = 0.0,
    stop: asyncio.Event | None = None,
) -> Load:
    """`clients` concurrent clients, each sending its next request when the last one is answered, for
    `seconds` after `warmup_s` (or, with `stop`, until it is set)."""
    client = AsyncInferenceClient(url, limits=clients + 4, timeout_s=60.0)
    load = Load()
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
                load.server_ms.append((t.decode_ms, t.queue_ms, t.model_ms))

    await asyncio.gather(*(one() for _ in range(clients)))
    load.seconds = (max(load.done) - start) if load.done else seconds
    await client.aclose()
    return load
