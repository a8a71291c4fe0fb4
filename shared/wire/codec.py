"""Binary encoding of wire models for Zenoh and Redis: msgpack with numpy arrays, schema-validated.

No pickle: arrays travel as msgpack ext type 1 holding ``[dtype, shape, bytes]``; everything else is plain
msgpack. `decode` validates against the pydantic model, so a payload of the wrong schema raises
`DecodeError` (which the transport counts and drops).
"""

from __future__ import annotations

from datetime import datetime
from typing import Any, TypeVar

import msgpack
import numpy as np
from pydantic import BaseModel, ValidationError

from shared.wire.array_parts import array_from_parts

M = TypeVar("M", bound=BaseModel)

_NDARRAY_EXT = 1
MAX_PAYLOAD_BYTES = 512 * 1024 * 1024


class DecodeError(ValueError):
    """A payload that is not valid msgpack, or does not match the expected schema."""


def _default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        arr = np.ascontiguousarray(obj)
        return msgpack.ExtType(_NDARRAY_EXT, msgpack.packb([arr.dtype.name, list(arr.shape), arr.tobytes()]))
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, datetime):
        return obj.isoformat()  # pydantic parses ISO 8601 back into datetime
    raise TypeError(f"cannot encode {type(obj).__name__}")


def _ext_hook(code: int, data: bytes) -> Any:
    if code != _NDARRAY_EXT:
        raise DecodeError(f"unknown msgpack ext type {code}")
    dtype, shape, raw = msgpack.unpackb(data, raw=False)
    return array_from_parts(dtype, shape, raw)


def packb(obj: Any) -> bytes:
    """msgpack with numpy support (for dicts that are not models, e.g. tensor headers)."""
    return msgpack.packb(obj, default=_default, use_bin_type=True)


def unpackb(data: bytes, *, max_bytes: int = MAX_PAYLOAD_BYTES) -> Any:
    if len(data) > max_bytes:
        raise DecodeError(f"payload of {len(data)} bytes exceeds the {max_bytes}-byte limit")
    try:
        return msgpack.unpackb(data, raw=False, ext_hook=_ext_hook, strict_map_key=True)
    except DecodeError:
        raise
    except (ValueError, TypeError, msgpack.UnpackException) as exc:
        raise DecodeError(f"not a valid msgpack payload: {exc}") from None


def encode(msg: BaseModel) -> bytes:
    """A wire model -> msgpack bytes."""
    return packb(msg.model_dump(mode="python"))


def decode(data: bytes, model: type[M], *, max_bytes: int = MAX_PAYLOAD_BYTES) -> M:
    """msgpack bytes -> a validated `model` instance, or `DecodeError`."""
    obj = unpackb(data, max_bytes=max_bytes)
    try:
        return model.model_validate(obj)
    except ValidationError as exc:
        raise DecodeError(f"payload does not match {model.__name__}: {exc.error_count()} errors: {exc}") from None
