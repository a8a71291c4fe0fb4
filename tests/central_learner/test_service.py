"""The central learner as a real process with real nodes: an inference service and an edge actor.

Versions published through the central learner reach both; a corrupted blob and a forged signature are
refused by both while the old version keeps serving; a rollback takes effect; forwarded episodes are
consumed exactly once across a SIGKILL of the central learner; admin routes need the token; no secret
reaches a log.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import httpx
import pytest
import redis
import zenoh

from deploy.zenoh_router import open_router
from services.edge_actor.forwarder import Forwarder
from shared.runtime.ports import free_port
from shared.runtime.processes import ServiceProcess
from shared.runtime.redis_server import RedisServer
from shared.wire import keys
from shared.wire.schemas.forwarding import GROUP, STREAM, InterventionSegment
from shared.wire.schemas.manifest import DataSummary, WeightAnnouncement, WeightManifest
from shared.wire.settings import ZenohSettings
from shared.wire.signing import sign, sign_announcement
from shared.wire.transport import open_session, publish
from tests.central_learner.conftest import ADMIN_TOKEN, KEY, CentralProcess, summary, wait_until

pytestmark = pytest.mark.slow

OPERATOR_TOKEN = "central-test-operator-token-9012"
HEARTBEAT_S = "0.2"


def _ok(http: httpx.Client, path: str) -> bool:
    try:
        return http.get(path).status_code == 200
    except httpx.TransportError:
        return False


@dataclass
class Nodes:
    root: Path
    endpoint: str
    redis: RedisServer
    session: zenoh.Session
    central: CentralProcess
    inference: ServiceProcess
    inference_http: httpx.Client
    edge: ServiceProcess
    edge_http: httpx.Client

    def served(self) -> tuple[int | None, int | None]:
        """(VLWA version the inference service serves, version the edge has synced to)."""
        inf = self.inference_http.get("/version").json()["model_version"]
        return inf, self.edge_http.get("/status").json()["trained_against"]

    def wait_served(self, version: int, timeout_s: float = 120.0) -> None:
        wait_until(lambda: self.served() == (version, version), timeout_s, f"both nodes serving v{version}")

    def metric(self, http: httpx.Client, name: str, labels: str) -> float:
        for line in http.get("/metrics").text.splitlines():
            if line.startswith(f"{name}{{") and all(part in line for part in labels.split(",")):
                return float(line.rsplit(" ", 1)[1])
        return 0.0


@pytest.fixture(scope="module")
def nodes(tmp_path_factory: pytest.TempPathFactory, base_policy: Path) -> Iterator[Nodes]:
    root = tmp_path_factory.mktemp("central-nodes")
    server = RedisServer(root / "redis").start()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router([endpoint])
    common = {"TANDEM_ZENOH_CONNECT": json.dumps([endpoint]), "TANDEM_MANIFEST_KEY": KEY, "OMP_NUM_THREADS": "1"}
    central = CentralProcess(
        root, endpoint, server.url, "central",
        TANDEM_CENTRAL_INITIAL_CHECKPOINT=str(base_policy), TANDEM_CENTRAL_OUTER_LOOP=json.dumps({"enabled": False}),
    ).start()  # fmt: skip
    inf_port, edge_port = free_port(), free_port()
    inference = ServiceProcess(
        "services.inference",
        env={
            **common, "TANDEM_INFERENCE_PORT": str(inf_port), "TANDEM_INFERENCE_NODE_ID": "inference-0",
            "TANDEM_INFERENCE_HEARTBEAT_INTERVAL_S": HEARTBEAT_S, "TANDEM_INFERENCE_WEIGHTS_RESYNC_S": "3600",
            "TANDEM_INFERENCE_DECODE_THREADS": "1",
        },
        log_path=root / "inference.log",
    ).start()  # fmt: skip
    inference_http = httpx.Client(base_url=f"http://127.0.0.1:{inf_port}", timeout=30)
    edge = ServiceProcess(
        "services.edge_actor",
        env={
            **common, "TANDEM_REDIS_URL": server.url, "TANDEM_OPERATOR_TOKEN": OPERATOR_TOKEN,
            "TANDEM_EDGE_NODE_ID": "edge-0", "TANDEM_EDGE_PORT": str(edge_port),
            "TANDEM_EDGE_DATA_DIR": str(root / "edge"), "TANDEM_EDGE_INFERENCE_URL": f"http://127.0.0.1:{inf_port}",
            "TANDEM_EDGE_HEARTBEAT_INTERVAL_S": HEARTBEAT_S, "TANDEM_EDGE_WEIGHTS_RESYNC_S": "3600",
        },
        log_path=root / "edge.log",
    ).start()  # fmt: skip
    edge_http = httpx.Client(base_url=f"http://127.0.0.1:{edge_port}", timeout=30)
    session = open_session(ZenohSettings(mode="client", connect=[endpoint]))
    try:
        inference.wait_until(lambda: _ok(inference_http, "/readyz"), 180, "inference ready")
        edge.wait_until(lambda: _ok(edge_http, "/readyz"), 180, "edge ready")
        world = Nodes(root, endpoint, server, session, central, inference, inference_http, edge, edge_http)
        world.wait_served(1)
        yield world
    finally:
        for http in (inference_http, edge_http):
            http.close()
        edge.stop()
        inference.stop()
        central.close()
        session.close()
        router.close()
        server.stop()


def test_a_published_version_reaches_the_inference_service_and_the_edge(
    nodes: Nodes, policy_blob: Callable[[int], bytes]
) -> None:
    svc = nodes.central
    version = svc.upload(policy_blob(11))
    t0 = time.time()
    pointer = svc.publish(version)
    nodes.wait_served(version)
    loaded_at = datetime.fromisoformat(nodes.inference_http.get("/version").json()["loaded_at"]).timestamp()
    # The dashboard's timeline has both swaps (from the nodes' heartbeats).
    both = {"inference/inference-0", "edge_actor/edge-0"}

    def synced() -> dict | None:
        timeline = svc.state()["nodes"]["timeline"]
        return next((e for e in timeline if e["sequence"] == pointer["sequence"] and both <= set(e["swaps"])), None)

    entry = wait_until(synced, 30, "both swaps on the timeline")
    swaps = entry["swaps"]
    print(
        f"\nsync of a {len(policy_blob(11)) / 1e6:.1f} MB VLWA: inference loaded {loaded_at - t0:.2f} s after the "
        f"publish call; timeline latencies (heartbeat {HEARTBEAT_S} s): inference "
        f"{swaps['inference/inference-0']['latency_s']:.2f} s, edge {swaps['edge_actor/edge-0']['latency_s']:.2f} s"
    )
    assert all(not s["joined"] and 0 <= s["latency_s"] < 30 for s in swaps.values())
    assert entry["version"] == version and entry["pending"] == []
    assert 'tandem_central_sync_seconds_count{role="inference"}' in svc.anonymous.get("/metrics").text


def _rogue_announcement(nodes: Nodes, blob: bytes, key: bytes) -> WeightAnnouncement:
    """A manifest for `blob` as the next version and sequence, signed with `key` (not announced yet)."""
    current = nodes.central.http.get("/admin/weights").json()
    version = max(m["version"] for m in current["versions"]) + 1
    manifest = sign(
        WeightManifest(
            version=version, parent=current["current"]["version"], sha256=hashlib.sha256(blob).hexdigest(),
            size=len(blob), created_at=datetime.now(UTC), data=DataSummary(), status="published",
        ),
        key,
    )  # fmt: skip
    chunk = 256 * 1024
    ann = WeightAnnouncement(
        manifest=manifest, sequence=current["current"]["sequence"] + 1, chunk_size=chunk,
        chunks=math.ceil(len(blob) / chunk),
    )  # fmt: skip
    return sign_announcement(ann, key)


def test_a_corrupted_blob_and_a_forged_signature_are_refused_and_the_old_version_keeps_serving(
    nodes: Nodes, policy_blob: Callable[[int], bytes]
) -> None:
    before = nodes.served()
    blob = policy_blob(12)
    chunk = 256 * 1024
    damaged = bytearray(blob)
    damaged[len(blob) // 2] ^= 0xFF  # one flipped byte, in transit or on a disk

    def serve_damaged(query: zenoh.Query) -> None:
        i = int(str(query.key_expr).rsplit("/", 1)[1])
        query.reply(query.key_expr, bytes(damaged[i * chunk : (i + 1) * chunk]))

    ann = _rogue_announcement(nodes, blob, KEY.encode())
    rogue = nodes.session.declare_queryable(f"tandem/weights/blob/{ann.manifest.sha256}/*", serve_damaged)
    try:
        publish(nodes.session, keys.WEIGHTS_ANNOUNCE, ann)
        outcome = 'outcome="refused_checksum"'
        wait_until(
            lambda: nodes.metric(nodes.inference_http, "tandem_inference_weight_failures_total", outcome)
            and nodes.metric(nodes.edge_http, "tandem_weight_sync_total", f"edge-0-vlwa,{outcome}"),
            60, "both nodes refused the damaged blob",
        )  # fmt: skip
    finally:
        rogue.undeclare()
    forged = _rogue_announcement(nodes, blob, b"not the manifest key")
    publish(nodes.session, keys.WEIGHTS_ANNOUNCE, forged)
    outcome = 'outcome="refused_signature"'
    wait_until(
        lambda: nodes.metric(nodes.inference_http, "tandem_inference_weight_failures_total", outcome)
        and nodes.metric(nodes.edge_http, "tandem_weight_sync_total", f"edge-0-vlwa,{outcome}"),
        30, "both nodes refused the forged announcement",
    )  # fmt: skip
    assert nodes.served() == before
    failures = nodes.inference_http.get("/version").json()["weight_failures"]
    assert any("refused_checksum" in f for f in failures) and any("refused_signature" in f for f in failures)
    # The next real publish still goes through (the refused version and sequence were never loaded).
    version = nodes.central.upload(blob)
    assert version == ann.manifest.version
    nodes.central.publish(version)
    nodes.wait_served(version)
    forged_on_timeline = [e for e in nodes.central.state()["nodes"]["timeline"] if e["sequence"] == forged.sequence]
    assert all(e["version"] == version for e in forged_on_timeline)  # only the real announcement counted


def test_a_rollback_takes_effect_on_both_nodes(nodes: Nodes, policy_blob: Callable[[int], bytes]) -> None:
    svc = nodes.central
    version = svc.upload(policy_blob(13))
    svc.publish(version)
    nodes.wait_served(version)
    anonymous = svc.anonymous.post(f"/admin/weights/{version - 1}/rollback")
    assert anonymous.status_code == 401
    r = svc.http.post(f"/admin/weights/{version - 1}/rollback")
    assert r.status_code == 200, r.text
    assert r.json()["reason"] == "rollback" and r.json()["version"] == version - 1
    nodes.wait_served(version - 1)
    before = svc.http.get("/admin/weights").json()["versions"]
    target = next(m for m in before if m["version"] == version - 1)
    assert nodes.inference_http.get("/version").json()["manifest"]["sha256"] == target["sha256"]
    latest = svc.state()["nodes"]["timeline"][0]
    assert (latest["version"], latest["reason"]) == (version - 1, "rollback")


def test_no_secret_appears_in_any_log(nodes: Nodes) -> None:
    nodes.central.anonymous.get("/admin/weights", headers={"Authorization": "Bearer wrong-token"})
    for log in nodes.root.glob("*.log"):
        text = log.read_text(errors="replace")
        for secret in (KEY, ADMIN_TOKEN, OPERATOR_TOKEN):
            assert secret not in text, f"{secret[:6]}... in {log.name}"


# ----- intake across a SIGKILL of the central learner ------------------------------------------------------


def test_forwarded_episodes_are_consumed_exactly_once_across_a_sigkill(
    central: Callable[..., CentralProcess], demos: list[Path], base_policy: Path, tmp_path: Path,
    redis_server: RedisServer,
) -> None:  # fmt: skip
    client = redis.Redis.from_url(redis_server.url)
    loop = {"every_successes": 3, "every_minutes": None, "check_interval_s": 0.2}
    env = {"TANDEM_CENTRAL_INITIAL_CHECKPOINT": str(base_policy), "TANDEM_CENTRAL_OUTER_LOOP": json.dumps(loop)}
    svc = central("central-1", **env).start()
    # The edge's own forwarder (outbox, exactly-once add) sends the episodes.
    forwarder = Forwarder(client, tmp_path / "outbox", demos[0].parent, retry_s=0.1).start()

    def forward(i: int) -> None:
        name = demos[i % len(demos)].name
        forwarder.submit(
            summary(f"ep-{i}", success=True, recording=name),
            True,
            [InterventionSegment(start_step=0, end_step=8, decisions=1)],
        )

    try:
        for i in range(4):
            forward(i)
        wait_until(lambda: svc.state()["dataset"]["episodes"] == 4, 60, "four episodes stored")
        for i in range(4, 8):
            forward(i)
        wait_until(lambda: forwarder.pending == 0, 30, "all forwarded")
        svc.process.kill()  # SIGKILL, wherever it is (storing, acknowledging, fine-tuning)
        # One more entry delivered to the dead consumer but never acknowledged.
        forward(8)
        wait_until(lambda: forwarder.pending == 0, 30, "the ninth forwarded")
        client.xreadgroup(GROUP, "central-0", {STREAM: ">"}, count=1)
    finally:
        forwarder.close()
    again = central("central-2", **env).start()

    def drained() -> dict | None:
        state = again.state()
        done = state["dataset"]["episodes"] == 9 and client.xpending(STREAM, GROUP)["pending"] == 0
        return state if done else None

    stored = wait_until(drained, 90, "every episode stored and acknowledged after the restart")
    files = sorted(p.name for p in (again.data_dir / "episodes").glob("*.mcap"))
    assert files == sorted(f"ep-{i}.mcap" for i in range(9))
    records = [json.loads(p.read_text()) for p in (again.data_dir / "episodes").glob("*.json")]
    assert sorted(r["index"] for r in records) == list(range(1, 10))  # each stored once
    listed = again.anonymous.get("/api/episodes", params={"edge_id": records[0]["edge_id"]}).json()
    assert sorted(e["episode_id"] for e in listed) == sorted(f"ep-{i}" for i in range(9))
    assert [e["index"] for e in listed] == list(range(1, 10))  # oldest first
    assert again.anonymous.get("/api/episodes", params={"edge_id": "no-such-edge"}).json() == []

    # The outer loop counted each episode towards exactly one round (an interrupted round counts none).
    def settled() -> dict | None:
        loop_state = again.state()["outer_loop"]
        idle = loop_state["phase"] == "idle" and loop_state["new_successes"] < loop_state["every_successes"]
        return loop_state if idle else None

    loop_state = wait_until(settled, 300, "the outer loop idle with no round due")
    counted = sum(r["new_successes"] for r in loop_state["history"] if r["outcome"] != "skipped")
    assert counted + loop_state["new_successes"] == 9
    assert stored["dataset"]["successes"] == 9
    statuses = [m["status"] for m in again.http.get("/admin/weights").json()["versions"]]
    assert "candidate" not in statuses  # a round cut short by the SIGKILL left none behind
