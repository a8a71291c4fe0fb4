"""Recording rollout episodes (one MCAP each, `shared.recording`) and recovering what a crash left behind.

`EpisodeRecorder` streams steps to an `EpisodeWriter` (``.<name>.mcap.partial`` until closed) and keeps a
sidecar ``.<name>.mcap.pending.json`` beside it with the episode's metadata and provisional summary.
A worker killed mid-episode leaves both. `recover_leftovers`, run when a worker starts, turns each such
pair into ``<name>.mcap`` with status ``incomplete``: the messages of every MCAP chunk that reached the
disk are copied (the writer buffers up to one chunk in memory, and that part is lost), and the summary
comes back with ``complete=False, success=False`` so it is never counted as a success.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from shared.recording import EpisodeMeta, EpisodeWriter, Outcome, Step, partial_path, read_episode
from shared.recording import schema as fmt
from shared.wire.schemas.transition import EpisodeSummary

log = logging.getLogger(__name__)


def sidecar_path(path: Path) -> Path:
    """Where the metadata of an episode being recorded at `path` waits until it is closed."""
    return path.with_name(f".{path.name}.pending.json")


def _write_json_atomic(path: Path, obj: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, sort_keys=True))
    tmp.replace(path)


class EpisodeRecorder:
    """One episode's MCAP plus its crash sidecar. `close` finishes both; `summary` is what gets sent."""

    def __init__(self, path: Path, meta: EpisodeMeta, summary: EpisodeSummary) -> None:
        self.path = path
        self.summary = summary
        self._sidecar = sidecar_path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        saved = {"meta": meta.model_dump(mode="json"), "summary": summary.model_dump(mode="json")}
        _write_json_atomic(self._sidecar, saved)
        self._writer = EpisodeWriter(path, meta)

    @property
    def num_steps(self) -> int:
        return self._writer.num_steps

    def write(self, step: Step) -> int:
        """Record `step`; returns its index."""
        t = self._writer.num_steps
        self._writer.write_step(step)
        return t

    def close(self, summary: EpisodeSummary, outcome: Outcome) -> EpisodeSummary:
        """Finish the recording (status from ``summary.complete``) and drop the sidecar."""
        self._writer.close(outcome=outcome, status="complete" if summary.complete else "incomplete")
        self._sidecar.unlink(missing_ok=True)
        self.summary = summary
        return summary


@dataclass(frozen=True)
class Recovered:
    path: Path
    steps: int
    summary: EpisodeSummary


def recover_leftovers(directory: Path) -> list[Recovered]:
    """Close every episode a killed worker left in `directory` as incomplete (see the module docstring)."""
    out = []
    for sidecar in sorted(Path(directory).glob(".*.mcap.pending.json")):
        target = sidecar.with_name(sidecar.name[1 : -len(".pending.json")])
        try:
            out.append(_recover(sidecar, target))
        except (OSError, ValueError) as exc:
            log.error("cannot recover the episode of %s: %s; leaving it in place", sidecar, exc)
    # A partial without a sidecar: the sidecar is written first, so it can only be someone else's file.
    for partial in sorted(Path(directory).glob(".*.mcap.partial")):
        log.warning("%s has no sidecar: not a rollout recording, left alone", partial)
    return out


def _recover(sidecar: Path, target: Path) -> Recovered:
    saved = json.loads(sidecar.read_text())
    meta = EpisodeMeta.model_validate(saved["meta"])
    summary = EpisodeSummary.model_validate(saved["summary"])
    partial = partial_path(target)
    ended = datetime.fromtimestamp(partial.stat().st_mtime, UTC) if partial.exists() else summary.started_at
    if target.exists():  # closed, but killed before the sidecar went: the file says how it ended
        ep = read_episode(target, images=False)
        steps, complete, success = ep.num_steps, ep.complete, ep.complete and ep.success
        score = ep.task_score if ep.outcome is not None else 0.0
    else:
        (steps, score), complete, success = salvage(partial, target, meta), False, False
    partial.unlink(missing_ok=True)
    summary = summary.model_copy(
        update={
            "steps": steps,
            "task_score": score,
            "success": success,
            "complete": complete,
            "ended_at": ended,
        }
    )
    sidecar.unlink()
    log.warning("recovered %s as incomplete (%d steps survived the crash)", target.name, steps)
    return Recovered(target, steps, summary)


def salvage(partial: Path, target: Path, meta: EpisodeMeta) -> tuple[int, float]:
    """Copy the readable part of an unfinished recording into `target` as an ``incomplete`` episode.

    Returns (steps kept, task score at the last kept step). Steps are kept up to the last one whose
    state message survived; the reader reports any other message of those steps that did not.
    """
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[tuple[Message, int]] = []
    if partial.exists():
        with partial.open("rb") as f:
            try:
                for record in StreamReader(f, validate_crcs=True).records:
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel):
                        channels[record.id] = record
                    elif isinstance(record, Message):
                        messages.append((record, int(fmt.unpack(record.data)["t"])))
            except Exception as exc:  # the cut: mcap raises EndOfFile, struct.error, CRC errors, ...
                log.info("%s: read up to the cut (%s)", partial.name, type(exc).__name__)
    state_channels = {cid for cid, c in channels.items() if c.topic == fmt.STATE_TOPIC}
    steps = 1 + max((t for m, t in messages if m.channel_id in state_channels), default=-1)
    progress = 0.0
    tmp = partial_path(target).with_suffix(".salvage")
    with tmp.open("wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD, enable_data_crcs=True)
        writer.start(profile=fmt.PROFILE, library=f"tandem.recording/{fmt.FORMAT_VERSION}")
        schema_ids = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in schemas.items()}
        channel_ids = {}
        for cid, c in channels.items():
            if c.schema_id in schema_ids:
                channel_ids[cid] = writer.register_channel(
                    c.topic, c.message_encoding, schema_ids[c.schema_id], dict(c.metadata)
                )
        for m, t in messages:
            if t < steps and m.channel_id in channel_ids:
                writer.add_message(channel_ids[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence)
                if channels[m.channel_id].topic == fmt.SUBTASK_TOPIC:
                    progress = max(progress, float(fmt.unpack(m.data)["progress"]))
        writer.add_metadata(
            fmt.META_RECORD,
            {
                "format_version": str(fmt.FORMAT_VERSION),
                "status": "incomplete",
                "num_steps": str(steps),
                "declared_topics": json.dumps(sorted(c.topic for c in channels.values()), separators=(",", ":")),
                "meta": json.dumps(meta.model_dump(mode="json"), sort_keys=True, separators=(",", ":")),
            },
        )
        writer.finish()
        f.flush()
        os.fsync(f.fileno())
    tmp.replace(target)
    return steps, 100.0 * progress
