"""The episode recording format: topics, message schemas, episode metadata and payload codecs.

Every message is msgpack (MCAP message encoding ``msgpack``) and every channel registers a JSON Schema
(MCAP schema encoding ``jsonschema``) that describes the decoded msgpack map; both are well-known
values of the MCAP format registry. ``bin`` fields (msgpack binary) are described as strings with
``contentEncoding: binary`` and a ``contentMediaType``. Vectors are msgpack arrays of float64 (exact
for float32 sources, NaN allowed: NaN means "not measured", as in `shared.core.embodiments`).

Every per-step message carries ``t``, its step index; the reader places messages by ``t``, so the
MCAP log times are free to show what a real logger would record (curation checks them).
"""

from __future__ import annotations

import io
import json
from collections.abc import Mapping
from typing import Any, Final, Literal

import msgpack
import numpy as np
from numpy.typing import ArrayLike, NDArray
from PIL import Image
from pydantic import BaseModel, ConfigDict, Field, field_validator

FORMAT_VERSION: Final = 1
MESSAGE_ENCODING: Final = "msgpack"
SCHEMA_ENCODING: Final = "jsonschema"
PROFILE: Final = "tandem.episode"

META_RECORD: Final = "tandem.episode"
GROUND_TRUTH_RECORD: Final = "tandem.ground_truth"
"""Metadata record with what a data generator injected or knows (corruptions, human pose quality).
Benchmarks score against it; the curation screen must never read it."""

DEPTH_UNIT_M: Final = 1e-3
"""Depth is stored as uint16 millimetres in a 16-bit PNG: lossless at 1 mm, range 1 mm .. 65.535 m."""
_DEPTH_MAX_MM: Final = 65535


# ---------------------------------------------------------------------------------------------- topics


def rgb_topic(view: str) -> str:
    return f"/camera/{view}/rgb"


def depth_topic(view: str) -> str:
    return f"/camera/{view}/depth"


def camera_pose_topic(view: str) -> str:
    return f"/camera/{view}/pose"


def ee_pose_topic(side: str) -> str:
    return f"/ee/{side}/pose"


def extra_topic(group: str) -> str:
    return f"/extra/{group}"


STATE_TOPIC: Final = "/state"
ACTION_TOPIC: Final = "/action/native"
ACTION_CAMERA_TOPIC: Final = "/action/camera_pose"
CANONICAL_TOPIC: Final = "/action/canonical"
LANGUAGE_TOPIC: Final = "/language"
SUBTASK_TOPIC: Final = "/subtask"
CONFIDENCE_TOPIC: Final = "/pose/confidence"
OUTCOME_TOPIC: Final = "/episode/outcome"
EXTRA_PREFIX: Final = "/extra/"


# ---------------------------------------------------------------------------------------------- schemas

_T = {"type": "integer", "minimum": 0, "description": "step index"}
_VEC = {"type": "array", "items": {"type": "number"}, "description": "float64 values; NaN = not measured"}


def _obj(title: str, description: str, props: Mapping[str, Any]) -> dict[str, Any]:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": description,
        "type": "object",
        "properties": dict(props),
        "required": list(props),
        "additionalProperties": False,
    }


def _bin(media_type: str) -> dict[str, Any]:
    return {"type": "string", "contentEncoding": "binary", "contentMediaType": media_type}


