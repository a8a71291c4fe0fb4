"""Intake of forwarded episodes: the Redis Stream consumer and the durable episode store behind it.

Edges add one entry per episode worth learning from to `STREAM` (see `shared.wire.schemas.forwarding`). The
central learner reads them as consumer `<node_id>` of group `GROUP` and, for each entry:

1. stores the MCAP recording under ``<data_dir>/episodes/<episode_id>.mcap`` (temporary file, fsync,
   checked to be a readable episode, rename, directory fsync), then its `StoredEpisode` record beside
   it (``.json``, written the same way): the record is the commit point;
2. only then acknowledges the entry (XACK).

Exactly once: the store is idempotent by episode id (an entry whose record exists is acknowledged and
counted as a duplicate, never stored twice), and on start the consumer first re-reads the entries it had
been delivered but not acknowledged (a crash between 1 and 2), then claims entries other consumers left
pending longer than `claim_idle_ms` (a consumer that died for good). Entries that cannot be used (an
undecodable payload, a recording that is not a readable episode) are acknowledged and copied to
`DEAD_LETTERS` with the reason, so one bad entry never blocks the stream.
"""

from __future__ import annotations

import logging
import threading
import uuid
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path

import redis
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from services.central_learner.metrics import Metrics
from shared.core.durable import fsync_dir, write_synced
from shared.recording import EpisodeReadError, read_episode
from shared.wire import codec
from shared.wire.schemas.common import Id
from shared.wire.schemas.forwarding import GROUP, STREAM, ForwardedEpisode, InterventionSegment, parse_entry
from shared.wire.schemas.transition import EpisodeSummary
from shared.wire.signing import sha256_bytes

log = logging.getLogger(__name__)

DEAD_LETTERS = "tandem:episodes:dead"
"""Stream of entries the central learner could not use: original id, episode id (if known), reason."""

_READ_COUNT = 16


class InvalidEpisodeError(ValueError):
    """A forwarded episode that cannot enter the dataset (the message says why)."""


class StoredEpisode(BaseModel):
    """The record of one stored episode (``<episode_id>.json`` next to its ``.mcap``)."""

    model_config = ConfigDict(frozen=True)

    index: int = Field(ge=1, description="order of arrival at the central learner (1, 2, ...)")
    episode_id: Id
    edge_id: Id
    success: bool
    labelled: bool
    segments: list[InterventionSegment]
    summary: EpisodeSummary
    file: str = Field(description="the MCAP file's name in the episodes directory")
    sha256: str
    size: int = Field(ge=0)
    num_steps: int = Field(ge=0)
    stream_id: str
    stored_at: datetime

    @property
    def intervention_steps(self) -> int:
        return sum(s.end_step - s.start_step for s in self.segments)


class EpisodeStore:
    """Stored episodes on disk, idempotent by episode id. One writer (the intake thread) at a time."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self._tmp = self.root / ".tmp"
        self._tmp.mkdir(parents=True, exist_ok=True)
        for leftover in self._tmp.iterdir():  # a crash mid-write; the entry is still pending
            leftover.unlink(missing_ok=True)
        self._lock = threading.Lock()
        self._records: dict[str, StoredEpisode] = {}
        for path in sorted(self.root.glob("*.json")):
            try:
                record = StoredEpisode.model_validate_json(path.read_bytes())
            except (OSError, ValidationError) as exc:
                raise RuntimeError(f"{path}: not a stored-episode record: {exc}") from None
            self._records[record.episode_id] = record

    def __len__(self) -> int:
        with self._lock:
            return len(self._records)

    def __contains__(self, episode_id: str) -> bool:
        with self._lock:
            return episode_id in self._records

    def records(self) -> list[StoredEpisode]:
        """Every stored episode, in arrival order."""
        with self._lock:
            return sorted(self._records.values(), key=lambda r: r.index)

    def path(self, record: StoredEpisode) -> Path:
        return self.root / record.file

    def store(self, episode: ForwardedEpisode, stream_id: str) -> StoredEpisode | None:
        """Store `episode` durably; None when it was stored before (a redelivered entry)."""
        episode_id = episode.summary.episode_id
        if episode_id in self:
            return None
        data = self._recording(episode)
        tmp = self._tmp / f"{episode_id}.{uuid.uuid4().hex}.mcap"
        try:
            write_synced(tmp, data)
            try:
                parsed = read_episode(tmp, images=False)
            except EpisodeReadError as exc:
                raise InvalidEpisodeError(
                    f"episode {episode_id}: recording is not a readable episode: {exc.reason}"
                ) from None
            final = self.root / f"{episode_id}.mcap"
            tmp.replace(final)
        finally:
            tmp.unlink(missing_ok=True)
        with self._lock:
            index = max((r.index for r in self._records.values()), default=0) + 1
        record = StoredEpisode(
            index=index, episode_id=episode_id, edge_id=episode.edge_id, success=episode.success,
            labelled=episode.labelled, segments=episode.segments, summary=episode.summary, file=final.name,
            sha256=sha256_bytes(bytes(data)), size=len(data), num_steps=parsed.num_steps, stream_id=stream_id,
            stored_at=datetime.now(UTC),
        )  # fmt: skip
        meta_tmp = self._tmp / f"{episode_id}.{uuid.uuid4().hex}.json"
        write_synced(meta_tmp, record.model_dump_json().encode())
        meta_tmp.replace(self.root / f"{episode_id}.json")  # the commit point
        fsync_dir(self.root)
        with self._lock:
            self._records[episode_id] = record
        return record

    @staticmethod
    def _recording(episode: ForwardedEpisode) -> bytes | memoryview:
        if episode.mcap is not None:
            return episode.mcap
        assert episode.path is not None  # the model requires exactly one
        try:
            return Path(episode.path).read_bytes()
        except OSError as exc:
            raise InvalidEpisodeError(
                f"episode {episode.summary.episode_id}: recording {episode.path} cannot be read: {exc}"
            ) from None


def ensure_group(client: redis.Redis) -> None:
    """The consumer group at the stream's start (id 0), unless it exists (the edges create it too)."""
    try:
        client.xgroup_create(STREAM, GROUP, id="0", mkstream=True)
    except redis.ResponseError as exc:
        if "BUSYGROUP" not in str(exc):
            raise


