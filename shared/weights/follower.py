"""The node side of weight sync: follow announcements, fetch and verify blobs, hand them over to load.

`WeightFollower` subscribes to an announce key (`keys.WEIGHTS_ANNOUNCE` for the VLWA, `keys.ADAPTERS_ALL`
for residual adapters). For each announcement it checks, in this order and before fetching anything:

1. the HMAC signatures of the announcement and its manifest (`shared.wire.signing`): unsigned or bad -> refused;
2. the kind (and for adapters, that the key names the manifest's lineage);
3. the sequence: not above the last loaded one of that lineage -> ignored (stale or duplicate); a
   ``publish`` whose version is not newer than the loaded one -> refused (only a rollback moves back).

It then gets the blob (inline in the announcement, from a shared artifact store when configured and
present there, else in chunks from the publisher's Zenoh queryable), checks size and sha256 against the
manifest, and calls ``on_weights(manifest, blob)`` (load into a standby copy and swap there). Only when that
returns does the lineage's loaded version move (then ``on_loaded(Loaded)``, for reporting); a failed fetch,
check or load keeps the current one and is counted, logged and passed to ``on_failure(outcome, message)``.
At start (and every `resync_interval_s`) it asks the announce key for the current announcement, so a node
that starts late, or missed an announcement, catches up.

Announcements arrive on Zenoh's callback thread; fetching and loading run on one worker thread of the
follower's own, one announcement at a time. When newer announcements arrive during a fetch, only the newest
per lineage is processed next.
"""

from __future__ import annotations

import hashlib
import logging
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import zenoh
from prometheus_client import Counter as PromCounter

from shared.weights.artifacts import ArtifactStore, BlobNotFoundError, CorruptBlobError
from shared.wire import codec, keys
from shared.wire.schemas.manifest import WeightAnnouncement, WeightManifest
from shared.wire.signing import SignatureError, verify_announcement
from shared.wire.transport import Subscription

log = logging.getLogger(__name__)

SYNC_EVENTS = PromCounter(
    "tandem_weight_sync", "Weight announcements handled by a node, by follower and outcome", ["follower", "outcome"]
)

Via = Literal["announce", "query"]


class FetchError(RuntimeError):
    """A blob that could not be fetched completely."""


class ChecksumError(FetchError):
    """A blob whose size or sha256 does not match its manifest."""


@dataclass(frozen=True)
class Loaded:
    """A version this node has verified and loaded."""

    manifest: WeightManifest
    sequence: int
    reason: Literal["publish", "rollback"]
    via: Via
    source: Literal["inline", "store", "zenoh"]
    loaded_at: float


@dataclass(frozen=True)
class FollowerConfig:
    """How a follower fetches."""

    window: int = 8
    """chunk requests in flight at once"""
    chunk_timeout_s: float = 10.0
    """how long one chunk request may take"""
    chunk_retries: int = 2
    """extra tries per chunk before the fetch fails"""
    max_bytes_per_s: float | None = None
    """fetch chunks no faster than this (None: as fast as they come). A node that serves while it fetches
    (inference) spreads the transfer's CPU over many batches instead of stalling one"""
    query_timeout_s: float = 5.0
    """how long the catch-up query waits for the current announcement"""
    resync_interval_s: float | None = 30.0
    """ask for the current announcement this often (None: only at start)"""