SCHEMAS: Final[Mapping[str, dict[str, Any]]] = {
    "tandem.Image": _obj(
        "tandem.Image",
        "RGB camera frame, PNG-compressed (lossless: curation sees exact black or repeated frames).",
        {"t": _T, "width": {"type": "integer"}, "height": {"type": "integer"}, "data": _bin("image/png")},
    ),
    "tandem.Depth": _obj(
        "tandem.Depth",
        "Depth along the optical axis, uint16 millimetres in a 16-bit grayscale PNG; 0 = no depth.",
        {"t": _T, "width": {"type": "integer"}, "height": {"type": "integer"}, "data": _bin("image/png")},
    ),
    "tandem.Pose": _obj(
        "tandem.Pose",
        "Rigid pose as a row-major 4x4 matrix (16 float64) of the named frame in the world frame.",
        {"t": _T, "matrix": {**_VEC, "minItems": 16, "maxItems": 16}},
    ),
    "tandem.Vector": _obj(
        "tandem.Vector",
        "A native state or action vector in the layout of the episode's embodiment (shared.core.embodiments).",
        {"t": _T, "values": _VEC},
    ),
    "tandem.CanonicalAction": _obj(
        "tandem.CanonicalAction",
        "Absolute canonical action (130, Embodiment.to_canonical of the native action) and its mask.",
        {"t": _T, "values": {**_VEC, "minItems": 130, "maxItems": 130}, "mask": {**_VEC, "minItems": 130}},
    ),
    "tandem.Language": _obj(
        "tandem.Language",
        "The instruction in force from step t on (written at step 0 and whenever it changes).",
        {"t": _T, "text": {"type": "string"}},
    ),
    "tandem.Subtask": _obj(
        "tandem.Subtask",
        "Current subtask index and label, task progress in [0, 1], and which subtasks are done.",
        {
            "t": _T,
            "index": {"type": "integer"},
            "label": {"type": "string"},
            "progress": {"type": "number"},
            "done": {"type": "array", "items": {"type": "boolean"}},
        },
    ),
    "tandem.Confidence": _obj(
        "tandem.Confidence",
        "Per-frame confidence in [0, 1] of an estimated (human) pose; 0 where the pose is missing.",
        {"t": _T, "value": {"type": "number"}},
    ),
    "tandem.Outcome": _obj(
        "tandem.Outcome",
        "Episode result, written once at close: task score (100 x done / subtasks) and success.",
        {
            "t": _T,
            "task_score": {"type": "number"},
            "success": {"type": "boolean"},
            "moved_object": {"type": ["string", "null"]},
            "subtasks_done": {"type": "array", "items": {"type": "boolean"}},
        },
    ),
    "tandem.Extra": _obj(
        "tandem.Extra",
        "Optional per-step fields of one group (e.g. rl: reference action, residual, intervention).",
        {
            "t": _T,
            "fields": {
                "type": "object",
                "additionalProperties": {"type": ["number", "boolean", "string", "null", "array"]},
            },
        },
    ),
}


def schema_for_topic(topic: str) -> str:
    """The schema name a topic uses (ValueError for a topic outside the format)."""
    fixed = {
        STATE_TOPIC: "tandem.Vector",
        ACTION_TOPIC: "tandem.Vector",
        ACTION_CAMERA_TOPIC: "tandem.Pose",
        CANONICAL_TOPIC: "tandem.CanonicalAction",
        LANGUAGE_TOPIC: "tandem.Language",
        SUBTASK_TOPIC: "tandem.Subtask",
        CONFIDENCE_TOPIC: "tandem.Confidence",
        OUTCOME_TOPIC: "tandem.Outcome",
    }
    if topic in fixed:
        return fixed[topic]
    if topic.startswith(EXTRA_PREFIX):
        return "tandem.Extra"
    if topic.startswith(("/camera/", "/ee/")):
        kind = topic.rsplit("/", 1)[-1]
        by_kind = {"rgb": "tandem.Image", "depth": "tandem.Depth", "pose": "tandem.Pose"}
        if kind in by_kind:
            return by_kind[kind]
    raise ValueError(f"topic {topic!r} is not part of the tandem episode format")


def schema_bytes(name: str) -> bytes:
    return json.dumps(SCHEMAS[name], sort_keys=True, separators=(",", ":")).encode()


# ---------------------------------------------------------------------------------------------- metadata


