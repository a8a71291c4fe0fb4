"""Forwarding to the central learner: successful episodes and every intervention segment, durably.

Each episode worth forwarding (it succeeded, by its summary or an operator label, or it holds an
intervention segment) first becomes a file in the edge's outbox (``<data_dir>/outbox``, written
atomically), so it survives an edge crash and a Redis outage. A sender thread turns each outbox item
into a `ForwardedEpisode` (with the MCAP file's bytes, or its path on a shared volume) and adds it to
the Redis Stream in one Lua script that also records the episode id in `FORWARDED_SET`: an item sent
twice (the edge died between the add and the outbox delete) is added once. The consumer group is
created at id 0 if it does not exist yet, so entries added before the central learner first starts
wait for it. The central learner acknowledges after storing.
"""

from __future__ import annotations

import logging
import threading
from collections import OrderedDict
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

import redis
from pydantic import BaseModel, Field, ValidationError

from shared.core.durable import write_atomically
from shared.wire.schemas.forwarding import (
    FORWARDED_SET,
    GROUP,
    STREAM,
    ForwardedEpisode,
    InterventionSegment,
    entry_fields,
)
from shared.wire.schemas.transition import EpisodeSummary, Transition

log = logging.getLogger(__name__)

ForwardMode = Literal["bytes", "path"]

_ADD_ONCE = """
if redis.call('SADD', KEYS[2], ARGV[1]) == 1 then
  return redis.call('XADD', KEYS[1], '*', 'episode_id', ARGV[1], 'payload', ARGV[2])
end
return false
"""


class SegmentTracker:
    """Intervention segments of the episodes in progress (consecutive intervention decisions)."""

    def __init__(self, max_episodes: int = 1024) -> None:
        self._lock = threading.Lock()
        self._episodes: OrderedDict[str, list[InterventionSegment]] = OrderedDict()
        self._last_step: dict[str, int] = {}
        self._max = max_episodes

    def observe(self, t: Transition) -> None:
        with self._lock:
            segments = self._episodes.setdefault(t.episode_id, [])
            self._episodes.move_to_end(t.episode_id)
            while len(self._episodes) > self._max:
                old, _ = self._episodes.popitem(last=False)
                self._last_step.pop(old, None)
            if not t.intervention:
                return
            end = t.obs_ref.step + len(t.executed_action)
            last = self._last_step.get(t.episode_id)
            if segments and last is not None and t.step == last + 1:
                s = segments[-1]
                segments[-1] = InterventionSegment(start_step=s.start_step, end_step=end, decisions=s.decisions + 1)
            else:
                segments.append(InterventionSegment(start_step=t.obs_ref.step, end_step=end, decisions=1))
            self._last_step[t.episode_id] = t.step

    def count(self, episode_id: str) -> int:
        """Intervention segments seen so far in the episode."""
        with self._lock:
            return len(self._episodes.get(episode_id, []))

    def pop(self, episode_id: str) -> list[InterventionSegment]:
        with self._lock:
            self._last_step.pop(episode_id, None)
            return self._episodes.pop(episode_id, [])


class OutboxItem(BaseModel):
    summary: EpisodeSummary
    success: bool
    labelled: bool = False
    segments: list[InterventionSegment] = Field(default_factory=list)
    queued_at: datetime


def worth_forwarding(summary: EpisodeSummary, success: bool, segments: list[InterventionSegment]) -> bool:
    """Successful complete episodes, and every episode with an intervention segment."""
    return bool(segments) or (success and summary.complete)


