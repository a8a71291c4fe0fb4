"""A real Zenoh router (in-process) with two client sessions exchanging typed messages."""

import os
import queue
import time
from collections.abc import Callable

import numpy as np
import zenoh
from pydantic import BaseModel

from shared.wire import codec, keys
from shared.wire.schemas import NDArray
from shared.wire.transport import Presence, Subscription, publish, watch_presence


class Probe(BaseModel):
    name: str
    image: NDArray
    vector: NDArray


def _wait(cond: Callable[[], bool], timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.01)


def _publish_until_received(pub: zenoh.Session, key: str, msg: BaseModel, inbox: queue.Queue) -> object:
    """Routes take a moment to propagate through the router: publish until the first one arrives."""
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        publish(pub, key, msg)
        try:
            return inbox.get(timeout=0.1)
        except queue.Empty:
            continue
    raise AssertionError("message never arrived")


def test_typed_message_with_arrays_crosses_the_router(zenoh_client: Callable[[], zenoh.Session]) -> None:
    a, b = zenoh_client(), zenoh_client()
    inbox: queue.Queue = queue.Queue()
    sub = Subscription(b, "tandem/test/**", Probe, lambda m, k: inbox.put((m, k)))
    image = np.random.default_rng(0).integers(0, 255, (64, 192, 3), dtype=np.uint8)
    msg = Probe(name="x", image=image, vector=np.linspace(0, 1, 130, dtype=np.float32))
    got, key = _publish_until_received(a, "tandem/test/probe", msg, inbox)
    assert key == "tandem/test/probe"
    np.testing.assert_array_equal(got.image, image)
    assert got.vector.dtype == np.float32 and got.vector.shape == (130,)
    assert sub.counts["ok"] >= 1
    sub.close()


def test_large_payload_arrives_with_block(zenoh_client: Callable[[], zenoh.Session]) -> None:
    a, b = zenoh_client(), zenoh_client()
    inbox: queue.Queue = queue.Queue()
    Subscription(b, "tandem/big", Probe, lambda m, k: inbox.put(m))
    big = np.frombuffer(os.urandom(20 * 1024 * 1024), dtype=np.uint8)
    small = Probe(name="warm", image=np.zeros((1, 1, 3), np.uint8), vector=np.zeros(1, np.float32))
    _publish_until_received(a, "tandem/big", small, inbox)
    publish(a, "tandem/big", Probe(name="big", image=big.reshape(-1, 1, 1).repeat(3, 2)[:1000], vector=big))
    got = inbox.get(timeout=20)
    assert got.name == "big" and got.vector.nbytes == 20 * 1024 * 1024


def test_malformed_payloads_are_dropped_and_counted(zenoh_client: Callable[[], zenoh.Session]) -> None:
    a, b = zenoh_client(), zenoh_client()
    inbox: queue.Queue = queue.Queue()
    sub = Subscription(b, "tandem/test/*", Probe, lambda m, k: inbox.put(m), max_bytes=1_000_000)
    good = Probe(name="ok", image=np.zeros((2, 2, 3), np.uint8), vector=np.zeros(3, np.float32))
    _publish_until_received(a, "tandem/test/x", good, inbox)
    a.put("tandem/test/x", b"\xc1 not msgpack")  # garbage
    a.put("tandem/test/x", codec.packb({"name": 3}))  # wrong schema
    a.put("tandem/test/x", b"\x00" * 2_000_000)  # oversized
    publish(a, "tandem/test/x", good)  # and the subscriber still works afterwards
    assert inbox.get(timeout=10).name == "ok"
    _wait(lambda: sub.dropped == 3)
    assert sub.counts["dropped_malformed"] == 2 and sub.counts["dropped_oversized"] == 1


def test_handler_errors_do_not_kill_the_subscriber(zenoh_client: Callable[[], zenoh.Session]) -> None:
    a, b = zenoh_client(), zenoh_client()
    seen: list[str] = []

    def handler(m: Probe, _k: str) -> None:
        seen.append(m.name)
        if m.name == "boom":
            raise RuntimeError("handler bug")

    sub = Subscription(b, "tandem/h", Probe, handler)
    msg = Probe(name="boom", image=np.zeros((1, 1, 3), np.uint8), vector=np.zeros(1, np.float32))
    _wait(lambda: (publish(a, "tandem/h", msg), sub.counts["handler_error"] > 0)[1])
    publish(a, "tandem/h", msg.model_copy(update={"name": "fine"}))
    _wait(lambda: "fine" in seen)


def test_presence_tokens(zenoh_client: Callable[[], zenoh.Session]) -> None:
    a, b = zenoh_client(), zenoh_client()
    events: queue.Queue = queue.Queue()
    watcher = watch_presence(b, lambda role, node, alive: events.put((role, node, alive)))
    token = Presence(a, "inference", "inf-0")
    assert events.get(timeout=10) == ("inference", "inf-0", True)
    token.close()
    assert events.get(timeout=10) == ("inference", "inf-0", False)
    watcher.undeclare()
    assert keys.split_node_key(keys.alive("edge_actor", "e1")) == ("edge_actor", "e1")
