"""The edge actor as a real process next to a real inference service, Zenoh router and redis-server.

A stand-in rollout worker replays recorded episodes: it asks the inference service for each chunk
(with this edge's adapter), publishes the transitions and summaries a worker would, and the tests
watch what the edge does with them.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import redis
import zenoh

from deploy.zenoh_router import open_router
from services.edge_actor.settings import EdgeSettings
from shared.core.embodiments import get_embodiment
from shared.recording import read_episode
from shared.runtime.ports import free_port
from shared.runtime.processes import ServiceProcess
from shared.runtime.redis_server import RedisServer
from shared.vlwa import VLWAPolicy
from shared.vlwa.residual import ResidualConfig
from shared.weights.artifacts import ArtifactStore, bundle
from shared.weights.publisher import WeightPublisher
from shared.weights.registry import WeightRegistry
from shared.wire import codec, keys
from shared.wire.inference_client import InferenceClient
from shared.wire.schemas.forwarding import GROUP, STREAM, parse_entry
from shared.wire.schemas.heartbeat import Heartbeat
from shared.wire.schemas.transition import EpisodeSummary, ObsRef, Transition
from shared.wire.settings import ZenohSettings
from shared.wire.transport import open_session, publish

pytestmark = pytest.mark.slow

EDGE = "edge-0"
TOKEN = "operator-secret-token-1234"
KEY = "edge-test-manifest-key"
STRIDE = EdgeSettings.model_fields["demo_stride"].default
"""the edge's demonstration stride (its default: this test starts the edge without setting it)"""


@dataclass
class World:
    root: Path
    redis: RedisServer
    endpoint: str
    session: zenoh.Session
    inference: ServiceProcess
    inference_url: str
    demos: Path

    def env(self) -> dict[str, str]:
        return {
            "TANDEM_ZENOH_CONNECT": json.dumps([self.endpoint]),
            "TANDEM_REDIS_URL": self.redis.url,
            "TANDEM_MANIFEST_KEY": KEY,
            "TANDEM_OPERATOR_TOKEN": TOKEN,
            "OMP_NUM_THREADS": "1",
        }

    def edge(self, data_dir: Path, log: str, **settings: Any) -> tuple[ServiceProcess, httpx.Client]:
        port = free_port()
        env = {
            **self.env(),
            "TANDEM_EDGE_NODE_ID": EDGE,
            "TANDEM_EDGE_PORT": str(port),
            "TANDEM_EDGE_DATA_DIR": str(data_dir),
            "TANDEM_EDGE_INFERENCE_URL": self.inference_url,
            "TANDEM_EDGE_RECORDINGS_DIR": str(self.demos),
            "TANDEM_EDGE_HEARTBEAT_INTERVAL_S": "0.3",
            "TANDEM_EDGE_CHECKPOINT_INTERVAL_S": "0.5",
            "TANDEM_EDGE_WEIGHTS_RESYNC_S": "2",
            "TANDEM_EDGE_PUBLISH_EVERY": "10",
            "TANDEM_EDGE_GATE_PHASES": '["grasp"]',
            "TANDEM_EDGE_RESIDUAL": json.dumps({"hidden": [64, 64]}),
            "TANDEM_EDGE_TD3": json.dumps({"warmup_updates": 40, "learning_starts": 16, "batch_size": 32}),
            **{f"TANDEM_EDGE_{k.upper()}": v for k, v in settings.items()},
        }
        proc = ServiceProcess("services.edge_actor", env=env, log_path=self.root / f"{log}.log").start()
        http = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30.0)
        proc.wait_until(lambda: _ok(http, "/readyz"), timeout_s=90, what="edge ready")
        return proc, http

    def inference_version(self) -> dict[str, Any]:
        return httpx.get(f"{self.inference_url}/version", timeout=10).json()


