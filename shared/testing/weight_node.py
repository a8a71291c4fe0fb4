"""A stand-in node for tests and benchmarks: follows weight announcements and loads what it gets.

python -m shared.testing.weight_node --connect tcp/127.0.0.1:7447 --events node.jsonl

It does what a node does with a new version: fetch, verify (`WeightFollower`), unpack the bundle and load
every safetensors file into numpy arrays. Each thing that happens is one JSON line in `--events`:
``ready`` (subscribed and caught up), ``loaded`` (version, sequence, via, source, wall time ``t``, tensor
count) and ``failure`` (outcome, message). The HMAC key comes from ``TANDEM_MANIFEST_KEY``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import safetensors.numpy

from shared.weights.artifacts import ArtifactStore, bundle_files, read_bundle
from shared.weights.follower import FollowerConfig, Loaded, WeightFollower
from shared.wire.schemas.manifest import WeightManifest
from shared.wire.settings import ZenohSettings
from shared.wire.transport import open_session


class EventLog:
    """Append-only JSON lines, flushed per event so another process can wait on them."""

    def __init__(self, path: Path) -> None:
        self._path = Path(path)
        self._lock = threading.Lock()

    def write(self, event: str, **fields: Any) -> None:
        line = json.dumps({"event": event, "t": time.time(), **fields}) + "\n"
        with self._lock, self._path.open("a", encoding="utf-8") as f:
            f.write(line)


def fake_checkpoint(size: int, seed: int = 0) -> bytes:
    """A bundled checkpoint directory: one safetensors file of about `size` bytes plus a JSON config."""
    weights = np.random.default_rng(seed).standard_normal(max(1, size // 4), dtype=np.float32)
    config = json.dumps({"seed": seed}).encode()
    return bundle_files({"model.safetensors": safetensors.numpy.save({"w": weights}), "config.json": config})


def read_events(path: Path) -> list[dict[str, Any]]:
    """The events a node has written so far (a line still being written is skipped)."""
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        return []
    events = []
    for line in lines:
        try:
            events.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return events


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--connect", required=True, help="Zenoh router endpoint")
    parser.add_argument("--events", type=Path, required=True, help="JSON-lines file to append events to")
    parser.add_argument("--store", type=Path, help="shared artifact store to read blobs from first")
    parser.add_argument("--resync-s", type=float, default=None, help="re-ask for the current version this often")
    parser.add_argument("--chunk-timeout-s", type=float, default=5.0)
    parser.add_argument("--window", type=int, default=FollowerConfig.window, help="chunk requests in flight")
    args = parser.parse_args(argv)

    key = os.environ.get("TANDEM_MANIFEST_KEY", "").encode()
    events = EventLog(args.events)
    tensors: dict[str, int] = {}

    def load(manifest: WeightManifest, blob: bytes) -> None:
        arrays = {}
        for rel, data in read_bundle(blob, check_files=False).items():  # the follower checked the whole blob
            if rel.endswith(".safetensors"):
                arrays.update({f"{rel}:{k}": v for k, v in safetensors.numpy.load(data).items()})
        tensors[manifest.sha256] = len(arrays)

    def loaded(info: Loaded) -> None:
        m = info.manifest
        events.write(
            "loaded", version=m.version, sequence=info.sequence, sha256=m.sha256, reason=info.reason, via=info.via,
            source=info.source, tensors=tensors.pop(m.sha256, 0), t_loaded=info.loaded_at,
        )  # fmt: skip

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    session = open_session(ZenohSettings(mode="client", connect=[args.connect]))
    follower = WeightFollower(
        session,
        key,
        load,
        store=None if args.store is None else ArtifactStore(args.store),
        config=FollowerConfig(
            window=args.window, chunk_timeout_s=args.chunk_timeout_s, resync_interval_s=args.resync_s
        ),
        on_loaded=loaded,
        on_failure=lambda outcome, message: events.write("failure", outcome=outcome, message=message),
        name=f"node-{os.getpid()}",
    )
    follower.start()
    events.write("ready", pid=os.getpid())
    stop.wait()
    follower.close()
    session.close()


if __name__ == "__main__":
    main()
