"""Versioned weights through the real publisher, Zenoh router and redis-server: hot swap under load,
rollback, refusals that keep the current version, and residual adapters applied on top of the base chunk."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path

import httpx
import numpy as np
import torch
import zenoh

from shared.core.embodiments import get_embodiment
from shared.testing.weight_node import fake_checkpoint
from shared.vlwa import VLWAPolicy
from shared.vlwa.residual import ResidualActor, ResidualConfig, apply_residual, to_blob
from shared.weights.publisher import WeightPublisher
from shared.wire import codec, keys
from shared.wire.inference_client import MSGPACK, InferenceClient, build_request
from shared.wire.schemas.manifest import WeightManifest
from shared.wire.signing import sha256_bytes, sign, sign_announcement
from shared.wire.transport import publish
from tests.inference.conftest import KEY, LiveServer, random_state, random_views, wait_until


class Hammer:
    """Client threads sending /act back to back; records (client, sent_at, version, batch) of every answer."""

    def __init__(self, url: str, clients: int) -> None:
        self.url = url
        self.records: list[tuple[int, float, int, int]] = []
        self.errors: list[str] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._run, args=(i,), daemon=True) for i in range(clients)]

    def __enter__(self) -> Hammer:
        for t in self._threads:
            t.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=60)

    def _run(self, i: int) -> None:
        rng = np.random.default_rng(i)
        emb = ("arm7", "biarm", "human")[i % 3]
        req = build_request(
            embodiment=emb, instruction="pick", state=random_state(rng, emb), views=random_views(rng, emb)
        )
        body = codec.packb(req.model_dump(mode="python", exclude_none=True))
        with httpx.Client(base_url=self.url, timeout=60) as http:
            while not self._stop.is_set():
                sent = time.monotonic()
                try:
                    r = http.post("/act", content=body, headers={"content-type": MSGPACK})
                    r.raise_for_status()
                    rec = (i, sent, int(r.headers["x-tandem-model-version"]), int(r.headers["x-tandem-batch"]))
                except httpx.HTTPError as exc:
                    with self._lock:
                        self.errors.append(f"{type(exc).__name__}: {exc}")
                    continue
                with self._lock:
                    self.records.append(rec)

    def count(self) -> int:
        with self._lock:
            return len(self.records)


def served_version(server: LiveServer) -> int | None:
    return server.version()["model_version"]


def test_hot_swap_under_load_fails_no_request_and_never_mixes_versions(
    server: LiveServer, publisher: WeightPublisher, policy_blob: Callable[[int], bytes]
) -> None:
    blob = policy_blob(1)
    with Hammer(server.url, clients=6) as hammer:
        wait_until(lambda: hammer.count() >= 12, what="load before the swap")
        publisher.publish_blob(blob)
        wait_until(lambda: served_version(server) == 1, what="v1 served")
        swapped_at = time.monotonic()
        n = hammer.count()
        wait_until(lambda: hammer.count() >= n + 12, what="load after the swap")
    assert hammer.errors == []
    versions = {v for _, _, v, _ in hammer.records}
    assert versions == {0, 1}
    by_batch: dict[int, set[int]] = {}
    for _, _, v, batch in hammer.records:
        by_batch.setdefault(batch, set()).add(v)
    assert all(len(vs) == 1 for vs in by_batch.values())  # a batch never mixes versions
    for client in range(6):  # each client sees old then new, never back
        seen = [v for c, _, v, _ in sorted(hammer.records, key=lambda r: r[1]) if c == client]
        assert seen == sorted(seen)
    assert all(v == 1 for _, sent, v, _ in hammer.records if sent > swapped_at)
    info = server.version()
    assert info["source"] == "announced" and info["manifest"]["sha256"] == sha256_bytes(blob)
    assert server.metric("tandem_inference_served_version") == 1
    assert server.metric("tandem_inference_swaps_total", 'kind="vlwa"') == 1


def test_versions_move_forward_and_back_only_by_rollback(
    server: LiveServer, publisher: WeightPublisher, policy_blob: Callable[[int], bytes], zenoh_client
) -> None:
    a1 = publisher.publish_blob(policy_blob(1))
    wait_until(lambda: served_version(server) == 1)
    publisher.publish_blob(policy_blob(2))
    wait_until(lambda: served_version(server) == 2)
    publish(zenoh_client(), keys.WEIGHTS_ANNOUNCE, a1)  # a replay of the old announcement: stale, ignored
    follower = server.runtime.followers["vlwa"]
    wait_until(lambda: follower.counts["stale"] == 1, what="replay counted as stale")
    assert served_version(server) == 2
    publisher.rollback(1)
    wait_until(lambda: served_version(server) == 1, what="rolled back to v1")
    with InferenceClient(server.url) as client:
        rng = np.random.default_rng(0)
        r = client.act(
            embodiment="arm7", instruction="x", state=random_state(rng, "arm7"), views=random_views(rng, "arm7")
        )
    assert r.model_version == 1


def test_failed_and_corrupt_announcements_keep_the_current_version(
    server: LiveServer,
    publisher: WeightPublisher,
    policy_blob: Callable[[int], bytes],
    zenoh_client: Callable[[], zenoh.Session],
) -> None:
    a1 = publisher.publish_blob(policy_blob(1))
    wait_until(lambda: served_version(server) == 1)
    rogue = zenoh_client()
    good = policy_blob(2)
    m2 = sign(WeightManifest(version=2, sha256=sha256_bytes(good), size=len(good), created_at=datetime.now(UTC)), KEY)
    tampered = bytearray(good)
    tampered[len(good) // 2] ^= 0xFF
    # Signed manifest and announcement, but the bytes that arrive are not the ones it names.
    bad_bytes = a1.model_copy(update={"manifest": m2, "sequence": 50, "inline": bytes(tampered)})
    publish(rogue, keys.WEIGHTS_ANNOUNCE, sign_announcement(bad_bytes, KEY))
    # (one at a time: a newer announcement of the same lineage replaces one still waiting to be fetched)
    wait_until(
        lambda: server.metric("tandem_inference_weight_failures_total", 'kind="vlwa",outcome="refused_checksum"') == 1
    )
    # Signed with a key the node does not hold.
    forged = a1.model_copy(update={"manifest": sign(m2, b"evil"), "sequence": 51, "inline": good})
    publish(rogue, keys.WEIGHTS_ANNOUNCE, sign_announcement(forged, b"evil"))
    # Genuinely signed, but nobody serves the blob: the download fails.
    nowhere = a1.model_copy(update={"manifest": m2, "sequence": 52, "chunks": 1, "chunk_size": len(good)})
    publish(rogue, keys.WEIGHTS_ANNOUNCE, sign_announcement(nowhere, KEY))
    wait_until(
        lambda: server.metric("tandem_inference_weight_failures_total", 'kind="vlwa",outcome="refused_signature"') == 1
    )
    wait_until(
        lambda: server.metric("tandem_inference_weight_failures_total", 'kind="vlwa",outcome="fetch_failed"') == 1
    )
    # A genuine publish of bytes that verify but are not a policy checkpoint: the load fails.
    publisher.publish_blob(fake_checkpoint(10_000))
    wait_until(
        lambda: server.metric("tandem_inference_weight_failures_total", 'kind="vlwa",outcome="load_failed"') == 1
    )
    info = server.version()
    assert info["model_version"] == 1
    assert any("refused_checksum" in f for f in info["weight_failures"])
    assert any("load_failed" in f for f in info["weight_failures"])
    assert any("fetch_failed" in f for f in info["weight_failures"])
    publisher.publish_blob(policy_blob(3))  # and the next good version still gets through
    wait_until(lambda: served_version(server) == 3)


def test_a_residual_adapter_is_applied_on_top_of_the_base_chunk(
    server: LiveServer, adapter_publisher: WeightPublisher, reference_policy: VLWAPolicy
) -> None:
    actor = ResidualActor(ResidualConfig(hidden=(64,), bound=0.03))
    torch.manual_seed(0)
    torch.nn.init.normal_(actor.head.weight, std=0.5)
    adapter_publisher.publish_blob(to_blob(actor))
    wait_until(lambda: "edge-0" in server.version()["residual_adapters"], what="adapter loaded")
    rng = np.random.default_rng(5)
    state, views = random_state(rng, "arm7"), random_views(rng, "arm7")
    with InferenceClient(server.url) as client:
        fields = {"embodiment": "arm7", "instruction": "place", "state": state, "views": views, "seed": 3}
        plain = client.act(**fields)
        refined = client.act(**fields, residual_adapter="edge-0", return_embedding=True)
    assert plain.base_canonical is None and plain.residual_version is None
    assert refined.residual_version == 1 and refined.model_version == 0
    assert refined.base_canonical == plain.canonical  # same seed: the same base chunk
    emb = get_embodiment("arm7")
    canon_state = reference_policy.action_space.state(emb, state)[0]
    expected, _ = apply_residual(
        actor,
        np.array([refined.base_canonical], np.float32),
        np.array([refined.embedding], np.float32),
        canon_state[None],
        emb.mask[None].copy(),
    )
    np.testing.assert_allclose(refined.canonical, expected[0], atol=1e-5)
    delta = np.abs(np.array(refined.canonical) - np.array(refined.base_canonical))
    assert 0 < delta.max() <= 0.03 + 1e-6
    np.testing.assert_allclose(
        refined.native, reference_policy.action_space.native(emb, refined.canonical, state), atol=1e-5
    )
    assert server.metric("tandem_inference_swaps_total", 'kind="residual"') == 1


def test_a_checkpoint_serves_at_start_until_a_version_is_announced(
    make_server: Callable[..., LiveServer],
    publisher: WeightPublisher,
    policy_blob: Callable[[int], bytes],
    tmp_path: Path,
) -> None:
    checkpoint = VLWAPolicy.random_init(seed=9, version="5")
    checkpoint.save(tmp_path / "ckpt")
    server = make_server(checkpoint=tmp_path / "ckpt")
    info = server.version()
    assert (info["model_version"], info["source"], info["policy_label"]) == (5, "checkpoint", "5")
    rng = np.random.default_rng(6)
    state, views = random_state(rng, "human"), random_views(rng, "human")
    with InferenceClient(server.url) as client:
        r = client.act(embodiment="human", instruction="wave", state=state, views=views, seed=4)
    expected = checkpoint.act(views, "wave", state, "human", generator=torch.Generator().manual_seed(4))
    np.testing.assert_allclose(r.canonical, expected.canonical, atol=1e-5)
    assert r.model_version == 5
    publisher.publish_blob(policy_blob(1))
    wait_until(lambda: server.version()["source"] == "announced", what="the announced version replaced it")


def test_garbage_on_the_weight_keys_is_dropped_and_counted(
    server: LiveServer,
    publisher: WeightPublisher,
    policy_blob: Callable[[int], bytes],
    zenoh_client: Callable[[], zenoh.Session],
) -> None:
    rogue = zenoh_client()

    def dropped() -> float:
        return sum(
            float(line.rsplit(" ", 1)[1])
            for line in server.http.get("/metrics").text.splitlines()
            if line.startswith("tandem_messages_total") and "inference-test-0" in line and "dropped_" in line
        )

    before = dropped()
    rogue.put(keys.WEIGHTS_ANNOUNCE, b"\x00random bytes\xff")
    rogue.put(keys.adapter("edge-9"), codec.packb({"not": "an announcement"}))
    rogue.put(keys.WEIGHTS_ANNOUNCE, b"\xc1" * (1 << 20))
    wait_until(lambda: dropped() >= before + 3, what="three payloads dropped")
    publisher.publish_blob(policy_blob(1))  # the followers still follow
    wait_until(lambda: served_version(server) == 1)
