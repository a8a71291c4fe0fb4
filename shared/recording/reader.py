"""`read_episode`: one episode MCAP -> an `Episode` of numpy arrays.

Structural damage (not an MCAP file, truncated, CRC mismatch, no episode metadata) raises
`EpisodeReadError` naming the file. Damage inside an otherwise sound file (a missing channel, a
message that does not decode, missing or duplicate steps) does not raise: the affected values stay
NaN (zeros for images), and `Episode.missing_channels` / `Episode.issues` say what was wrong, so that
the curation screen can report it per timestep. ``strict=True`` turns those issues into errors.
"""

from __future__ import annotations

import json
import os
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader
from numpy.typing import NDArray
from pydantic import ValidationError

import shared.recording.schema as fmt
from shared.core.canonical import CANONICAL_DIM
from shared.core.embodiments import get_embodiment
from shared.core.views import VIEW_ORDER
from shared.recording.schema import EpisodeMeta, Outcome

F64 = NDArray[np.float64]
F32 = NDArray[np.float32]


class EpisodeReadError(Exception):
    """An episode file cannot be read; the message starts with the file's path."""

    def __init__(self, path: str | os.PathLike[str], reason: str):
        self.path = Path(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


@dataclass(frozen=True)
class Episode:
    """A recorded episode. T = `num_steps`; per-step arrays are indexed by step t.

    images: every view of VIEW_ORDER -> (T, S, S, 3) uint8 (zeros for views the episode lacks); empty
        when read with ``images=False``.
    depth: recorded views -> (T, S, S) float32 metres (NaN = no depth); empty without ``depth``.
    state, action: (T, d_e) float64 native (NaN = not measured). For a human clip action[t] is the
        estimated pose at t + 1.
    canonical_action, canonical_mask: (T, 130) float32, absolute (`Embodiment.to_canonical`).
    cam_world: recorded views -> (T, 4, 4) camera poses in the world frame.
    action_cam_world: (T, 4, 4) the head camera frame the ee poses of action[t] are expressed in.
    ee_world: sides -> (T, 4, 4) end-effector (wrist) poses in the world frame.
    confidence: (T,) float32 pose confidence, or None when the source records none (robots).
    timestamps: per-step topic -> (T,) int64 log time in ns (-1 where the step is missing).
    language: the instruction at step 0; language_changes: every (t, text) written.
    extras: group -> field -> (T, ...) float64 (NaN where absent) or, for text fields, a list.
    """

    path: Path
    meta: EpisodeMeta
    status: str
    num_steps: int
    images: dict[str, NDArray[np.uint8]]
    depth: dict[str, F32]
    state: F64
    action: F64
    canonical_action: F32
    canonical_mask: F32
    cam_world: dict[str, F64]
    action_cam_world: F64
    ee_world: dict[str, F64]
    subtask: NDArray[np.int64]
    subtask_label: tuple[str, ...]
    progress: F32
    subtasks_done: NDArray[np.bool_]
    confidence: F32 | None
    language: str
    language_changes: tuple[tuple[int, str], ...]
    timestamps: dict[str, NDArray[np.int64]]
    outcome: Outcome | None
    extras: dict[str, dict[str, Any]]
    missing_channels: tuple[str, ...]
    issues: tuple[str, ...]
    ground_truth: dict[str, Any] = field(default_factory=dict)
    """What the generator injected or knows (benchmarks only; the curation screen must not read it)."""

    @property
    def complete(self) -> bool:
        return self.status == "complete"

    @property
    def task_score(self) -> float:
        return self.outcome.task_score if self.outcome is not None else float("nan")

    @property
    def success(self) -> bool:
        return self.outcome.success if self.outcome is not None else False


def _steps_str(steps: list[int]) -> str:
    return f"{steps[:8]}{' ...' if len(steps) > 8 else ''} ({len(steps)} steps)"


class _Assembler:
    """Collects decoded messages into per-step arrays."""

    def __init__(self, meta: EpisodeMeta, num_steps: int, images: bool, depth: bool):
        T, S = num_steps, meta.image_size
        d = get_embodiment(meta.embodiment).native_dim
        self.meta, self.T, self.want_images, self.want_depth = meta, T, images, depth
        self.images = {v: np.zeros((T, S, S, 3), np.uint8) for v in VIEW_ORDER} if images else {}
        self.depth: dict[str, F32] = {}
        self.state = np.full((T, d), np.nan)
        self.action = np.full((T, d), np.nan)
        self.canon = np.full((T, CANONICAL_DIM), np.nan, np.float32)
        self.mask = np.zeros((T, CANONICAL_DIM), np.float32)
        self.poses: dict[str, F64] = {}
        self.subtask = np.full(T, -1, np.int64)
        self.label = [""] * T
        self.progress = np.full(T, np.nan, np.float32)
        n_sub = len(meta.subtask_labels)
        self.done = np.zeros((T, n_sub), bool)
        self.confidence: F32 | None = None
        self.language: list[tuple[int, str]] = []
        self.outcome: Outcome | None = None
        self.extras: dict[str, dict[str, dict[int, Any]]] = defaultdict(lambda: defaultdict(dict))
        self.times: dict[str, NDArray[np.int64]] = {}
        self.seen: dict[str, set[int]] = defaultdict(set)
        self.issues: list[str] = []

    def add(self, topic: str, log_time: int, msg: dict[str, Any]) -> None:
        t = msg["t"]
        if not isinstance(t, int) or not 0 <= t < max(self.T, 1):
            raise ValueError(f"step index {t!r} outside [0, {self.T})")
        if topic == fmt.OUTCOME_TOPIC:
            self.outcome = Outcome(
                task_score=msg["task_score"],
                success=msg["success"],
                moved_object=msg["moved_object"],
                subtasks_done=tuple(msg["subtasks_done"]),
            )
            return
        if topic == fmt.LANGUAGE_TOPIC:
            self.language.append((t, str(msg["text"])))
            return
        if t in self.seen[topic]:
            self.issues.append(f"{topic}: duplicate message for step {t}")
            return
        self.seen[topic].add(t)
        self.times.setdefault(topic, np.full(self.T, -1, np.int64))[t] = log_time
        self._dispatch(topic, t, msg)

    def _dispatch(self, topic: str, t: int, msg: dict[str, Any]) -> None:
        kind = topic.rsplit("/", 1)[-1]
        if topic.startswith("/camera/") and kind == "rgb":
            if self.want_images:
                view = topic.split("/")[2]
                frames = self.images.setdefault(view, np.zeros_like(self.images[VIEW_ORDER[0]]))
                frames[t] = fmt.decode_png(msg["data"], self.meta.image_size)
        elif topic.startswith("/camera/") and kind == "depth":
            if self.want_depth:
                view, S = topic.split("/")[2], self.meta.image_size
                frames = self.depth.setdefault(view, np.full((self.T, S, S), np.nan, np.float32))
                frames[t] = fmt.decode_depth(msg["data"], S)
        elif kind == "pose" or topic == fmt.ACTION_CAMERA_TOPIC:
            m = np.asarray(msg["matrix"], np.float64).reshape(4, 4)
            self.poses.setdefault(topic, np.full((self.T, 4, 4), np.nan))[t] = m
        elif topic == fmt.STATE_TOPIC:
            self.state[t] = msg["values"]
        elif topic == fmt.ACTION_TOPIC:
            self.action[t] = msg["values"]
        elif topic == fmt.CANONICAL_TOPIC:
            self.canon[t] = msg["values"]
            self.mask[t] = msg["mask"]
        elif topic == fmt.SUBTASK_TOPIC:
            self.subtask[t] = msg["index"]
            self.label[t] = msg["label"]
            self.progress[t] = msg["progress"]
            done = msg["done"]
            if len(done) != self.done.shape[1]:
                raise ValueError(f"done has {len(done)} entries, meta lists {self.done.shape[1]} subtasks")
            self.done[t] = done
        elif topic == fmt.CONFIDENCE_TOPIC:
            if self.confidence is None:
                self.confidence = np.full(self.T, np.nan, np.float32)
            self.confidence[t] = msg["value"]
        elif topic.startswith(fmt.EXTRA_PREFIX):
            group = topic[len(fmt.EXTRA_PREFIX) :]
            for name, value in msg["fields"].items():
                self.extras[group][name][t] = value
        else:
            raise ValueError("topic not in the episode format")

    def extras_arrays(self) -> dict[str, dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {}
        for group, fields in self.extras.items():
            out[group] = {}
            for name, by_t in fields.items():
                values = list(by_t.values())
                if all(isinstance(v, int | float | bool | list) for v in values):
                    first = np.asarray(values[0], np.float64)
                    arr = np.full((self.T, *first.shape), np.nan)
                    for t, v in by_t.items():
                        arr[t] = v
                    out[group][name] = arr
                else:
                    out[group][name] = [by_t.get(t) for t in range(self.T)]
        return out


def _per_step_topics(meta: EpisodeMeta) -> set[str]:
    required = {fmt.STATE_TOPIC, fmt.ACTION_TOPIC, fmt.CANONICAL_TOPIC, fmt.SUBTASK_TOPIC}
    return required | {fmt.rgb_topic(v) for v in meta.views}


@dataclass(frozen=True)
class _Header:
    """The ``tandem.episode`` and ``tandem.ground_truth`` metadata records, parsed."""

    meta: EpisodeMeta
    status: str
    num_steps: int
    declared: frozenset[str]
    ground_truth: dict[str, Any]


def _parse_header(path: Path, records: dict[str, dict[str, str]]) -> _Header:
    if fmt.META_RECORD not in records:
        raise EpisodeReadError(path, f"no {fmt.META_RECORD!r} metadata record (not written by EpisodeWriter)")
    rec = records[fmt.META_RECORD]
    try:
        version = int(rec["format_version"])
        if version > fmt.FORMAT_VERSION:
            raise ValueError(f"format version {version} is newer than this reader ({fmt.FORMAT_VERSION})")
        return _Header(
            meta=EpisodeMeta.model_validate_json(rec["meta"]),
            status=rec["status"],
            num_steps=int(rec["num_steps"]),
            declared=frozenset(json.loads(rec.get("declared_topics", "[]"))),
            ground_truth=json.loads(records.get(fmt.GROUND_TRUTH_RECORD, {}).get("json", "{}")),
        )
    except (KeyError, ValueError, ValidationError) as e:
        raise EpisodeReadError(path, f"malformed {fmt.META_RECORD!r} metadata: {e}") from e


def _check_channels(header: _Header, asm: _Assembler) -> tuple[str, ...]:
    """Missing channels (declared or required but absent); logs per-step gaps into ``asm.issues``."""
    per_step = _per_step_topics(header.meta) | (header.declared - {fmt.LANGUAGE_TOPIC, fmt.OUTCOME_TOPIC})
    present = set(asm.seen) | ({fmt.LANGUAGE_TOPIC} if asm.language else set())
    present |= {fmt.OUTCOME_TOPIC} if asm.outcome is not None else set()
    missing = (header.declared | per_step | {fmt.LANGUAGE_TOPIC}) - present
    for topic in sorted(per_step & present):
        absent = sorted(set(range(header.num_steps)) - asm.seen[topic])
        if absent:
            asm.issues.append(f"{topic}: no message for steps {_steps_str(absent)}")
    return tuple(sorted(missing))


def read_episode(
    path: str | os.PathLike[str], images: bool = True, depth: bool | None = None, strict: bool = False
) -> Episode:
    """Read one episode. ``images=False`` skips RGB decoding (and depth unless ``depth=True``)."""
    path = Path(path)
    if not path.is_file():
        raise EpisodeReadError(path, "no such file")
    with path.open("rb") as f:
        try:
            reader = make_reader(f, validate_crcs=True)
            records = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        except Exception as e:  # mcap raises several types (InvalidMagic, EndOfFile, struct.error, ...)
            raise EpisodeReadError(path, f"not a readable MCAP file ({type(e).__name__}: {e})") from e
        header = _parse_header(path, records)
        asm = _Assembler(header.meta, header.num_steps, images, images if depth is None else depth)
        try:
            for _, channel, message in reader.iter_messages(log_time_order=False):
                try:
                    asm.add(channel.topic, message.log_time, fmt.unpack(message.data))
                except Exception as e:  # a malformed record is data damage, reported per message
                    where = f"{channel.topic}: malformed message at log time {message.log_time}"
                    asm.issues.append(f"{where} ({type(e).__name__}: {e})")
        except Exception as e:
            raise EpisodeReadError(path, f"damaged MCAP data ({type(e).__name__}: {e})") from e

    missing = _check_channels(header, asm)
    if strict and (missing or asm.issues):
        raise EpisodeReadError(path, f"missing channels {list(missing)}; issues {asm.issues}")
    language = sorted(asm.language)
    poses = asm.poses
    return Episode(
        path=path,
        meta=header.meta,
        status=header.status,
        num_steps=header.num_steps,
        images=asm.images,
        depth=asm.depth,
        state=asm.state,
        action=asm.action,
        canonical_action=asm.canon,
        canonical_mask=asm.mask,
        cam_world={v: poses[k] for v in VIEW_ORDER if (k := fmt.camera_pose_topic(v)) in poses},
        action_cam_world=poses.get(fmt.ACTION_CAMERA_TOPIC, np.full((header.num_steps, 4, 4), np.nan)),
        ee_world={s: poses[k] for s in ("left", "right") if (k := fmt.ee_pose_topic(s)) in poses},
        subtask=asm.subtask,
        subtask_label=tuple(asm.label),
        progress=asm.progress,
        subtasks_done=asm.done,
        confidence=asm.confidence,
        language=language[0][1] if language else "",
        language_changes=tuple(language),
        timestamps=asm.times,
        outcome=asm.outcome,
        extras=asm.extras_arrays(),
        missing_channels=missing,
        issues=tuple(asm.issues),
        ground_truth=header.ground_truth,
    )
