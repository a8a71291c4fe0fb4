"""Real processes for the rollout tests: a Zenoh router, the inference service, rollout workers, and a
stand-in for the edge actor (a Zenoh subscriber plus a small operator HTTP API forwarding to the control keys)."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import uvicorn
import zenoh
from fastapi import FastAPI, Header, HTTPException
from pydantic import BaseModel

from deploy.zenoh_router import start_router
from shared.runtime.ports import free_port
from shared.runtime.processes import ServiceProcess
from shared.runtime.waiting import wait_until
from shared.testing.stack import start_inference
from shared.wire import keys
from shared.wire.schemas.heartbeat import Heartbeat
from shared.wire.schemas.operator import Release, Takeover
from shared.wire.schemas.transition import EpisodeSummary, Transition
from shared.wire.settings import ZenohSettings
from shared.wire.transport import Subscription, open_session, publish

ROOT = Path(__file__).parents[2]
OPERATOR_TOKEN = "rollout-test-operator"


@dataclass
class Stack:
    """A router and an inference service, and everything a test starts on them."""

    endpoint: str
    inference_port: int
    log_dir: Path
    router: ServiceProcess
    inference: ServiceProcess
    started: list[ServiceProcess] = field(default_factory=list)

    @property
    def inference_url(self) -> str:
        return f"http://127.0.0.1:{self.inference_port}"

    def worker(self, data_dir: Path, *flags: str, node_id: str, edge_id: str, env: dict[str, str] | None = None):
        args = [
            "--node-id", node_id, "--edge-id", edge_id, "--inference-url", self.inference_url,
            "--data-dir", str(data_dir), "--heartbeat-interval-s", "0.3", "--chunk-steps", "8", *flags,
        ]  # fmt: skip
        proc = ServiceProcess(
            "services.sim_env",
            args,
            env={
                "TANDEM_ZENOH_CONNECT": json.dumps([self.endpoint]),
                "TANDEM_OPERATOR_TOKEN": OPERATOR_TOKEN,
                **(env or {}),
            },
            log_path=self.log_dir / f"{node_id}.log",
            cwd=ROOT,
        ).start()
        self.started.append(proc)
        return proc

    def session(self) -> zenoh.Session:
        return open_session(ZenohSettings(mode="client", connect=[self.endpoint]))

    def close(self) -> None:
        for p in self.started:
            p.stop()
        self.inference.stop()
        self.router.stop()


def make_stack(log_dir: Path) -> Stack:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = start_router(endpoint, log_dir, ROOT)
    port = free_port()
    return Stack(endpoint, port, log_dir, router, start_inference(endpoint, port, log_dir, ROOT))


@pytest.fixture(scope="module")
def shared_stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    """One router and inference service for the tests that do not kill them."""
    stack = make_stack(tmp_path_factory.mktemp("rollout-logs"))
    yield stack
    stack.close()


@pytest.fixture
def stack(shared_stack: Stack) -> Iterator[Stack]:
    """The shared stack; workers a test started are stopped after it."""
    yield shared_stack
    for p in shared_stack.started:
        p.stop()
    shared_stack.started.clear()


@pytest.fixture
def own_stack(tmp_path: Path) -> Iterator[Stack]:
    """A router and an inference service of this test's own (to kill and restart)."""
    stack = make_stack(tmp_path / "logs")
    yield stack
    stack.close()


class Edge:
    """Stands in for the edge actor on Zenoh: collects transitions, summaries and heartbeats; sends control."""

    def __init__(self, session: zenoh.Session, edge_id: str) -> None:
        self.session = session
        self.edge_id = edge_id
        self.transitions: list[tuple[float, Transition]] = []
        self.episodes: list[EpisodeSummary] = []
        self.heartbeats: list[Heartbeat] = []
        self._subs = [
            Subscription(session, keys.transitions_of_edge(edge_id), Transition, self._on_transition),
            Subscription(session, keys.episodes_of_edge(edge_id), EpisodeSummary, lambda m, k: self.episodes.append(m)),
            Subscription(session, keys.HEARTBEAT_ALL, Heartbeat, lambda m, k: self.heartbeats.append(m)),
        ]

    def _on_transition(self, msg: Transition, key: str) -> None:
        assert key == keys.transitions(self.edge_id, msg.env_id)
        self.transitions.append((time.monotonic(), msg))

    def stats(self, node_id: str) -> dict[str, float]:
        """The latest heartbeat stats of `node_id` ({} before the first)."""
        beats = [h for h in self.heartbeats if h.role == "sim_env" and h.node_id == node_id]
        return beats[-1].stats if beats else {}

    def beats(self, node_id: str) -> int:
        return sum(1 for h in self.heartbeats if h.node_id == node_id)

    def send(self, env_id: str, cmd: BaseModel) -> None:
        publish(self.session, keys.control(self.edge_id, env_id), cmd)

    def close(self) -> None:
        for s in self._subs:
            s.close()


@pytest.fixture
def make_edge() -> Iterator[Callable[[zenoh.Session, str], Edge]]:
    edges: list[Edge] = []

    def make(session: zenoh.Session, edge_id: str) -> Edge:
        edges.append(Edge(session, edge_id))
        return edges[-1]

    yield make
    for e in edges:
        e.close()
        e.session.close()


class OperatorAPI:
    """The edge's operator routes the simulated operator calls, forwarding to the control keys like the edge.

    Bearer token checked (401 otherwise); every authorised call is kept in `calls`. `release_status` other
    than 200 refuses releases with that status (and forwards nothing).
    """

    def __init__(self, edge: Edge, release_status: int = 200) -> None:
        self.calls: list[tuple[str, dict[str, Any]]] = []
        app = FastAPI()

        def authorised(authorization: str | None) -> None:
            if authorization != f"Bearer {OPERATOR_TOKEN}":
                raise HTTPException(401, "bad token")

        @app.post("/operator/takeover")
        def takeover(body: Takeover, authorization: str | None = Header(None)) -> dict[str, bool]:
            authorised(authorization)
            self.calls.append(("takeover", body.model_dump()))
            edge.send(body.env_id, body)
            return {"ok": True}

        @app.post("/operator/release")
        def release(body: Release, authorization: str | None = Header(None)) -> dict[str, bool]:
            authorised(authorization)
            self.calls.append(("release", body.model_dump()))
            if release_status != 200:  # e.g. 409: an edge that restarted and knows no takeover
                raise HTTPException(release_status, "not under takeover")
            edge.send(body.env_id, body)
            return {"ok": True}

        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self._server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="warning"))
        self._thread = threading.Thread(target=self._server.run, daemon=True)
        self._thread.start()
        wait_until(lambda: self._server.started, 30, "operator API started")

    def close(self) -> None:
        self._server.should_exit = True
        self._thread.join(timeout=10)


@pytest.fixture
def operator_api() -> Iterator[Callable[..., OperatorAPI]]:
    apis: list[OperatorAPI] = []

    def make(edge: Edge, release_status: int = 200) -> OperatorAPI:
        apis.append(OperatorAPI(edge, release_status))
        return apis[-1]

    yield make
    for a in apis:
        a.close()
