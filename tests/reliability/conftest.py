"""The whole loop as real processes (`RLStack`): redis-server, Zenoh router, central learner, inference,
edge actor and a rollout worker, plus this test's own Zenoh session recording every heartbeat."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from datetime import datetime
from pathlib import Path

import httpx
import pytest
import torch

from deploy.rl_stack import RLStack
from shared.vlwa import VLWAPolicy
from shared.weights.artifacts import bundle
from shared.wire import keys
from shared.wire.schemas.heartbeat import Heartbeat
from shared.wire.settings import ZenohSettings
from shared.wire.transport import Subscription, open_session

torch.set_num_threads(1)  # the services share two cores with the test

ROLES = ("central_learner", "inference", "edge_actor", "sim_env")
"""Every kind of service that talks over Zenoh."""


class Heartbeats:
    """Arrival times (time.monotonic) of the heartbeats of every node, by role."""

    def __init__(self, endpoint: str) -> None:
        self.session = open_session(ZenohSettings(mode="client", connect=[endpoint]))
        self._lock = threading.Lock()
        self._arrivals: dict[str, list[float]] = {}
        self._sub = Subscription(self.session, keys.HEARTBEAT_ALL, Heartbeat, self._on)

    def _on(self, beat: Heartbeat, key: str) -> None:
        with self._lock:
            self._arrivals.setdefault(beat.role, []).append(time.monotonic())

    def first_after(self, role: str, t: float) -> float | None:
        with self._lock:
            return next((a for a in self._arrivals.get(role, []) if a > t), None)

    def close(self) -> None:
        self._sub.close()
        self.session.close()


class Loop:
    """The running stack and the HTTP calls the tests make on it."""

    def __init__(self, stack: RLStack, root: Path) -> None:
        self.stack = stack
        self.root = root
        self.beats = Heartbeats(stack.endpoint)
        self.admin = httpx.Client(
            base_url=stack.central_url, headers={"Authorization": f"Bearer {stack.admin_token}"}, timeout=60
        )

    def publish_new_version(self, seed: int) -> int:
        """Upload a random-init VLWA (`seed`) as a candidate and publish it; returns its version."""
        path = self.root / f"policy-{seed}"
        VLWAPolicy.random_init(seed=seed, version=f"seed-{seed}").save(path)
        r = self.admin.post("/admin/weights/candidates", content=bundle(path))
        assert r.status_code == 201, r.text
        version = int(r.json()["version"])
        r = self.admin.post(f"/admin/weights/{version}/publish")
        assert r.status_code == 200, r.text
        return version

    def manifests(self) -> list[dict]:
        r = self.admin.get("/admin/weights")
        assert r.status_code == 200, r.text
        return r.json()["versions"]

    def served(self) -> int | None:
        """The VLWA version the inference service serves."""
        return self.stack.served_version()

    def edge_loads(self) -> float:
        """VLWA versions the edge has fetched, verified and loaded (its relabelling, which follows, is not waited
        for: on a loaded machine it takes minutes with a full buffer)."""
        prefix = f'tandem_weight_sync_total{{follower="{self.stack.edge_id}-vlwa",outcome="loaded"}}'
        for line in httpx.get(f"{self.stack.edge_url}/metrics", timeout=30).text.splitlines():
            if line.startswith(prefix):
                return float(line.rsplit(" ", 1)[1])
        return 0.0

    def env_last_seen(self) -> datetime | None:
        """When the edge last got a transition from the worker's env."""
        envs = httpx.get(f"{self.stack.edge_url}/envs", timeout=30).json()
        seen = [datetime.fromisoformat(e["last_seen"]) for e in envs if e["last_seen"]]
        return max(seen, default=None)

    def central_heartbeats(self) -> dict[str, datetime]:
        """Role -> the newest heartbeat the central learner has from a node of that role."""
        out: dict[str, datetime] = {}
        for n in self.stack.central_state()["nodes"]["nodes"]:
            if n["last_heartbeat"]:
                at = datetime.fromisoformat(n["last_heartbeat"])
                out[n["role"]] = max(out.get(n["role"], at), at)
        return out

    def close(self) -> None:
        self.admin.close()
        self.beats.close()


@pytest.fixture(scope="module")
def loop(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Loop]:
    root = tmp_path_factory.mktemp("reliability")
    VLWAPolicy.random_init(seed=0, version="base").save(root / "base")
    with RLStack(root / "stack") as stack:
        stack.start_central(
            initial_checkpoint=root / "base", post_training_dir=None, outer_loop={"enabled": False},
            finetune={"samples": 16, "steps": 2, "batch_size": 4}, evaluation={"seeds": [100_000], "max_steps": 16},
        )  # fmt: skip
        stack.start_inference()
        stack.start_edge({"TANDEM_EDGE_WEIGHTS_RESYNC_S": "3600"})  # a sync after a restart is the push, not a poll
        stack.wait_ready()
        stack.start_worker(["--max-steps", "24", "--chunk-steps", "8"])
        world = Loop(stack, root)
        try:
            stack.wait(lambda: all(world.beats.first_after(r, 0.0) for r in ROLES), 300, "a heartbeat of every role")
            stack.wait(lambda: world.served() == 1 and world.edge_loads() >= 1, 300, "v1 on inference and the edge")
            yield world
        finally:
            world.close()
