"""`POST /act`: request and response of the inference service (JSON or msgpack, same schema)."""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal, Union

from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    TypeAdapter,
    ValidationError,
    ValidationInfo,
    create_model,
    field_validator,
    model_validator,
)
from pydantic_core import ErrorDetails

from shared.core.embodiments import EMBODIMENTS, Embodiment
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
    """Real-time chunking: the new chunk is inpainted onto what the previous one still has to run.

    Each embodiment's request carries its own subclass (`rtc` of `ActRequest`), whose rows have that
    embodiment's width in the schema too."""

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


class ActRequestBase(BaseModel):
    """Everything the policy needs for one action chunk, plus ids for tracing: the fields every embodiment's
    request shares. A validated request is one of `ActRequest`'s members, each a subclass of this one."""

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

    # The validators below state each rule in words; the per-embodiment members also state the lengths and
    # views in their JSON schema, so a client generated from the document sends what is accepted.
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


def _exactly(n: int) -> dict[str, int]:
    return {"minItems": n, "maxItems": n}


def _request_of(emb: Embodiment) -> type[ActRequestBase]:
    """`ActRequestBase` narrowed to one embodiment: its tag, state length, views and prefix width."""
    n = emb.native_dim
    row = Annotated[list[float], Field(json_schema_extra=_exactly(n))]
    prefix = create_model(
        f"RTCPrefix_{emb.name}",
        __base__=RTCPrefix,
        __doc__=f"{RTCPrefix.__doc__}\n\nRows of {n} values ({emb.name}).",
        actions=(list[row], RTCPrefix.model_fields["actions"]),  # type: ignore[valid-type]
    )
    views = {"required": list(emb.views), "propertyNames": {"enum": list(VIEW_ORDER)}}
    return create_model(  # type: ignore[call-overload,no-any-return]
        f"ActRequest_{emb.name}",
        __base__=ActRequestBase,
        __doc__=f"A request from {emb.name} ({emb.description}): {n} state values, views {list(emb.views)}.",
        embodiment=(Literal[emb.name], ...),  # type: ignore[valid-type]
        state=(list[float], Field(description=f"native proprio state: {n} values", json_schema_extra=_exactly(n))),
        images=(
            dict[str, ImageData],
            Field(description=f"views by name: {list(emb.views)} required", json_schema_extra=views),
        ),
        rtc=(prefix | None, ActRequestBase.model_fields["rtc"]),
    )


ACT_REQUESTS: dict[str, type[ActRequestBase]] = {name: _request_of(emb) for name, emb in EMBODIMENTS.items()}
"""Each embodiment's request model, by embodiment name."""

ActRequest = Annotated[
    Union[tuple(ACT_REQUESTS.values())],  # type: ignore[valid-type]  # noqa: UP007
    Discriminator("embodiment"),
]
"""`POST /act`'s body: a union discriminated by `embodiment`, so the OpenAPI document states each embodiment's
state length, required views and prefix width. Validate with `ACT_REQUEST`; a validated value is an
`ActRequestBase`."""

ACT_REQUEST: TypeAdapter[ActRequestBase] = TypeAdapter(ActRequest)


def act_request(**fields: Any) -> ActRequestBase:
    """A validated `ActRequest` from its fields (the embodiment picks the member)."""
    return ACT_REQUEST.validate_python(fields)


_TAG_ERRORS = {"union_tag_invalid", "union_tag_not_found"}


def request_errors(exc: ValidationError) -> list[ErrorDetails]:
    """A failed `ACT_REQUEST` validation's errors located as in the body: pydantic puts the member's tag first in
    every location (dropped here), and a missing or unknown embodiment becomes the `embodiment` field's error."""
    return [_as_in_body(e) for e in exc.errors(include_url=False, include_context=False, include_input=False)]


def _as_in_body(error: ErrorDetails) -> ErrorDetails:
    if error["type"] in _TAG_ERRORS:
        return {**error, "loc": ("embodiment",), "msg": f"unknown embodiment; known: {sorted(EMBODIMENTS)}"}
    if error["loc"] and error["loc"][0] in ACT_REQUESTS:
        return {**error, "loc": error["loc"][1:]}
    return error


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
