"""`EpisodeWriter`: one MCAP file per episode, streamed step by step, renamed into place on close.

The file is written under a temporary name (``.<name>.partial`` in the same directory) and renamed
atomically by `close`, so a crash never leaves a file that looks like a finished episode. An episode
that ends early (exception, operator stop) can still be closed as ``incomplete``; the reader reports it.
"""

from __future__ import annotations

import json
import os
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from mcap.writer import CompressionType, Writer
from numpy.typing import ArrayLike, NDArray

import shared.recording.schema as fmt
from shared.core.embodiments import get_embodiment
from shared.recording.schema import EpisodeMeta, Outcome, Status


@dataclass(frozen=True)
class Step:
    """Everything recorded at one control step t.

    ``action`` is the native action issued at t (for a human clip: the estimated pose at t + 1). Its
    end-effector poses are expressed in the head camera frame ``action_cam_world`` (the camera of step
    t + 1, the step the target is for; identical to step t for a fixed camera). Mappings hold only the
    views/sides that exist; ``instruction`` is written whenever it changes.
    """

    state: ArrayLike
    action: ArrayLike
    images: Mapping[str, NDArray[np.uint8]]
    instruction: str
    depth: Mapping[str, ArrayLike] = field(default_factory=dict)
    cam_world: Mapping[str, ArrayLike] = field(default_factory=dict)
    ee_world: Mapping[str, ArrayLike] = field(default_factory=dict)
    action_cam_world: ArrayLike | None = None
    subtask: int = 0
    subtask_label: str = ""
    progress: float = 0.0
    subtasks_done: tuple[bool, ...] = ()
    confidence: float | None = None
    extras: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)


def partial_path(path: Path) -> Path:
    """Where an episode is written until it is closed."""
    return path.with_name(f".{path.name}.partial")


