"""Fixtures of the edge actor tests: transition builders, demonstrations from the real simulator."""

from __future__ import annotations

import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import torch
import uvicorn
from pydantic import SecretStr

from services.edge_actor.settings import EdgeSettings
from shared.core.embodiments import get_embodiment
from shared.runtime.ports import free_port
from shared.runtime.waiting import wait_until
from shared.wire.schemas.transition import EpisodeSummary, ObsRef, Transition
from shared.wire.settings import RedisSettings, SecretSettings, ZenohSettings

# The networks are small: several torch threads on a shared machine only contend (10x slower here).
torch.set_num_threads(1)

EDGE = "edge-0"
TOKEN = "operator-secret-token-1234"
KEY = "edge-test-manifest-key"


def make_transition(
    rng: np.random.Generator,
    *,
    env_id: str = "env-0",
    episode_id: str = "ep-0",
    step: int = 0,
    steps: int = 8,
    intervention: bool = False,
    done: bool = False,
    phase: str = "grasp",
    next_phase: str = "grasp",
    model_version: int = 0,
    recording: str = "ep-0.mcap",
    reward: float = 0.0,
    edge_id: str = EDGE,
    embodiment: str = "arm7",
    horizon: int = 16,
    embedding_dim: int = 128,
) -> Transition:
    """A transition with random arrays of the right shapes (decision `step`, `steps` executed)."""
    d = get_embodiment(embodiment).native_dim
    reference = rng.normal(scale=0.02, size=(horizon, 130)).astype(np.float32)
    executed = reference[:steps] + rng.normal(scale=0.01, size=(steps, 130)).astype(np.float32)
    nxt = None if done else rng.normal(size=d).astype(np.float32)
    return Transition(
        edge_id=edge_id, env_id=env_id, episode_id=episode_id, step=step, task="cube_in_bin", embodiment=embodiment,
        obs_ref=ObsRef(recording=recording, step=step * steps), state=rng.normal(size=d).astype(np.float32),
        embedding=rng.normal(size=embedding_dim).astype(np.float32), reference_action=reference,
        executed_action=executed, residual=np.zeros((4, 4), np.float32), intervention=intervention, reward=reward,
        done=done, progress=0.5, subtask=0, phase=phase, next_state=nxt,
        next_embedding=None if done else rng.normal(size=embedding_dim).astype(np.float32),
        next_reference_action=None if done else rng.normal(scale=0.02, size=(horizon, 130)).astype(np.float32),
        next_phase=None if done else next_phase, model_version=model_version,
    )  # fmt: skip


def make_summary(
    episode_id: str, *, success: bool, env_id: str = "env-0", complete: bool = True, recording: str | None = None,
    interventions: int = 0,
) -> EpisodeSummary:  # fmt: skip
    now = datetime.now(UTC)
    return EpisodeSummary(
        edge_id=EDGE, env_id=env_id, episode_id=episode_id, task="cube_in_bin", embodiment="arm7", split="stg",
        seed=0, steps=40, task_score=100.0 if success else 50.0, success=success, complete=complete,
        interventions=interventions, intervention_steps=8 * interventions, recording=recording or f"{episode_id}.mcap",
        model_version=0, started_at=now, ended_at=now,
    )  # fmt: skip


@pytest.fixture(scope="session")
def demo_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two scripted-expert episodes of arm7 cube_in_bin, recorded by the real simulator."""
    out = tmp_path_factory.mktemp("demos")
    subprocess.run(
        [sys.executable, "-m", "shared.sim.generate", "--source", "arm7", "--task", "cube_in_bin",
         "--split", "seen", "--episodes", "2", "--out", str(out), "--seed", "3"],
        check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    return out


@pytest.fixture
def transition() -> Callable[..., Transition]:
    """`make_transition` with a fresh seeded generator per test."""
    rng = np.random.default_rng(0)
    return lambda **kw: make_transition(rng, **kw)


@pytest.fixture
def summary() -> Callable[..., EpisodeSummary]:
    return make_summary


@pytest.fixture
def until() -> Callable[..., Any]:
    return wait_until


class EdgeServer:
    """`create_app(settings)` served by uvicorn on a loopback port, in a thread of this process."""

    def __init__(self, settings: EdgeSettings) -> None:
        from services.edge_actor.app import create_app

        self.settings = settings
        self.app = create_app(settings)
        self.url = f"http://127.0.0.1:{settings.port}"
        config = uvicorn.Config(self.app, host="127.0.0.1", port=settings.port, log_level="warning", access_log=False)
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._server.run, name="edge-uvicorn", daemon=True)
        self.http = httpx.Client(base_url=self.url, timeout=30.0)
        self.auth = {"Authorization": f"Bearer {TOKEN}"}

    def start(self) -> EdgeServer:
        self._thread.start()
        wait_until(lambda: self._server.started, what="uvicorn started")
        wait_until(lambda: self.http.get("/readyz").status_code == 200, what="edge ready")
        return self

    def status(self) -> dict[str, Any]:
        return self.http.get("/status").json()

    def stop(self) -> None:
        self._server.should_exit = True
        self._thread.join(timeout=60)
        self.http.close()


def edge_settings(tmp_path: Path, zenoh_router: str, redis_url: str, **overrides: Any) -> EdgeSettings:
    fields: dict[str, Any] = {
        "node_id": EDGE,
        "port": free_port(),
        "data_dir": tmp_path / "edge",
        "heartbeat_interval_s": 0.2,
        "weights_resync_s": None,
        "checkpoint_interval_s": 0.5,
        "zenoh": ZenohSettings(mode="client", connect=[zenoh_router]),
        "redis": RedisSettings(url=redis_url),
        "secrets": SecretSettings(operator_token=SecretStr(TOKEN), manifest_key=SecretStr(KEY)),
        **overrides,
    }
    return EdgeSettings(**fields)


@pytest.fixture
def make_edge(tmp_path: Path, zenoh_router: str, redis_settings: RedisSettings) -> Iterator[Callable[..., EdgeServer]]:
    """Factory: a started in-process edge on `zenoh_router` and the test's redis; overrides go to settings."""
    servers: list[EdgeServer] = []

    def make(**overrides: Any) -> EdgeServer:
        settings = edge_settings(tmp_path, zenoh_router, redis_settings.url, **overrides)
        servers.append(EdgeServer(settings).start())
        return servers[-1]

    yield make
    for s in servers:
        s.stop()
