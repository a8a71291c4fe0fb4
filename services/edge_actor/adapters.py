"""Publishing the residual adapter: `WeightPublisher` with this edge's lineage, blobs inline.

Versions are the registry's (monotonic per lineage, in Redis), so they keep growing across restarts;
each manifest names the VLWA version the adapter was trained against (`trained_against`). The
inference service's adapter follower verifies and applies them.
"""

from __future__ import annotations

import logging
from pathlib import Path

import redis
import zenoh

from shared.vlwa.residual import ResidualActor, from_blob, to_blob
from shared.weights.artifacts import ArtifactStore, BlobNotFoundError, CorruptBlobError
from shared.weights.publisher import WeightPublisher
from shared.weights.registry import WeightRegistry
from shared.wire import keys
from shared.wire.schemas.manifest import DataSummary, WeightManifest

log = logging.getLogger(__name__)

INLINE_MAX_BYTES = 16 << 20


class AdapterPublication:
    def __init__(self, session: zenoh.Session, client: redis.Redis, store_dir: Path, key: bytes, edge_id: str) -> None:
        self.edge_id = edge_id
        self.registry = WeightRegistry(client, key)
        self.store = ArtifactStore(store_dir, writer=edge_id)
        self.publisher = WeightPublisher(
            session, self.registry, self.store, key, name=edge_id, kind="residual",
            announce_key=keys.adapter(edge_id), inline_max_bytes=INLINE_MAX_BYTES,
        )  # fmt: skip

    def start(self) -> WeightManifest | None:
        """Serve and re-announce the current version (if any); returns its manifest."""
        ann = self.publisher.start()
        return None if ann is None else ann.manifest

    def close(self) -> None:
        self.publisher.close()

    def current(self) -> WeightManifest | None:
        return self.registry.current_manifest(self.edge_id)

    def load(self, manifest: WeightManifest) -> ResidualActor | None:
        """The actor of a published version, from this edge's artifact store (None if the blob is gone)."""
        try:
            return from_blob(self.store.get(manifest.sha256))
        except (BlobNotFoundError, CorruptBlobError, ValueError) as exc:
            log.warning("adapter %s v%d cannot be restored: %s", self.edge_id, manifest.version, exc)
            return None

    def publish(
        self, actor: ResidualActor, trained_against: int | None, metrics: dict[str, float], data: DataSummary
    ) -> WeightManifest:
        candidate = self.publisher.add_candidate(
            to_blob(actor), data=data, metrics=metrics, trained_against=trained_against
        )
        return self.publisher.publish(candidate.version).manifest