class Forwarder:
    """The outbox and its sender thread."""

    def __init__(
        self,
        client: redis.Redis,
        outbox: Path,
        recordings_dir: Path | None,
        *,
        mode: ForwardMode = "bytes",
        retry_s: float = 1.0,
        recording_wait_s: float = 120.0,
    ) -> None:
        self._redis = client
        self.outbox = outbox
        self.failed_dir = outbox / "failed"
        self.outbox.mkdir(parents=True, exist_ok=True)
        self.recordings_dir = recordings_dir
        self.mode = mode
        self.retry_s = retry_s
        self.recording_wait_s = recording_wait_s
        self._add_once = client.register_script(_ADD_ONCE)
        self._cond = threading.Condition()
        self._closed = False
        self._group_ready = False
        self._thread: threading.Thread | None = None
        self.sent = 0
        self.duplicates = 0
        self.failed = 0
        self.last_error: str | None = None

    # ----- producer side -------------------------------------------------------------------------

    def submit(
        self, summary: EpisodeSummary, success: bool, segments: list[InterventionSegment], *, labelled: bool = False
    ) -> bool:
        """Queue `summary`'s episode if it is worth forwarding (durably, before returning); True if queued."""
        if not worth_forwarding(summary, success, segments):
            return False
        item = OutboxItem(
            summary=summary, success=success, labelled=labelled, segments=segments, queued_at=datetime.now(UTC)
        )
        write_atomically(self.outbox / f"{summary.episode_id}.json", item.model_dump_json().encode())
        with self._cond:
            self._cond.notify_all()
        return True

    @property
    def pending(self) -> int:
        return sum(1 for _ in self.outbox.glob("*.json"))

    def _items(self) -> list[Path]:
        """Outbox items, oldest first. The sender deletes items concurrently: one gone between the listing
        and its stat is left out (it has been sent)."""
        stamped = []
        for path in self.outbox.glob("*.json"):
            try:
                stamped.append((path.stat().st_mtime_ns, path))
            except FileNotFoundError:
                continue
        return [path for _, path in sorted(stamped)]

    # ----- sender thread -------------------------------------------------------------------------

    def start(self) -> Forwarder:
        self._thread = threading.Thread(target=self._run, name="forwarder", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=15)

    def _run(self) -> None:
        while True:
            with self._cond:
                if self._closed:
                    return
            try:
                self.flush()
            except redis.RedisError as exc:
                self._error(f"redis: {exc}")
            with self._cond:
                if self._closed:
                    return
                self._cond.wait(self.retry_s)

    def flush(self) -> int:
        """Send every outbox item that can be sent now; returns how many left the outbox."""
        if not self._group_ready:
            ensure_group(self._redis)
            self._group_ready = True
        done = 0
        for path in self._items():
            if self._send(path):
                done += 1
        return done

    def _send(self, path: Path) -> bool:
        try:
            item = OutboxItem.model_validate_json(path.read_bytes())
        except (OSError, ValidationError) as exc:
            self._give_up(path, f"unreadable outbox item: {exc}")
            return True
        episode = self._episode(item)
        if episode is None:
            age = (datetime.now(UTC) - item.queued_at).total_seconds()
            if age > self.recording_wait_s:
                self._give_up(
                    path, f"recording {item.summary.recording} did not appear within {self.recording_wait_s}s"
                )
                return True
            return False
        fields = entry_fields(episode)
        result = self._add_once(keys=[STREAM, FORWARDED_SET], args=[fields["episode_id"], fields["payload"]])
        if result is None:
            self.duplicates += 1
            log.info("episode %s was already forwarded", item.summary.episode_id)
        else:
            self.sent += 1
            log.info(
                "forwarded episode %s (success=%s, %d intervention segments) as %s",
                item.summary.episode_id, item.success, len(item.segments), result.decode(),
            )  # fmt: skip
        path.unlink(missing_ok=True)
        return True

    def _episode(self, item: OutboxItem) -> ForwardedEpisode | None:
        """The stream entry for `item`, or None while its recording is not there (yet)."""
        name = item.summary.recording
        source = (self.recordings_dir / name) if self.recordings_dir is not None else Path(name)
        common = {
            "edge_id": item.summary.edge_id,
            "summary": item.summary,
            "success": item.success,
            "labelled": item.labelled,
            "segments": item.segments,
            "forwarded_at": datetime.now(UTC),
        }
        if self.mode == "path":
            return ForwardedEpisode(path=str(source), **common) if source.is_file() else None
        try:
            return ForwardedEpisode(mcap=source.read_bytes(), **common)
        except FileNotFoundError:
            return None

    def _give_up(self, path: Path, why: str) -> None:
        self.failed += 1
        self._error(f"{path.name}: {why}; moved to {self.failed_dir}")
        self.failed_dir.mkdir(exist_ok=True)
        path.replace(self.failed_dir / path.name)

    def _error(self, message: str) -> None:
        if message != self.last_error:
            log.warning("forwarder: %s", message)
        self.last_error = message


def ensure_group(client: redis.Redis) -> None:
    """Create the central learner's consumer group at the stream's start (id 0) unless it exists."""
    try:
        client.xgroup_create(STREAM, GROUP, id="0", mkstream=True)
    except redis.ResponseError as exc:
        if "BUSYGROUP" not in str(exc):
            raise
