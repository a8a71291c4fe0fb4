"""Fixtures of the central learner tests: recorded episodes, a starter policy, forwarded entries, the service."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable, Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx
import pytest
import torch

from shared.runtime.ports import free_port
from shared.runtime.processes import ServiceProcess
from shared.runtime.waiting import wait_until
from shared.vlwa import VLWAPolicy
from shared.weights.artifacts import bundle
from shared.wire.schemas.forwarding import ForwardedEpisode, InterventionSegment
from shared.wire.schemas.transition import EpisodeSummary

torch.set_num_threads(1)  # small networks: more threads on shared cores only contend

KEY = "central-test-manifest-key"
ADMIN_TOKEN = "central-test-admin-token-5678"
EDGE = "edge-0"


@pytest.fixture
def until() -> Callable[..., Any]:
    return wait_until


@pytest.fixture(scope="session")
def demos(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Three scripted-expert episodes of arm7 cube_in_bin recorded by the real simulator."""
    out = tmp_path_factory.mktemp("central-demos")
    subprocess.run(
        [sys.executable, "-m", "shared.sim.generate", "--source", "arm7", "--task", "cube_in_bin",
         "--split", "seen", "--episodes", "3", "--out", str(out), "--seed", "5"],
        check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    return sorted(out.glob("*.mcap"))


@pytest.fixture(scope="session")
def base_policy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A random-init policy checkpoint (the full architecture, untrained)."""
    path = tmp_path_factory.mktemp("central-policy") / "base"
    VLWAPolicy.random_init(seed=0, version="base").save(path)
    return path


@pytest.fixture(scope="session")
def policy_blob(tmp_path_factory: pytest.TempPathFactory) -> Callable[[int], bytes]:
    """Bundled random-init checkpoints, one per seed (different weights, same architecture)."""
    root = tmp_path_factory.mktemp("central-blobs")
    cache: dict[int, bytes] = {}

    def make(seed: int) -> bytes:
        if seed not in cache:
            VLWAPolicy.random_init(seed=seed, version=f"seed-{seed}").save(root / str(seed))
            cache[seed] = bundle(root / str(seed))
        return cache[seed]

    return make


def summary(episode_id: str, *, success: bool, recording: str, interventions: int = 0) -> EpisodeSummary:
    now = datetime.now(UTC)
    return EpisodeSummary(
        edge_id=EDGE, env_id="env-0", episode_id=episode_id, task="cube_in_bin", embodiment="arm7", split="seen",
        seed=0, steps=50, task_score=100.0 if success else 50.0, success=success, complete=True,
        interventions=interventions, intervention_steps=8 * interventions, recording=recording, model_version=1,
        started_at=now, ended_at=now,
    )  # fmt: skip


def forwarded(
    path: Path, episode_id: str, *, success: bool, segments: list[tuple[int, int]] = (), as_path: bool = False
) -> ForwardedEpisode:
    """What an edge forwards for the recorded episode `path`."""
    segs = [InterventionSegment(start_step=s, end_step=e, decisions=1) for s, e in segments]
    recording = {"path": str(path)} if as_path else {"mcap": path.read_bytes()}
    return ForwardedEpisode(
        edge_id=EDGE, summary=summary(episode_id, success=success, recording=path.name, interventions=len(segs)),
        success=success, segments=segs, forwarded_at=datetime.now(UTC), **recording,
    )  # fmt: skip


FAST_LOOP = {
    "TANDEM_CENTRAL_FINETUNE": json.dumps({"samples": 16, "steps": 2, "batch_size": 4}),
    "TANDEM_CENTRAL_EVALUATION": json.dumps({"seeds": [100_000], "max_steps": 16}),
}


class CentralProcess:
    """`python -m services.central_learner` as a child process, with admin and anonymous HTTP clients."""

    def __init__(self, root: Path, zenoh_endpoint: str, redis_url: str, log: str, **env: str) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.data_dir = root / "central"
        self.env = {
            "TANDEM_CENTRAL_PORT": str(self.port),
            "TANDEM_CENTRAL_DATA_DIR": str(self.data_dir),
            "TANDEM_CENTRAL_WEIGHTS_CHUNK_BYTES": str(256 * 1024),
            "TANDEM_CENTRAL_HEARTBEAT_INTERVAL_S": "0.5",
            "TANDEM_CENTRAL_DASHBOARD_INTERVAL_S": "0.2",
            "TANDEM_CENTRAL_INTAKE_BLOCK_MS": "200",
            "TANDEM_ZENOH_CONNECT": json.dumps([zenoh_endpoint]),
            "TANDEM_REDIS_URL": redis_url,
            "TANDEM_MANIFEST_KEY": KEY,
            "TANDEM_ADMIN_TOKEN": ADMIN_TOKEN,
            "OMP_NUM_THREADS": "1",
            **FAST_LOOP,
            **env,
        }
        self.process = ServiceProcess("services.central_learner", env=self.env, log_path=root / f"{log}.log")
        self.http = httpx.Client(base_url=self.url, headers={"Authorization": f"Bearer {ADMIN_TOKEN}"}, timeout=30.0)
        self.anonymous = httpx.Client(base_url=self.url, timeout=30.0)

    def start(self, timeout_s: float = 90.0) -> CentralProcess:
        self.process.start()
        self.process.wait_until(self._ready, timeout_s, what="ready (GET /readyz)")
        return self

    def _ready(self) -> bool:
        try:
            return self.anonymous.get("/readyz").status_code == 200
        except httpx.TransportError:
            return False

    def state(self) -> dict[str, Any]:
        r = self.anonymous.get("/api/state")
        assert r.status_code == 200, r.text
        return r.json()

    def upload(self, blob: bytes) -> int:
        r = self.http.post("/admin/weights/candidates", content=blob)
        assert r.status_code == 201, r.text
        return int(r.json()["version"])

    def publish(self, version: int) -> dict[str, Any]:
        r = self.http.post(f"/admin/weights/{version}/publish")
        assert r.status_code == 200, r.text
        return r.json()

    def close(self) -> None:
        self.process.stop()
        self.http.close()
        self.anonymous.close()


@pytest.fixture
def central(
    tmp_path: Path, zenoh_router: str, redis_server: object, redis_settings: Any
) -> Iterator[Callable[..., CentralProcess]]:
    """Factory of central learner processes on the test's router and redis (same data dir each time)."""
    made: list[CentralProcess] = []

    def make(log: str = "central", **env: str) -> CentralProcess:
        made.append(CentralProcess(tmp_path, zenoh_router, redis_settings.url, log, **env))
        return made[-1]

    yield make
    for c in made:
        c.close()
