"""Fixtures for the inference tests: a real uvicorn server on loopback (in a thread), weights to publish."""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import uvicorn
import zenoh
from pydantic import SecretStr

from services.inference.app import create_app
from services.inference.runtime import Runtime
from services.inference.settings import InferenceSettings
from shared.core.embodiments import get_embodiment
from shared.runtime.ports import free_port
from shared.runtime.waiting import wait_until
from shared.vlwa import VLWAPolicy
from shared.weights.artifacts import ArtifactStore, bundle
from shared.weights.publisher import WeightPublisher
from shared.weights.registry import WeightRegistry
from shared.wire import codec, keys, redis_client
from shared.wire.schemas.manifest import WeightAnnouncement, WeightManifest
from shared.wire.settings import RedisSettings, SecretSettings, ZenohSettings
from shared.wire.signing import sha256_bytes, sign, sign_announcement

KEY = b"inference-test-key"
S = 64


class LiveServer:
    """`create_app(settings)` served by uvicorn on a loopback port, in a thread of this process."""

    def __init__(self, settings: InferenceSettings) -> None:
        self.settings = settings
        self.app = create_app(settings)
        self.url = f"http://127.0.0.1:{settings.port}"
        config = uvicorn.Config(self.app, host="127.0.0.1", port=settings.port, log_level="warning", access_log=False)
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._server.run, name="uvicorn", daemon=True)
        self.http = httpx.Client(base_url=self.url, timeout=30.0)

    @property
    def runtime(self) -> Runtime:
        return self.app.state.runtime

    def start(self, *, ready: bool = True) -> LiveServer:
        self._thread.start()
        wait_until(lambda: self._server.started, what="uvicorn started")
        if ready:
            wait_until(lambda: self.http.get("/readyz").status_code == 200, what="ready")
        return self

    def version(self) -> dict[str, Any]:
        return self.http.get("/version").json()

    def metric(self, name: str, labels: str = "") -> float:
        """One sample of /metrics (e.g. 'tandem_inference_batch_size_count')."""
        want = f"{name}{{{labels}}}" if labels else name
        for line in self.http.get("/metrics").text.splitlines():
            if line.startswith(want + " "):
                return float(line.split()[-1])
        return 0.0

    def stop(self) -> None:
        self._server.should_exit = True
        self._thread.join(timeout=30)
        self.http.close()


@pytest.fixture
def make_server(zenoh_router: str) -> Iterator[Callable[..., LiveServer]]:
    """Factory: a started server following weights on `zenoh_router`; keyword arguments override settings."""
    servers: list[LiveServer] = []

    def make(*, ready: bool = True, **overrides: Any) -> LiveServer:
        fields: dict[str, Any] = {
            "port": free_port(),
            "node_id": f"inference-test-{len(servers)}",
            "heartbeat_interval_s": 0.2,
            "weights_resync_s": None,
            "chunk_timeout_s": 3.0,
            "zenoh": ZenohSettings(mode="client", connect=[zenoh_router]),
            "secrets": SecretSettings(manifest_key=SecretStr(KEY.decode())),
            **overrides,
        }
        servers.append(LiveServer(InferenceSettings(**fields)).start(ready=ready))
        return servers[-1]

    yield make
    for s in servers:
        s.stop()


@pytest.fixture
def server(make_server: Callable[..., LiveServer]) -> LiveServer:
    """A server with the default settings (random init, version 0)."""
    return make_server()


@pytest.fixture(scope="session")
def reference_policy() -> VLWAPolicy:
    """The same random init the servers serve as version 0 (seed 0)."""
    return VLWAPolicy.random_init(seed=0)


@pytest.fixture(scope="session")
def policy_blob(tmp_path_factory: pytest.TempPathFactory) -> Callable[[int], bytes]:
    """seed -> a bundled checkpoint of a random-init policy (what the central learner would publish)."""
    cache: dict[int, bytes] = {}

    def make(seed: int) -> bytes:
        if seed not in cache:
            d = tmp_path_factory.mktemp(f"policy-{seed}")
            VLWAPolicy.random_init(seed=seed, version=f"seed-{seed}").save(d)
            cache[seed] = bundle(d)
        return cache[seed]

    return make


