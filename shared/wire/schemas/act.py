"""`POST /act`: request and response of the inference service (JSON or msgpack, same schema)."""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

from shared.core.embodiments import EMBODIMENTS
from shared.core.views import VIEW_ORDER
from shared.wire.schemas.common import Id
from shared.wire.schemas.wire_bytes import WireBytes

MAX_INSTRUCTION_CHARS = 512
MAX_IMAGE_BYTES = 4 * 1024 * 1024

Matrix4 = Annotated[
    list[Annotated[list[float], Field(min_length=4, max_length=4)]],
    Field(min_length=4, max_length=4, description="4x4 homogeneous pose, row-major"),
]


class ImageData(BaseModel):
    """One camera view: PNG or JPEG bytes, or raw uint8 pixels with their shape (H, W, 3)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    format: Literal["png", "jpeg", "raw"]
    data: Annotated[WireBytes, Field(description="base64 in JSON, raw bytes in msgpack")]
    shape: tuple[int, int, int] | None = Field(None, description="(H, W, 3); required for raw")

    @field_validator("data")
    @classmethod
    def _size(cls, v: bytes) -> bytes:
        if not v:
            raise ValueError("image data is empty")
        if len(v) > MAX_IMAGE_BYTES:
            raise ValueError(f"image data of {len(v)} bytes exceeds {MAX_IMAGE_BYTES}")
        return v

    @model_validator(mode="after")
    def _raw_needs_shape(self) -> ImageData:
        if self.format == "raw":
            if self.shape is None:
                raise ValueError("raw images need a shape (H, W, 3)")
            h, w, c = self.shape
            if c != 3 or h <= 0 or w <= 0:
                raise ValueError(f"raw image shape must be (H, W, 3) with H, W > 0, got {self.shape}")
            if h * w * c != len(self.data):
                raise ValueError(f"raw image of shape {self.shape} needs {h * w * c} bytes, got {len(self.data)}")
        return self


class RTCPrefix(BaseModel):
    """Real-time chunking: the new chunk is inpainted onto what the previous one still has to run."""

    model_config = ConfigDict(extra="forbid")

    actions: list[list[float]] = Field(
        min_length=1,
        description="(P, d_e) native targets of the previous chunk not yet executed when this request's observation "
        "was taken, in order (ee targets in this request's conditioning camera frame); 1 <= P <= the horizon",
    )
    delay: int = Field(
        ge=0,
        description="how many of `actions` execute before this chunk arrives, in control steps, counted from the "
        "actions the robot consumed while earlier requests were in flight (not from wall time); <= P",
    )
    model_version: int = Field(ge=0, description="the VLWA version that produced `actions` (another is refused, 409)")

    @model_validator(mode="after")
    def _delay_within(self) -> RTCPrefix:
        if self.delay > len(self.actions):
            raise ValueError(f"delay {self.delay} exceeds the {len(self.actions)} actions of the prefix")
        if not all(math.isfinite(x) for row in self.actions for x in row):
            raise ValueError("actions must be finite")
        return self


class ActRequest(BaseModel):
    """Everything the policy needs for one action chunk, plus ids for tracing."""

    model_config = ConfigDict(extra="forbid")

    embodiment: str = Field(description=f"one of {sorted(EMBODIMENTS)}")
    instruction: str = Field(min_length=1, max_length=MAX_INSTRUCTION_CHARS)
    state: list[float] = Field(description="native proprio state (d_e values, see shared.core.embodiments)")
    images: dict[str, ImageData] = Field(description=f"views by name, from {list(VIEW_ORDER)}")
    camera_world: Matrix4 | None = Field(
        None,
        description="pose of the conditioning (head) camera in the world; if given, ee targets "
        "are also returned in the world frame",
    )
    mode: Literal["eval", "explore"] = "eval"
    client_id: Id = "anonymous"
    episode_id: Id | None = None
    step: int = Field(0, ge=0)
    residual_adapter: Id | None = Field(None, description="name of an edge's residual adapter to apply")
    return_embedding: bool = Field(False, description="also return the policy's visual embedding")
    seed: int | None = Field(None, ge=0, le=2**31 - 1, description="noise seed, for reproducible chunks")
    noise_scale: float = Field(
        1.0, ge=0.0, le=1.0, description="scale of the flow's starting noise: 1 samples the policy, 0 its one chunk"
    )
    rtc: RTCPrefix | None = Field(
        None, description="real-time chunking: the previous chunk's unexecuted rest (the answer begins with its delay)"
    )

    @field_validator("embodiment")
    @classmethod
    def _known_embodiment(cls, v: str) -> str:
        if v not in EMBODIMENTS:
            raise ValueError(f"unknown embodiment {v!r}; known: {sorted(EMBODIMENTS)}")
        return v

    @field_validator("state")
    @classmethod
    def _state_length(cls, v: list[float], info: ValidationInfo) -> list[float]:
        emb = EMBODIMENTS.get(info.data.get("embodiment", ""))
        if emb is not None and len(v) != emb.native_dim:
            raise ValueError(f"state has {len(v)} values, {emb.name} needs {emb.native_dim}")
        if not all(math.isfinite(x) for x in v):
            raise ValueError("state values must be finite")
        return v

    @field_validator("rtc")
    @classmethod
    def _prefix_width(cls, v: RTCPrefix | None, info: ValidationInfo) -> RTCPrefix | None:
        emb = EMBODIMENTS.get(info.data.get("embodiment", ""))
        if v is not None and emb is not None:
            bad = [i for i, row in enumerate(v.actions) if len(row) != emb.native_dim]
            if bad:
                raise ValueError(f"actions rows {bad[:5]} do not have the {emb.native_dim} values {emb.name} needs")
        return v

    @field_validator("images")
    @classmethod
    def _views_match(cls, v: dict[str, ImageData], info: ValidationInfo) -> dict[str, ImageData]:
        unknown = sorted(set(v) - set(VIEW_ORDER))
        if unknown:
            raise ValueError(f"unknown views {unknown}; views are {list(VIEW_ORDER)}")
        emb = EMBODIMENTS.get(info.data.get("embodiment", ""))
        missing = [name for name in emb.views if name not in v] if emb is not None else []
        if missing:
            raise ValueError(f"missing views {missing} that {emb.name} provides")
        return v


class Timing(BaseModel):
    decode_ms: float
    queue_ms: float
    model_ms: float
    total_ms: float


class ActResponse(BaseModel):
    """The chunk in native units and canonical form, and which weights produced it."""

    native: list[list[float]] = Field(description="(H, d_e); ee targets in the conditioning camera frame")
    native_world: list[list[float]] | None = Field(
        None, description="(H, d_e) with ee targets in the world frame (when camera_world was given)"
    )
    canonical: list[list[float]] = Field(description="(H, 130); ee slots chunk-relative to E_t")
    base_canonical: list[list[float]] | None = Field(None, description="the VLWA chunk before the residual")
    embedding: list[float] | None = None
    model_version: int
    residual_version: int | None = None
    timing: Timing