def jsonable(value: Any) -> Any:
    """Numpy scalars/arrays and tuples -> plain JSON types (recursively), so metadata always serialises."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    return value


class EpisodeMeta(BaseModel):
    """What an episode is, known when recording starts. Written (with the step count and status) to the
    ``tandem.episode`` metadata record when the episode is closed."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    source: str = Field(description="data source: arm7 | biarm | human (or an edge actor's name)")
    embodiment: str = Field(description="shared.core.embodiments name; fixes the native layout")
    task: str
    split: str = "seen"
    seed: int | None = None
    views: tuple[str, ...] = Field(description="views that carry images; the others are zero images")
    image_size: int = 64
    dt: float = Field(gt=0, description="seconds per control step (log time = t * dt unless corrupted)")
    env_id: str = ""
    subtask_labels: tuple[str, ...] = ()
    variation: dict[str, Any] = Field(default_factory=dict)
    object_attributes: dict[str, Any] = Field(default_factory=dict)
    producer: str = ""
    info: dict[str, Any] = Field(default_factory=dict, description="free-form producer details")

    @field_validator("variation", "object_attributes", "info", mode="before")
    @classmethod
    def _plain_json(cls, value: Any) -> Any:
        # Simulator specs hold numpy values; store plain JSON so the record always serialises.
        return jsonable(value)


Status = Literal["complete", "incomplete"]


class Outcome(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    task_score: float
    success: bool
    moved_object: str | None = None
    subtasks_done: tuple[bool, ...] = ()


# ---------------------------------------------------------------------------------------------- codecs


def pack(message: Mapping[str, Any]) -> bytes:
    return msgpack.packb(message, use_bin_type=True)


def unpack(data: bytes) -> dict[str, Any]:
    out = msgpack.unpackb(data, raw=False, strict_map_key=True)
    if not isinstance(out, dict):
        raise ValueError(f"message is a {type(out).__name__}, expected a map")
    return out


def vector(values: ArrayLike) -> list[float]:
    return np.asarray(values, dtype=np.float64).ravel().tolist()


def encode_png(image: NDArray[np.uint8]) -> bytes:
    img = np.ascontiguousarray(image)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[-1] != 3:
        raise ValueError(f"an RGB frame must be (H, W, 3) uint8, got {img.shape} {img.dtype}")
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG", compress_level=6)
    return buf.getvalue()


def _open_png(data: bytes, modes: tuple[str, ...], size: int | None) -> Image.Image:
    """Open a PNG and check mode and (square) size from its header, before anything is decompressed, so
    a damaged or hostile frame claiming huge dimensions is refused without allocating for it."""
    img = Image.open(io.BytesIO(data), formats=["PNG"])
    if img.mode not in modes:
        raise ValueError(f"expected a PNG of mode {' or '.join(modes)}, got {img.mode}")
    if size is not None and img.size != (size, size):
        raise ValueError(f"frame is {img.size[0]}x{img.size[1]}, the episode's image size is {size}")
    return img


def decode_png(data: bytes, size: int | None = None) -> NDArray[np.uint8]:
    """PNG -> (H, W, 3) uint8; ``size`` is the expected side (checked before decoding)."""
    return np.asarray(_open_png(data, ("RGB",), size))


def encode_depth(depth_m: ArrayLike) -> bytes:
    """(H, W) metres -> 16-bit PNG of millimetres; non-finite -> 0 (no depth)."""
    d = np.asarray(depth_m, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"a depth map must be (H, W), got {d.shape}")
    mm = np.where(np.isfinite(d), np.clip(np.rint(d / DEPTH_UNIT_M), 1, _DEPTH_MAX_MM), 0).astype(np.uint16)
    buf = io.BytesIO()
    Image.fromarray(mm).save(buf, format="PNG", compress_level=6)
    return buf.getvalue()


def decode_depth(data: bytes, size: int | None = None) -> NDArray[np.float32]:
    """Inverse of `encode_depth`: float32 metres, NaN where no depth was stored."""
    mm = np.asarray(_open_png(data, ("I;16", "I"), size)).astype(np.float32)
    return np.where(mm > 0, mm * np.float32(DEPTH_UNIT_M), np.float32(np.nan)).astype(np.float32)