def _ok(http: httpx.Client, path: str) -> bool:
    try:
        return http.get(path).status_code == 200
    except httpx.TransportError:
        return False


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory, demo_dir: Path) -> Iterator[World]:
    root = tmp_path_factory.mktemp("edge-world")
    server = RedisServer(root / "redis").start()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router([endpoint])
    port = free_port()
    env = {
        "TANDEM_ZENOH_CONNECT": json.dumps([endpoint]),
        "TANDEM_MANIFEST_KEY": KEY,
        "TANDEM_INFERENCE_PORT": str(port),
        "TANDEM_INFERENCE_NODE_ID": "inference-0",
        "TANDEM_INFERENCE_WEIGHTS_RESYNC_S": "2",
        "TANDEM_INFERENCE_DECODE_THREADS": "1",
        "OMP_NUM_THREADS": "1",
    }
    inference = ServiceProcess("services.inference", env=env, log_path=root / "inference.log").start()
    url = f"http://127.0.0.1:{port}"
    http = httpx.Client(base_url=url)
    inference.wait_until(lambda: _ok(http, "/readyz"), timeout_s=120, what="inference ready")
    session = open_session(ZenohSettings(mode="client", connect=[endpoint]))
    try:
        yield World(root, server, endpoint, session, inference, url, demo_dir)
    finally:
        http.close()
        inference.stop()
        session.close()
        router.close()
        server.stop()


def replay_episode(client: InferenceClient, session: zenoh.Session, path: Path, episode_id: str) -> list[Transition]:
    """What a rollout worker would send for the recorded episode `path` (chunks asked of the inference service)."""
    ep = read_episode(path)
    emb = get_embodiment(ep.meta.embodiment)
    starts = list(range(0, ep.num_steps, STRIDE))
    answers = []
    for k, t in enumerate(starts):
        views = {v: ep.images[v][t] for v in emb.views}
        answer = client.act(
            embodiment=emb.name, instruction=ep.language, state=ep.state[t], views=views, mode="explore",
            client_id="stand-in-worker", episode_id=episode_id, step=k, residual_adapter=EDGE, return_embedding=True,
        )  # fmt: skip
        answers.append(answer)
    sent = []
    for k, t in enumerate(starts):
        a = answers[k]
        end = min(t + STRIDE, ep.num_steps)
        done = end >= ep.num_steps
        nxt = None if done else answers[k + 1]
        reference = np.asarray(a.base_canonical if a.base_canonical is not None else a.canonical, np.float32)
        tr = Transition(
            edge_id=EDGE, env_id="env-0", episode_id=episode_id, step=k, task=ep.meta.task, embodiment=emb.name,
            obs_ref=ObsRef(recording=path.name, step=t), state=ep.state[t].astype(np.float32),
            embedding=np.asarray(a.embedding, np.float32), reference_action=reference,
            executed_action=np.asarray(a.canonical, np.float32)[: end - t], residual=np.zeros((4, 4), np.float32),
            intervention=k == 1, reward=float((1.0 if done else ep.progress[end]) - ep.progress[t]), done=done,
            progress=float(ep.progress[t]), subtask=int(ep.subtask[t]), phase="grasp",
            next_state=None if done else ep.state[end].astype(np.float32),
            next_embedding=None if nxt is None else np.asarray(nxt.embedding, np.float32),
            next_reference_action=None if nxt is None else np.asarray(nxt.base_canonical or nxt.canonical, np.float32),
            next_phase=None if done else "grasp", model_version=a.model_version, residual_version=a.residual_version,
        )  # fmt: skip
        publish(session, keys.transitions(EDGE, "env-0"), tr)
        sent.append(tr)
    return sent


def send_summary(session: zenoh.Session, episode_id: str, recording: str, *, success: bool) -> None:
    now = datetime.now(UTC)
    summary = EpisodeSummary(
        edge_id=EDGE, env_id="env-0", episode_id=episode_id, task="cube_in_bin", embodiment="arm7", split="seen",
        seed=0, steps=50, task_score=100.0 if success else 0.0, success=success, complete=True, interventions=1,
        intervention_steps=STRIDE, recording=recording, model_version=0, started_at=now, ended_at=now,
    )  # fmt: skip
    publish(session, keys.episodes(EDGE, "env-0"), summary)


