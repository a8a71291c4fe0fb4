"""Publishing versioned weights: blob to the artifact store, then the manifest to Redis, then the announcement.

The order is what makes a crash harmless. A blob is renamed into the store only once complete; the manifest
and the current pointer change together in one Redis transaction, and only for a blob already stored and
verified; the announcement goes out last and is signed (manifest and announcement), so a node refuses
anything else. A publisher killed between the Redis transaction and the announcement re-announces the
current version when it starts again (same sequence: nodes that have it ignore it).

The publisher also answers two queries: ``tandem/weights/blob/<sha>/<i>`` (chunk `i` of a blob it has
published, so nodes on other machines fetch without a shared disk) and its announce key (the current
announcement, so a node that starts late catches up).
"""

from __future__ import annotations

import logging
import math
import threading
from typing import Literal

import zenoh
from prometheus_client import Counter as PromCounter

from shared.weights.artifacts import ArtifactStore, BlobNotFoundError, CorruptBlobError
from shared.weights.registry import CurrentPointer, WeightRegistry
from shared.wire import codec, keys
from shared.wire.schemas.manifest import DataSummary, WeightAnnouncement, WeightManifest
from shared.wire.signing import sign_announcement
from shared.wire.transport import publish

log = logging.getLogger(__name__)

_SERVABLE = ("published", "superseded")

BYTES_SERVED = PromCounter("tandem_weight_bytes_served", "Weight-blob bytes served in chunks, by lineage", ["lineage"])


class WeightPublisher:
    """Publishes, announces, rolls back and serves the blobs of one lineage (`name`)."""

    def __init__(
        self,
        session: zenoh.Session,
        registry: WeightRegistry,
        store: ArtifactStore,
        key: bytes,
        *,
        name: str = "vlwa",
        kind: Literal["vlwa", "residual"] = "vlwa",
        announce_key: str = keys.WEIGHTS_ANNOUNCE,
        chunk_size: int = 1 << 20,
        inline_max_bytes: int = 0,
    ) -> None:
        if not key:
            raise ValueError("announcements are signed: set TANDEM_MANIFEST_KEY")
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be positive, got {chunk_size}")
        self.name = name
        self.kind = kind
        self.announce_key = announce_key
        self.chunk_size = chunk_size
        self.inline_max_bytes = inline_max_bytes
        self.registry = registry
        self.store = store
        self._session = session
        self._key = key
        # One change at a time, so announcements leave in sequence order.
        self._lock = threading.Lock()
        self._servable: set[str] = set()
        self._current: WeightAnnouncement | None = None
        self._queryables: list[zenoh.Queryable] = []
        self._served_lock = threading.Lock()
        self.served_bytes = 0
        """blob bytes served in chunks since this publisher was created"""

    def start(self) -> WeightAnnouncement | None:
        """Clean up after a crash, start serving, and re-announce the current version (if any)."""
        removed = self.store.clean_temp()
        if removed:
            log.warning("removed %d partial blob(s) left by an interrupted write", removed)
        for problem in self.registry.check(self.name, self.store):
            log.error("registry %s: %s", self.name, problem)
        self._servable = {m.sha256 for m in self.registry.versions(self.name) if m.status in _SERVABLE}
        self._queryables = [
            self._session.declare_queryable(keys.WEIGHTS_BLOB_ALL, self._serve_chunk),
            self._session.declare_queryable(self.announce_key, self._serve_current),
        ]
        with self._lock:
            manifest = self.registry.current_manifest(self.name)
            pointer = self.registry.current(self.name)
            if manifest is None or pointer is None:
                return None
            try:
                self.store.verify(manifest.sha256)
            except (BlobNotFoundError, CorruptBlobError) as exc:
                # Nodes keep what they serve; an operator rolls back or publishes anew.
                log.error("not re-announcing %s v%d: %s", self.name, manifest.version, exc)
                return None
            return self._announce(manifest, pointer)

    def close(self) -> None:
        for q in self._queryables:
            q.undeclare()
        self._queryables = []

    @property
    def current(self) -> WeightAnnouncement | None:
        """The last announcement sent (None before the first publish)."""
        return self._current

    def add_candidate(
        self,
        blob: bytes | memoryview,
        *,
        parent: int | None = None,
        data: DataSummary | None = None,
        metrics: dict[str, float] | None = None,
        trained_against: int | None = None,
    ) -> WeightManifest:
        """Store `blob` durably, then record it as a candidate (parent: the current version by default)."""
        sha = self.store.put(blob)
        if parent is None:
            pointer = self.registry.current(self.name)
            parent = None if pointer is None else pointer.version
        return self.registry.add_candidate(
            self.name,
            sha256=sha,
            size=len(blob),
            kind=self.kind,
            parent=parent,
            data=data,
            metrics=metrics,
            trained_against=trained_against,
        )

    def publish(self, version: int) -> WeightAnnouncement:
        """Make candidate `version` current and announce it."""
        return self._promote(version, "publish")

    def publish_blob(
        self, blob: bytes, *, data: DataSummary | None = None, metrics: dict[str, float] | None = None
    ) -> WeightAnnouncement:
        """`add_candidate` then `publish`: the whole publish of a fresh blob."""
        return self.publish(self.add_candidate(blob, data=data, metrics=metrics).version)

    def rollback(self, version: int) -> WeightAnnouncement:
        """Re-announce an older (superseded) version as current, under a new, higher sequence number."""
        return self._promote(version, "rollback")

    def reject(self, version: int, reason: str) -> WeightManifest:
        return self.registry.reject(self.name, version, reason)

    def _promote(self, version: int, reason: Literal["publish", "rollback"]) -> WeightAnnouncement:
        with self._lock:
            # Never point the registry at a blob that is missing or damaged on disk.
            self.store.verify(self.registry.get(self.name, version).sha256)
            manifest, pointer = self.registry.promote(self.name, version, reason)
            return self._announce(manifest, pointer)

    def _announce(self, manifest: WeightManifest, pointer: CurrentPointer) -> WeightAnnouncement:
        inline = self.store.get(manifest.sha256) if manifest.size <= self.inline_max_bytes else None
        ann = sign_announcement(
            WeightAnnouncement(
                manifest=manifest,
                sequence=pointer.sequence,
                reason=pointer.reason,
                chunk_size=self.chunk_size,
                chunks=math.ceil(manifest.size / self.chunk_size),
                inline=inline,
            ),
            self._key,
        )
        self._servable.add(manifest.sha256)
        self._current = ann
        publish(self._session, self.announce_key, ann)
        log.info("announced %s v%d (sequence %d, %s)", self.name, manifest.version, ann.sequence, ann.reason)
        return ann

    def _serve_current(self, query: zenoh.Query) -> None:
        ann = self._current
        if ann is not None:
            query.reply(self.announce_key, codec.encode(ann))

    def _serve_chunk(self, query: zenoh.Query) -> None:
        # Only literal chunk keys of blobs this lineage published; anything else gets no reply from us
        # (another publisher on the same session may hold that blob).
        parts = str(query.key_expr).split("/")
        if len(parts) != 5 or parts[3] not in self._servable or not parts[4].isdigit():
            return
        sha, index = parts[3], int(parts[4])
        try:
            data = self.store.read_range(sha, index * self.chunk_size, self.chunk_size)
        except BlobNotFoundError:
            query.reply_err(f"blob {sha} is gone from the store".encode())
            return
        if not data:
            query.reply_err(f"blob {sha} has no chunk {index}".encode())
            return
        query.reply(query.key_expr, data)
        with self._served_lock:
            self.served_bytes += len(data)
        BYTES_SERVED.labels(self.name).inc(len(data))
