"""Fixtures for the weight registry and sync tests: keys, checkpoint bundles, publishers, nodes."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
import zenoh

from shared.runtime.ports import free_port
from shared.runtime.processes import ServiceProcess
from shared.runtime.waiting import wait_until as _wait_until
from shared.testing.weight_node import fake_checkpoint, read_events
from shared.weights.artifacts import ArtifactStore
from shared.weights.publisher import WeightPublisher
from shared.weights.registry import WeightRegistry
from shared.wire import redis_client
from shared.wire.settings import RedisSettings

KEY = b"test-manifest-key"
ADMIN_TOKEN = "test-admin-token"


@pytest.fixture
def wait_until() -> Callable[..., None]:
    """Poll a condition (10 ms) until true, or fail naming `what`."""
    return _wait_until


@pytest.fixture
def key() -> bytes:
    return KEY


@pytest.fixture
def make_blob() -> Callable[..., bytes]:
    """`fake_checkpoint(size, seed)`: a bundled checkpoint of about `size` bytes."""
    return fake_checkpoint


@pytest.fixture
def registry(redis_settings: RedisSettings) -> WeightRegistry:
    return WeightRegistry(redis_client.connect(redis_settings), KEY)


@pytest.fixture
def store(tmp_path: Path) -> ArtifactStore:
    return ArtifactStore(tmp_path / "artifacts", writer="central-0")


@pytest.fixture
def publisher(
    zenoh_client: Callable[[], zenoh.Session], registry: WeightRegistry, store: ArtifactStore
) -> Iterator[WeightPublisher]:
    """An in-process publisher on its own Zenoh session (small chunks, so blobs span many of them)."""
    pub = WeightPublisher(zenoh_client(), registry, store, KEY, chunk_size=16 * 1024)
    pub.start()
    yield pub
    pub.close()


@dataclass(frozen=True)
class SyncWorld:
    """Everything an in-process sync test touches: a started publisher and what it stands on."""

    publisher: WeightPublisher
    registry: WeightRegistry
    store: ArtifactStore
    session: Callable[[], zenoh.Session]
    key: bytes
    blob: Callable[..., bytes]
    wait_until: Callable[..., None]


@pytest.fixture
def world(
    publisher: WeightPublisher,
    registry: WeightRegistry,
    store: ArtifactStore,
    zenoh_client: Callable[[], zenoh.Session],
) -> SyncWorld:
    return SyncWorld(publisher, registry, store, zenoh_client, KEY, fake_checkpoint, _wait_until)


class WeightsService:
    """`python -m services.central_learner.weights_service` as a child process, with an HTTP client."""

    def __init__(self, tmp: Path, zenoh_endpoint: str, redis_url: str, chunk_bytes: int) -> None:
        self.port = free_port()
        self.data_dir = tmp / "central"
        self.store = ArtifactStore(self.data_dir / "artifacts", writer="central-0")
        env = {
            "TANDEM_CENTRAL_PORT": str(self.port),
            "TANDEM_CENTRAL_DATA_DIR": str(self.data_dir),
            "TANDEM_CENTRAL_WEIGHTS_CHUNK_BYTES": str(chunk_bytes),
            "TANDEM_ZENOH_CONNECT": f'["{zenoh_endpoint}"]',
            "TANDEM_REDIS_URL": redis_url,
            "TANDEM_MANIFEST_KEY": KEY.decode(),
            "TANDEM_ADMIN_TOKEN": ADMIN_TOKEN,
        }
        self.process = ServiceProcess(
            "services.central_learner.weights_service", env=env, log_path=tmp / "weights_service.log"
        )
        self.http = httpx.Client(
            base_url=f"http://127.0.0.1:{self.port}",
            headers={"Authorization": f"Bearer {ADMIN_TOKEN}"},
            timeout=30.0,
        )

    def start(self) -> WeightsService:
        self.process.start()
        self.process.wait_until(self._healthy, what="healthy")
        return self

    def _healthy(self) -> bool:
        try:
            return self.http.get("/healthz").status_code == 200
        except httpx.TransportError:
            return False

    def upload(self, blob: bytes) -> int:
        r = self.http.post("/admin/weights/candidates", content=blob)
        assert r.status_code == 201, r.text
        return int(r.json()["version"])

    def publish(self, version: int) -> dict:
        r = self.http.post(f"/admin/weights/{version}/publish")
        assert r.status_code == 200, r.text
        return r.json()

    def versions(self) -> dict:
        r = self.http.get("/admin/weights")
        assert r.status_code == 200, r.text
        return r.json()


@pytest.fixture
def weights_service(
    tmp_path: Path, zenoh_router: str, redis_server: object, redis_settings: RedisSettings
) -> Iterator[Callable[..., WeightsService]]:
    services: list[WeightsService] = []

    def make(chunk_bytes: int = 64 * 1024) -> WeightsService:
        services.append(WeightsService(tmp_path, zenoh_router, redis_settings.url, chunk_bytes))
        return services[-1]

    yield make
    for s in services:
        s.process.stop()
        s.http.close()


class Node:
    """`python -m shared.testing.weight_node`: a separate process that follows, verifies and loads weights."""

    def __init__(self, tmp: Path, zenoh_endpoint: str, index: int) -> None:
        self.events_path = tmp / f"node-{index}.jsonl"
        self.process = ServiceProcess(
            "shared.testing.weight_node",
            ["--connect", zenoh_endpoint, "--events", str(self.events_path)],
            env={"TANDEM_MANIFEST_KEY": KEY.decode()},
            log_path=tmp / f"node-{index}.log",
        )

    def events(self, kind: str) -> list[dict]:
        return [e for e in read_events(self.events_path) if e["event"] == kind]

    def start(self) -> Node:
        self.process.start()
        self.process.wait_until(lambda: bool(self.events("ready")), what="ready")
        return self

    def wait_loaded(self, version: int, sequence: int) -> dict:
        def found() -> bool:
            return any(e["version"] == version and e["sequence"] == sequence for e in self.events("loaded"))

        self.process.wait_until(found, what=f"loaded v{version} (sequence {sequence})")
        return next(e for e in self.events("loaded") if e["version"] == version and e["sequence"] == sequence)


@pytest.fixture
def node(tmp_path: Path, zenoh_router: str) -> Iterator[Callable[[], Node]]:
    nodes: list[Node] = []

    def make() -> Node:
        nodes.append(Node(tmp_path, zenoh_router, len(nodes)))
        return nodes[-1]

    yield make
    for n in nodes:
        n.process.stop()