class HeartbeatTap:
    def __init__(self, session: zenoh.Session) -> None:
        self.last: Heartbeat | None = None
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(keys.heartbeat("edge_actor", EDGE), self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.last = codec.decode(sample.payload.to_bytes(), Heartbeat)

    def close(self) -> None:
        self._sub.undeclare()


def _act(client: InferenceClient, path: Path) -> Any:
    ep = read_episode(path)
    emb = get_embodiment("arm7")
    return client.act(
        embodiment="arm7", instruction=ep.language, state=ep.state[0], views={v: ep.images[v][0] for v in emb.views},
        mode="eval", residual_adapter=EDGE, seed=5,
    )  # fmt: skip


def test_the_residual_starts_at_zero_learns_reaches_inference_and_refreshes_after_a_vlwa_sync(
    world: World, tmp_path: Path, until: Callable[..., Any]
) -> None:
    edge, http = world.edge(tmp_path / "edge", "edge-a", demos_dir=str(world.demos))
    client = InferenceClient(world.inference_url)
    demos = sorted(world.demos.glob("*.mcap"))
    tap = HeartbeatTap(world.session)
    try:
        # Version 1 is the zero residual: the inference service applies it and nothing changes.
        until(lambda: world.inference_version()["residual_adapters"].get(EDGE, {}).get("version") == 1, 60, "v1")
        first = _act(client, demos[0])
        assert first.residual_version == 1
        np.testing.assert_array_equal(first.canonical, first.base_canonical)
        st = until(lambda: (s := http.get("/status").json())["demos_loaded"] and s, 120, "demonstrations labelled")
        assert st["demo_rows"] == sum(-(-read_episode(p, images=False).num_steps // STRIDE) for p in demos)

        # Rollouts flow in; the critic warms up, then the actor moves and new versions reach inference.
        sent = sum(len(replay_episode(client, world.session, demos[i % 2], f"ep-{i}")) for i in range(4))
        until(lambda: http.get("/status").json()["online_rows"] == sent, 60, "every rollout row stored")
        until(lambda: world.inference_version()["residual_adapters"][EDGE]["version"] >= 3, 120, "trained adapter")
        later = _act(client, demos[0])
        assert later.residual_version >= 3
        diff = np.abs(np.asarray(later.canonical) - np.asarray(later.base_canonical)).max(axis=0)
        assert diff.max() > 0  # the residual now acts ...
        assert set(np.flatnonzero(diff)) <= set(ResidualConfig().dims)  # ... on its dimensions only
        hb = until(lambda: tap.last if tap.last and tap.last.residual_versions.get(EDGE, 0) >= 3 else None, 10, "hb")
        assert hb.vlwa_version == 0 and "success_rate" in hb.stats

        # A new VLWA version: the edge relabels every stored row with it, warms the critic up, records it.
        rows_before = http.get("/status").json()
        publisher = _vlwa_publisher(world, tmp_path)
        blob = _policy_blob(tmp_path, seed=1)
        publisher.publish_blob(blob)
        st = until(lambda: (s := http.get("/status").json())["trained_against"] == 1 and s, 120, "refresh to v1")
        report = st["last_refresh"]
        assert report["mode"] == "relabel" and report["to"] == 1 and report["dropped"] == 0
        assert report["relabelled"] == rows_before["online_rows"] + rows_before["prior_rows"]
        assert st["refreshes"] == 1
        events = [e["kind"] for e in http.get("/audit", headers={"authorization": f"Bearer {TOKEN}"}).json()["events"]]
        assert "vlwa_changed" in events and "refreshed" in events
        assert 'tandem_edge_refreshes_total{mode="relabel"} 1.0' in http.get("/metrics").text
        # Warm-up: the actor does not move until the critic has had its updates.
        actor_updates = st["actor_updates"]
        replay_episode(client, world.session, demos[0], "ep-after")
        st = until(lambda: (s := http.get("/status").json())["warmup_left"] == 0 and s, 120, "warm-up done")
        until(lambda: http.get("/status").json()["actor_updates"] > actor_updates, 60, "actor resumed")
        # Publishing needs publish_every actor updates, and each rollout row buys only utd_ratio updates: keep
        # feeding episodes, as a running robot would, until an adapter trained against v1 comes out.
        v = None
        for i in range(8):
            try:
                v = until(
                    lambda: (a := world.inference_version()["residual_adapters"][EDGE])["trained_against"] == 1 and a,
                    30, "an adapter trained against v1",
                )  # fmt: skip
                break
            except AssertionError:
                replay_episode(client, world.session, demos[i % 2], f"ep-after-{i}")
        assert v is not None, "no adapter trained against v1 after 8 more episodes"
        assert v["version"] > later.residual_version
        edge.stop()
        log = edge.log_path.read_text()
        assert "refreshed" in log and TOKEN not in log and KEY not in log  # secrets never logged
    finally:
        tap.close()
        client.close()
        edge.stop()
        http.close()


def test_sigkill_restores_buffers_and_adapter_and_forwarded_episodes_wait_for_the_consumer(
    world: World, tmp_path: Path, until: Callable[..., Any]
) -> None:
    client = InferenceClient(world.inference_url)
    demos = sorted(world.demos.glob("*.mcap"))
    stream = redis.Redis.from_url(world.redis.url)
    stream.delete(STREAM, "tandem:episodes:forwarded")
    edge, http = world.edge(tmp_path / "edge", "edge-b1", td3=json.dumps({"warmup_updates": 10, "batch_size": 16}))
    try:
        replay_episode(client, world.session, demos[0], "ep-k1")
        send_summary(world.session, "ep-k1", demos[0].name, success=True)
        st = until(
            lambda: (s := http.get("/status").json())["last_checkpoint"]
            and s["last_checkpoint"]["online_rows"] == s["online_rows"] > 0 and s["forwarded"] == 1 and s,
            60, "rows checkpointed and the episode forwarded",
        )  # fmt: skip
        saved = st["last_checkpoint"]
        adapter = st["adapter_version"]
        edge.kill()
    finally:
        http.close()
    assert not edge.alive()
    # Restarted on the same data directory: buffers, counters and adapter come back from the checkpoint.
    edge2, http2 = world.edge(tmp_path / "edge", "edge-b2")
    try:
        st = http2.get("/status").json()
        assert (st["online_rows"], st["prior_rows"]) == (saved["online_rows"], saved["prior_rows"])
        assert st["adapter_version"] >= adapter and st["updates"] >= saved["updates"]
        assert world.inference_version()["residual_adapters"][EDGE]["version"] >= adapter
        events = http2.get("/audit", headers={"authorization": f"Bearer {TOKEN}"}).json()["events"]
        assert any(e["kind"] == "restored" for e in events)
        # Rollouts resume.
        replay_episode(client, world.session, demos[1], "ep-k2")
        until(lambda: http2.get("/status").json()["online_rows"] > saved["online_rows"], 60, "new rows after restart")
        # The central learner was never running: the forwarded episode waits in the stream for it.
        reply = stream.xreadgroup(GROUP, "central-0", {STREAM: ">"}, count=10)
        (entry_id, fields), *_ = reply[0][1]
        episode = parse_entry(fields)
        assert episode.summary.episode_id == "ep-k1" and episode.mcap == demos[0].read_bytes()
        assert [s.decisions for s in episode.segments] == [1]
        stream.xack(STREAM, GROUP, entry_id)
        assert stream.xpending(STREAM, GROUP)["pending"] == 0
    finally:
        edge2.stop()
        http2.close()
        client.close()


def _vlwa_publisher(world: World, tmp_path: Path) -> WeightPublisher:
    registry = WeightRegistry(redis.Redis.from_url(world.redis.url), KEY.encode())
    pub = WeightPublisher(world.session, registry, ArtifactStore(tmp_path / "central"), KEY.encode())
    pub.start()
    return pub


def _policy_blob(tmp_path: Path, seed: int) -> bytes:
    d = tmp_path / f"policy-{seed}"
    VLWAPolicy.random_init(seed=seed, version=f"seed-{seed}").save(d)
    return bundle(d)


def test_a_real_rollout_worker_feeds_the_edge_and_its_simulated_operator_takes_over_through_it(
    world: World, tmp_path: Path, until: Callable[..., Any]
) -> None:
    rollouts = tmp_path / "rollouts"
    stream = redis.Redis.from_url(world.redis.url)
    stream.delete(STREAM, "tandem:episodes:forwarded")
    edge, http = world.edge(tmp_path / "edge", "edge-c", recordings_dir=str(rollouts))
    worker = ServiceProcess(
        "services.sim_env",
        [
            "--node-id", "sim-0", "--edge-id", EDGE, "--inference-url", world.inference_url,
            "--data-dir", str(rollouts), "--num-envs", "1", "--episodes", "1", "--max-steps", "40", "--split", "stg",
            "--chunk-steps", "8", "--heartbeat-interval-s", "0.5", "--operator.enabled", "true",
            "--operator.api-url", str(http.base_url), "--operator.stall-decisions", "2",
        ],
        env=world.env(),
        log_path=world.root / "sim-0.log",
    ).start()  # fmt: skip
    try:
        record = until(lambda: (e := http.get("/episodes").json()) and e[-1], 180, "the worker's episode summary")
        assert record["summary"]["env_id"] == "sim-0.0" and record["summary"]["interventions"] >= 1
        assert record["segments"] and record["forwarded"]
        # The worker sends the summary, then releases a takeover the episode ended under.
        until(lambda: http.get("/envs").json()[0]["takeover"] is None, 30, "the operator's takeover released")
        (env,) = http.get("/envs").json()
        assert (env["env_id"], env["worker"], env["task"]) == ("sim-0.0", "sim-0", "cube_in_bin")
        until(lambda: not worker.alive(), 60, "the worker done with its one episode")

        def counted() -> tuple[dict[str, Any], dict[str, float]] | None:
            by_source = _metric_values(http.get("/metrics").text, "tandem_edge_transitions_total")
            st = http.get("/status").json()
            done = st["queued"] == 0 and st["online_rows"] == sum(by_source.values())
            return (st, by_source) if done else None

        # Every transition is a rollout row; the operator's are prior rows too.
        st, by_source = until(counted, 30, "every transition stored")
        assert by_source['source="intervention"'] >= 1 and st["prior_rows"] == by_source['source="intervention"']
        audit = http.get("/audit", headers={"authorization": f"Bearer {TOKEN}"}).json()["operator"]
        kinds = [(a["kind"], a["operator"], a["env_id"]) for a in audit]
        assert ("takeover", "sim-operator", "sim-0.0") in kinds
        entry = until(lambda: stream.xrange(STREAM), 30, "the forwarded episode")
        episode = parse_entry(entry[0][1])
        assert episode.mcap == (rollouts / record["summary"]["recording"]).read_bytes()
        assert [s.model_dump() for s in episode.segments] == record["segments"]
    finally:
        worker.stop()
        edge.stop()
        http.close()


def _metric_values(text: str, name: str) -> dict[str, float]:
    """label set -> value of one metric in a Prometheus exposition."""
    out: dict[str, float] = {}
    for line in text.splitlines():
        if line.startswith(name + "{"):
            labels, value = line[len(name) + 1 :].rsplit("} ", 1)
            out[labels] = float(value)
    return out