class EpisodeIntake:
    """The consumer thread: read, store, acknowledge; see the module docstring for the guarantees."""

    def __init__(
        self,
        client: redis.Redis,
        store: EpisodeStore,
        consumer: str,
        metrics: Metrics,
        *,
        block_ms: int = 1000,
        claim_idle_ms: int = 60_000,
        retry_s: float = 1.0,
        on_stored: Callable[[StoredEpisode], None] | None = None,
    ) -> None:
        self._redis = client
        self.store = store
        self.consumer = consumer
        self._metrics = metrics
        self.block_ms = block_ms
        self.claim_idle_ms = claim_idle_ms
        self.retry_s = retry_s
        self._on_stored = on_stored
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.recovered = 0
        """entries taken over at start (this consumer's unacknowledged ones and stale ones of others)"""
        self.last_error: str | None = None

    def start(self) -> EpisodeIntake:
        self._thread = threading.Thread(target=self._run, name="episode-intake", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=self.block_ms / 1000 + 15)

    def _run(self) -> None:
        recovered = False
        while not self._stop.is_set():
            try:
                if not recovered:
                    ensure_group(self._redis)
                    self._recover()
                    recovered = True
                self._read_new()
                self.last_error = None
            except (redis.RedisError, OSError) as exc:
                # Nothing unacknowledged is lost: the entry stays pending and is read again.
                if str(exc) != self.last_error:
                    log.warning("episode intake: %s (retrying every %.1f s)", exc, self.retry_s)
                self.last_error = str(exc)
                recovered = False  # a restarted redis may have lost nothing, but re-read the pending list
                self._stop.wait(self.retry_s)

    def _recover(self) -> None:
        """Handle this consumer's delivered-but-unacknowledged entries, then claim others' stale ones."""
        handled = 0
        start = "0"
        while True:
            reply = self._redis.xreadgroup(GROUP, self.consumer, {STREAM: start}, count=_READ_COUNT)
            entries = reply[0][1] if reply else []
            if not entries:
                break
            for entry_id, fields in entries:
                handled += 1
                self.recovered += 1
                self._handle(entry_id, fields)
            start = entries[-1][0]
        cursor = "0-0"
        while True:
            cursor, claimed, *_ = self._redis.xautoclaim(
                STREAM, GROUP, self.consumer, self.claim_idle_ms, start_id=cursor, count=_READ_COUNT
            )
            for entry_id, fields in claimed:
                handled += 1
                self.recovered += 1
                self._handle(entry_id, fields)
            if cursor in (b"0-0", "0-0"):
                break
        if handled:
            log.info("episode intake: took over %d pending stream entries", handled)

    def _read_new(self) -> None:
        reply = self._redis.xreadgroup(GROUP, self.consumer, {STREAM: ">"}, count=_READ_COUNT, block=self.block_ms)
        for _, entries in reply or []:
            for entry_id, fields in entries:
                if self._stop.is_set():
                    return  # left pending: read again at the next start
                self._handle(entry_id, fields)

    def _handle(self, entry_id: bytes, fields: dict[bytes, bytes] | None) -> None:
        sid = entry_id.decode()
        if not fields:  # trimmed from the stream after delivery: nothing left to store
            self._ack(entry_id, "gone")
            return
        episode_id = fields.get(b"episode_id", b"").decode(errors="replace")
        try:
            episode = parse_entry(fields)
            record = self.store.store(episode, sid)
        except (codec.DecodeError, InvalidEpisodeError) as exc:
            log.warning("episode intake: entry %s (%s) set aside: %s", sid, episode_id or "?", exc)
            self._redis.xadd(DEAD_LETTERS, {"entry": sid, "episode_id": episode_id, "reason": str(exc)[:2000]})
            self._ack(entry_id, "invalid")
            return
        if record is None:
            log.info("episode intake: %s (entry %s) was stored before; acknowledging again", episode_id, sid)
            self._ack(entry_id, "duplicate")
            return
        self._ack(entry_id, "success" if record.success else "intervention")
        log.info(
            "stored episode %s from %s (#%d, success=%s, %d intervention segments, %d steps)",
            record.episode_id, record.edge_id, record.index, record.success, len(record.segments), record.num_steps,
        )  # fmt: skip
        if self._on_stored is not None:
            self._on_stored(record)

    def _ack(self, entry_id: bytes, outcome: str) -> None:
        self._redis.xack(STREAM, GROUP, entry_id)
        self._metrics.episodes.labels(outcome).inc()