class WeightFollower:
    """Follows one announce key; see the module docstring for the checks and the threading."""

    def __init__(
        self,
        session: zenoh.Session,
        key: bytes,
        on_weights: Callable[[WeightManifest, bytes], None],
        *,
        key_expr: str = keys.WEIGHTS_ANNOUNCE,
        kind: Literal["vlwa", "residual"] = "vlwa",
        store: ArtifactStore | None = None,
        config: FollowerConfig | None = None,
        on_loaded: Callable[[Loaded], None] | None = None,
        on_progress: Callable[[WeightManifest, int, int], None] | None = None,
        on_failure: Callable[[str, str], None] | None = None,
        name: str = "weights",
    ) -> None:
        if not key:
            raise ValueError("a follower verifies signatures: set TANDEM_MANIFEST_KEY")
        self.key_expr = key_expr
        self.kind = kind
        self.name = name
        self.config = config or FollowerConfig()
        self._session = session
        self._key = key
        self._on_weights = on_weights
        self._on_loaded = on_loaded
        self._on_progress = on_progress
        self._on_failure = on_failure
        self._store = store
        self._cond = threading.Condition()
        self._pending: dict[str, tuple[WeightAnnouncement, Via]] = {}
        self._loaded: dict[str, Loaded] = {}
        self._counts: Counter[str] = Counter()
        self._closed = False
        self._sub: Subscription[WeightAnnouncement] | None = None
        self._thread: threading.Thread | None = None
        self.last_error: str | None = None

    def start(self) -> WeightFollower:
        """Subscribe, then ask for the current announcement (returns once that query is answered)."""
        self._sub = Subscription(
            self._session, self.key_expr, WeightAnnouncement, self._on_announcement, name=f"{self.name}-announce"
        )
        self._thread = threading.Thread(target=self._run, name=f"{self.name}-follower", daemon=True)
        self._thread.start()
        self.catch_up()
        return self

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if self._sub is not None:
            self._sub.close()
        if self._thread is not None:
            self._thread.join(timeout=self.config.chunk_timeout_s + 5)

    def loaded(self, lineage: str = "vlwa") -> Loaded | None:
        """The last version of `lineage` this node verified and loaded."""
        with self._cond:
            return self._loaded.get(lineage)

    @property
    def counts(self) -> Counter[str]:
        """Outcomes so far: loaded, refused_* (signature, kind, key, backwards, checksum, malformed), stale,
        duplicate, fetch_failed, load_failed."""
        with self._cond:
            return Counter(self._counts)

    def catch_up(self) -> int:
        """Ask the announce key for its current announcement(s); returns how many replies came back."""
        replies = 0
        for reply in self._session.get(self.key_expr, timeout=self.config.query_timeout_s):
            if reply.ok is None:
                continue
            replies += 1
            try:
                ann = codec.decode(reply.ok.payload.to_bytes(), WeightAnnouncement)
            except codec.DecodeError as exc:
                self._fail("refused_malformed", f"catch-up reply on {reply.ok.key_expr}: {exc}")
                continue
            self._offer(ann, str(reply.ok.key_expr), "query")
        return replies

    # Intake (Zenoh threads) -----------------------------------------------------------------------------

    def _on_announcement(self, ann: WeightAnnouncement, key: str) -> None:
        self._offer(ann, key, "announce")

    def _offer(self, ann: WeightAnnouncement, key: str, via: Via) -> None:
        m = ann.manifest
        what = f"{m.name} v{m.version} (sequence {ann.sequence}) on {key}"
        try:
            verify_announcement(ann, self._key)
        except SignatureError as exc:
            self._fail("refused_signature", f"{what}: {exc}")
            return
        if m.kind != self.kind:
            self._fail("refused_kind", f"{what}: a {m.kind} manifest where {self.kind} was expected")
            return
        if self.kind == "residual" and key != keys.adapter(m.name):
            self._fail("refused_key", f"{what}: adapter {m.name} announced on another adapter's key")
            return
        with self._cond:
            loaded = self._loaded.get(m.name)
            pending = self._pending.get(m.name)
            if loaded is not None and ann.sequence <= loaded.sequence:
                self._count("stale" if ann.sequence < loaded.sequence else "duplicate")
                return
            if pending is not None and ann.sequence <= pending[0].sequence:
                self._count("duplicate")
                return
            self._pending[m.name] = (ann, via)
            self._cond.notify_all()

    # Worker -----------------------------------------------------------------------------------------------

    def _run(self) -> None:
        next_resync = self._next_resync()
        while True:
            with self._cond:
                while not self._pending and not self._closed:
                    timeout = None if next_resync is None else max(0.0, next_resync - time.monotonic())
                    if not self._cond.wait(timeout) and next_resync is not None:
                        break  # time for a resync
                if self._closed:
                    return
                job = self._pending.pop(next(iter(self._pending))) if self._pending else None
            if job is None:
                self._resync()
                next_resync = self._next_resync()
                continue
            try:
                self._process(*job)
            except Exception as exc:  # a hook's bug must not stop the follower
                log.exception("%s: processing an announcement failed", self.name)
                self._fail("error", f"{type(exc).__name__}: {exc}")

    def _next_resync(self) -> float | None:
        interval = self.config.resync_interval_s
        return None if interval is None else time.monotonic() + interval

    def _resync(self) -> None:
        try:
            self.catch_up()
        except zenoh.ZError as exc:
            log.warning("%s: resync query failed: %s", self.name, exc)

    def _process(self, ann: WeightAnnouncement, via: Via) -> None:
        m = ann.manifest
        what = f"{m.name} v{m.version} (sequence {ann.sequence})"
        with self._cond:
            loaded = self._loaded.get(m.name)
        if loaded is not None and ann.sequence <= loaded.sequence:
            self._count("stale")
            return
        if loaded is not None and ann.reason == "publish" and m.version <= loaded.manifest.version:
            self._fail("refused_backwards", f"{what}: a publish not newer than the loaded v{loaded.manifest.version}")
            return
        try:
            blob, source = self._fetch(ann)
        except ChecksumError as exc:
            self._fail("refused_checksum", f"{what}: {exc}")
            return
        except FetchError as exc:
            self._fail("fetch_failed", f"{what}: {exc}")
            return
        try:
            self._on_weights(m, blob)
        except Exception as exc:
            log.exception("%s: loading %s failed", self.name, what)
            self._fail("load_failed", f"{what}: {type(exc).__name__}: {exc}")
            return
        loaded = Loaded(m, ann.sequence, ann.reason, via, source, time.time())
        with self._cond:
            self._loaded[m.name] = loaded
        self._count("loaded")
        log.info("%s: loaded %s from %s (%s)", self.name, what, source, ann.reason)
        if self._on_loaded is not None:
            self._on_loaded(loaded)

    def _fetch(self, ann: WeightAnnouncement) -> tuple[bytes, Literal["inline", "store", "zenoh"]]:
        m = ann.manifest
        if ann.inline is not None:
            return _checked(ann.inline, m), "inline"
        if self._store is not None:
            try:
                return _checked(self._store.get(m.sha256), m), "store"
            except BlobNotFoundError:
                pass  # not on the shared volume (yet): fetch over Zenoh
            except CorruptBlobError as exc:
                log.warning("%s: %s; fetching over Zenoh instead", self.name, exc)
        return _checked(self._fetch_chunks(ann), m), "zenoh"

    def _fetch_chunks(self, ann: WeightAnnouncement) -> bytes:
        m, size = ann.manifest, ann.manifest.size
        if ann.chunks != -(-size // ann.chunk_size):
            raise FetchError(f"{ann.chunks} chunks of {ann.chunk_size} bytes cannot hold {size} bytes")
        parts: list[bytes] = [b""] * ann.chunks
        in_flight: deque[tuple[int, int, zenoh.Handler]] = deque()
        next_chunk = done = 0
        started = time.monotonic()
        rate = self.config.max_bytes_per_s
        while done < ann.chunks:
            while next_chunk < ann.chunks and len(in_flight) < self.config.window:
                due = 0.0 if rate is None else started + next_chunk * ann.chunk_size / rate - time.monotonic()
                if due > 0:
                    if in_flight:
                        break  # take what is in flight first
                    with self._cond:
                        if self._cond.wait_for(lambda: self._closed, due):
                            raise FetchError("follower closed during the fetch")
                in_flight.append((next_chunk, 0, self._request(m.sha256, next_chunk)))
                next_chunk += 1
            index, attempt, handler = in_flight.popleft()
            start = index * ann.chunk_size
            expected = min(ann.chunk_size, size - start)
            data, error = _first_ok(handler)
            if data is not None and len(data) != expected:
                data, error = None, f"{len(data)} bytes where {expected} were expected"
            if data is None:
                if attempt >= self.config.chunk_retries:
                    raise FetchError(f"chunk {index}/{ann.chunks} of {m.sha256[:12]}: {error}")
                in_flight.appendleft((index, attempt + 1, self._request(m.sha256, index)))
                continue
            parts[index] = data
            done += 1
            if self._on_progress is not None:
                self._on_progress(m, done, ann.chunks)
        return b"".join(parts)

    def _request(self, sha256: str, index: int) -> zenoh.Handler:
        # BLOCK (get's default, stated so it stays): a dropped chunk request would cost a whole chunk timeout.
        return self._session.get(
            keys.weights_blob(sha256, index),
            timeout=self.config.chunk_timeout_s,
            congestion_control=zenoh.CongestionControl.BLOCK,
        )

    # Bookkeeping ------------------------------------------------------------------------------------------

    def _count(self, outcome: str) -> None:
        with self._cond:
            self._counts[outcome] += 1
        SYNC_EVENTS.labels(self.name, outcome).inc()

    def _fail(self, outcome: str, message: str) -> None:
        log.warning("%s: %s: %s", self.name, outcome, message)
        self.last_error = f"{outcome}: {message}"
        self._count(outcome)
        if self._on_failure is not None:
            self._on_failure(outcome, message)


def _first_ok(handler: zenoh.Handler) -> tuple[bytes | None, str]:
    """The first successful reply to a get, or (None, why not)."""
    error = "no reply (publisher gone, or it does not serve this blob)"
    for reply in handler:
        if reply.ok is not None:
            return reply.ok.payload.to_bytes(), ""
        error = f"error reply: {reply.err.payload.to_bytes()[:200].decode(errors='replace')}"
    return None, error


def _checked(blob: bytes, manifest: WeightManifest) -> bytes:
    if len(blob) != manifest.size:
        raise ChecksumError(f"blob of {len(blob)} bytes where the manifest says {manifest.size}")
    actual = hashlib.sha256(blob).hexdigest()
    if actual != manifest.sha256:
        raise ChecksumError(f"blob hashes to {actual}, not the manifest's {manifest.sha256}")
    return blob
