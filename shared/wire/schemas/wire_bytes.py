"""Bytes fields that are raw on msgpack wires and base64 text in JSON."""

from __future__ import annotations

import base64
import binascii
from typing import Annotated, Any

from pydantic import BeforeValidator, PlainSerializer, SerializationInfo, WithJsonSchema


def _validate(value: Any) -> bytes:
    if isinstance(value, bytes | bytearray | memoryview):
        return bytes(value)
    if isinstance(value, str):
        try:
            return base64.b64decode(value, validate=True)
        except binascii.Error as exc:
            raise ValueError(f"not valid base64: {exc}") from None
    raise ValueError(f"expected bytes or base64 text, got {type(value).__name__}")


def _serialize(value: bytes, info: SerializationInfo) -> Any:
    return base64.b64encode(value).decode() if info.mode_is_json() else value


WireBytes = Annotated[
    bytes,
    BeforeValidator(_validate),
    PlainSerializer(_serialize),
    WithJsonSchema({"type": "string", "contentEncoding": "base64"}),
]