class EpisodeWriter:
    """Streams `Step`s of one episode to ``path`` (an ``.mcap`` file).

    Args:
        path: final file name; it appears only when `close` succeeds.
        meta: what the episode is (source, embodiment, task, views, dt, ...).
        omit_topics: topics never written (used to inject a "missing channel" for curation tests).
    """

    def __init__(self, path: str | os.PathLike[str], meta: EpisodeMeta, omit_topics: Collection[str] = ()):
        self.path = Path(path)
        if self.path.suffix != ".mcap":
            raise ValueError(f"episode file {self.path} must end in .mcap")
        self.meta = meta
        self.embodiment = get_embodiment(meta.embodiment)
        self._omit = frozenset(omit_topics)
        self._dt_ns = round(meta.dt * 1e9)
        self._tmp = partial_path(self.path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self._tmp.open("wb")
        self._mcap = Writer(self._file, compression=CompressionType.ZSTD, enable_data_crcs=True)
        self._mcap.start(profile=fmt.PROFILE, library=f"tandem.recording/{fmt.FORMAT_VERSION}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._declared: set[str] = set()
        self._steps = 0
        self._last_time_ns = 0
        self._instruction: str | None = None
        self._closed = False

    @property
    def num_steps(self) -> int:
        return self._steps

    def _channel(self, topic: str) -> int:
        if topic not in self._channels:
            name = fmt.schema_for_topic(topic)
            if name not in self._schemas:
                self._schemas[name] = self._mcap.register_schema(
                    name=name, encoding=fmt.SCHEMA_ENCODING, data=fmt.schema_bytes(name)
                )
            self._channels[topic] = self._mcap.register_channel(
                topic=topic, message_encoding=fmt.MESSAGE_ENCODING, schema_id=self._schemas[name]
            )
        return self._channels[topic]

    def _put(self, topic: str, t: int, time_ns: int, message: dict[str, Any]) -> None:
        # Declared even when omitted: a channel that a logger was meant to record but lost is "missing".
        self._declared.add(topic)
        if topic in self._omit:
            return
        self._mcap.add_message(
            channel_id=self._channel(topic),
            log_time=time_ns,
            publish_time=time_ns,
            sequence=t,
            data=fmt.pack({"t": t, **message}),
        )

    def write_step(self, step: Step, time_ns: int | None = None) -> None:
        """Append step ``num_steps``. ``time_ns`` overrides its log time (default t * dt)."""
        if self._closed:
            raise RuntimeError(f"{self.path}: write_step after close")
        t = self._steps
        now = t * self._dt_ns if time_ns is None else int(time_ns)
        d = self.embodiment.native_dim
        state = np.asarray(step.state, dtype=np.float64)
        action = np.asarray(step.action, dtype=np.float64)
        if state.shape != (d,) or action.shape != (d,):
            raise ValueError(
                f"{self.path} step {t}: {self.meta.embodiment} state/action must be ({d},), "
                f"got {state.shape} / {action.shape}"
            )
        unknown = set(step.images) - set(self.meta.views)
        if unknown:
            raise ValueError(f"{self.path} step {t}: images for views {sorted(unknown)} not in meta.views")

        size = self.meta.image_size
        for view, img in step.images.items():
            if np.shape(img)[:2] != (size, size):
                raise ValueError(f"{self.path} step {t}: {view} image is {np.shape(img)}, meta says {size}x{size}")
            self._put(fmt.rgb_topic(view), t, now, {"width": size, "height": size, "data": fmt.encode_png(img)})
        for view, dep in step.depth.items():
            h, w = np.shape(dep)
            self._put(fmt.depth_topic(view), t, now, {"width": w, "height": h, "data": fmt.encode_depth(dep)})
        for view, pose in step.cam_world.items():
            self._put(fmt.camera_pose_topic(view), t, now, {"matrix": _matrix(pose, f"cam_world[{view}]")})
        for side, pose in step.ee_world.items():
            self._put(fmt.ee_pose_topic(side), t, now, {"matrix": _matrix(pose, f"ee_world[{side}]")})
        self._put(fmt.STATE_TOPIC, t, now, {"values": fmt.vector(state)})
        self._put(fmt.ACTION_TOPIC, t, now, {"values": fmt.vector(action)})
        if step.action_cam_world is not None:
            cam = _matrix(step.action_cam_world, "action_cam_world")
            self._put(fmt.ACTION_CAMERA_TOPIC, t, now, {"matrix": cam})
        canon, mask = self.embodiment.to_canonical(action[None])
        self._put(fmt.CANONICAL_TOPIC, t, now, {"values": fmt.vector(canon[0]), "mask": fmt.vector(mask[0])})
        if step.instruction != self._instruction:
            self._put(fmt.LANGUAGE_TOPIC, t, now, {"text": step.instruction})
            self._instruction = step.instruction
        self._put(
            fmt.SUBTASK_TOPIC,
            t,
            now,
            {
                "index": int(step.subtask),
                "label": step.subtask_label,
                "progress": float(step.progress),
                "done": [bool(x) for x in step.subtasks_done],
            },
        )
        if step.confidence is not None:
            self._put(fmt.CONFIDENCE_TOPIC, t, now, {"value": float(step.confidence)})
        for group, fields in step.extras.items():
            self._put(fmt.extra_topic(group), t, now, {"fields": fmt.jsonable(fields)})
        self._steps += 1
        self._last_time_ns = now

    def close(
        self,
        outcome: Outcome | None = None,
        status: Status = "complete",
        ground_truth: Mapping[str, Any] | None = None,
    ) -> Path:
        """Write the outcome and metadata, finish the MCAP and rename it into place. Returns the path.

        ``ground_truth`` (injected corruptions, true pose quality, ...) goes to its own metadata record
        that benchmarks read and the curation screen must not.
        """
        if self._closed:
            return self.path
        if outcome is not None:
            self._put(
                fmt.OUTCOME_TOPIC,
                max(self._steps - 1, 0),
                self._last_time_ns,
                {
                    "task_score": float(outcome.task_score),
                    "success": bool(outcome.success),
                    "moved_object": outcome.moved_object,
                    "subtasks_done": [bool(x) for x in outcome.subtasks_done],
                },
            )
        meta_json = self.meta.model_dump(mode="json")
        self._mcap.add_metadata(
            fmt.META_RECORD,
            {
                "format_version": str(fmt.FORMAT_VERSION),
                "status": status,
                "num_steps": str(self._steps),
                "declared_topics": _dumps(sorted(self._declared)),
                "meta": _dumps(meta_json),
            },
        )
        if ground_truth is not None:
            self._mcap.add_metadata(fmt.GROUND_TRUTH_RECORD, {"json": _dumps(fmt.jsonable(ground_truth))})
        self._mcap.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        self._tmp.replace(self.path)
        self._closed = True
        return self.path

    def abort(self) -> None:
        """Drop the episode: nothing appears at ``path``."""
        if not self._closed:
            self._file.close()
            self._tmp.unlink(missing_ok=True)
            self._closed = True

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        # An exception mid-episode keeps what was recorded, flagged so that nobody trains on it blindly.
        if exc_type is not None:
            self.close(status="incomplete")
        else:
            self.close()


def _matrix(pose: ArrayLike, name: str) -> list[float]:
    m = np.asarray(pose, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"{name} must be a (4, 4) pose, got {m.shape}")
    return fmt.vector(m)


def _dumps(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"))