@pytest.fixture
def publisher(
    zenoh_client: Callable[[], zenoh.Session], redis_settings: RedisSettings, tmp_path: Path
) -> Iterator[WeightPublisher]:
    """The central learner's VLWA publisher (real registry in redis-server, real store, real Zenoh)."""
    registry = WeightRegistry(redis_client.connect(redis_settings), KEY)
    pub = WeightPublisher(zenoh_client(), registry, ArtifactStore(tmp_path / "artifacts"), KEY, chunk_size=256 * 1024)
    pub.start()
    yield pub
    pub.close()


@pytest.fixture
def adapter_publisher(
    zenoh_client: Callable[[], zenoh.Session], redis_settings: RedisSettings, tmp_path: Path
) -> Iterator[WeightPublisher]:
    """An edge actor's residual-adapter publisher (lineage 'edge-0', blobs inline)."""
    registry = WeightRegistry(redis_client.connect(redis_settings), KEY)
    pub = WeightPublisher(
        zenoh_client(), registry, ArtifactStore(tmp_path / "edge-artifacts"), KEY, name="edge-0", kind="residual",
        announce_key=keys.adapter("edge-0"), inline_max_bytes=8 << 20,
    )  # fmt: skip
    pub.start()
    yield pub
    pub.close()


def random_views(rng: np.random.Generator, embodiment: str, size: int = S) -> dict[str, np.ndarray]:
    return {v: rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for v in get_embodiment(embodiment).views}


def random_state(rng: np.random.Generator, embodiment: str) -> np.ndarray:
    return rng.normal(scale=0.2, size=get_embodiment(embodiment).native_dim)


class GatedAnnouncement:
    """A signed announcement of a real policy whose blob chunks are held back until `release` is set.

    Stands in for a central learner that is slow to deliver: what a node does before it has the bytes.
    """

    def __init__(self, session: zenoh.Session, blob: bytes, version: int, chunk_size: int = 1 << 20) -> None:
        self.version = version
        self.blob = blob
        self.chunk_size = chunk_size
        self.requested = threading.Event()
        self.release = threading.Event()
        manifest = sign(
            WeightManifest(version=version, sha256=sha256_bytes(blob), size=len(blob), created_at=datetime.now(UTC)),
            KEY,
        )
        self.announcement = sign_announcement(
            WeightAnnouncement(
                manifest=manifest, sequence=version, chunk_size=chunk_size, chunks=-(-len(blob) // chunk_size)
            ),
            KEY,
        )
        self._announce = session.declare_queryable(keys.WEIGHTS_ANNOUNCE, self._answer_announce)
        self._chunks = session.declare_queryable(keys.WEIGHTS_BLOB_ALL)  # a channel: replies come from our thread
        self._thread = threading.Thread(target=self._serve_chunks, daemon=True)
        self._thread.start()

    def _answer_announce(self, query: zenoh.Query) -> None:
        query.reply(keys.WEIGHTS_ANNOUNCE, codec.encode(self.announcement))

    def _serve_chunks(self) -> None:
        for query in self._chunks:
            self.requested.set()
            self.release.wait()
            index = int(str(query.key_expr).rsplit("/", 1)[1])
            query.reply(query.key_expr, self.blob[index * self.chunk_size : (index + 1) * self.chunk_size])
            query.drop()

    def wait_ready(self, server: LiveServer) -> None:
        wait_until(lambda: server.http.get("/readyz").status_code == 200, what="ready after the release")

    def close(self) -> None:
        self.release.set()
        self._announce.undeclare()
        self._chunks.undeclare()


@pytest.fixture
def gated_announcement(
    zenoh_client: Callable[[], zenoh.Session], policy_blob: Callable[[int], bytes]
) -> Iterator[GatedAnnouncement]:
    gate = GatedAnnouncement(zenoh_client(), policy_blob(7), version=7)
    yield gate
    gate.close()
