"""Numpy arrays inside pydantic wire models.

`NDArray` fields hold `np.ndarray` in Python. On msgpack wires they travel as raw bytes with dtype and
shape (`shared.wire.codec` packs them); in JSON they are ``{"dtype", "shape", "data": base64}``. Only plain
numeric dtypes are accepted from a wire (never object arrays), and the byte count must match the shape.
"""

from __future__ import annotations

import base64
import binascii
from typing import Annotated, Any

import numpy as np
from pydantic import GetCoreSchemaHandler, GetJsonSchemaHandler, SerializationInfo
from pydantic.json_schema import JsonSchemaValue
from pydantic_core import CoreSchema, core_schema

from shared.wire.array_parts import ALLOWED_DTYPES, array_from_parts


def _validate(value: Any) -> np.ndarray:
    if isinstance(value, np.ndarray):
        if value.dtype.name not in ALLOWED_DTYPES:
            raise ValueError(f"dtype {value.dtype.name!r} not allowed")
        return value
    if isinstance(value, dict):
        missing = {"dtype", "shape", "data"} - set(value)
        if missing:
            raise ValueError(f"array object lacks {sorted(missing)}")
        data = value["data"]
        if isinstance(data, str):
            try:
                data = base64.b64decode(data, validate=True)
            except binascii.Error as exc:
                raise ValueError(f"array data is not valid base64: {exc}") from None
        if not isinstance(data, bytes | bytearray | memoryview):
            raise ValueError("array data must be bytes or base64 text")
        return array_from_parts(str(value["dtype"]), value["shape"], bytes(data))
    if isinstance(value, list | tuple):
        arr = np.asarray(value)
        if arr.dtype.name not in ALLOWED_DTYPES:
            raise ValueError("array lists must be rectangular and numeric")
        return arr
    raise ValueError(f"expected an array, got {type(value).__name__}")


def _serialize(value: np.ndarray, info: SerializationInfo) -> Any:
    if info.mode_is_json():
        arr = np.ascontiguousarray(value)
        return {
            "dtype": arr.dtype.name,
            "shape": list(arr.shape),
            "data": base64.b64encode(arr.tobytes()).decode(),
        }
    return value  # shared.wire.codec packs ndarrays natively


class _NDArraySchema:
    """Pydantic hooks: validate with `_validate`, serialize with `_serialize`, document as an object."""

    def __get_pydantic_core_schema__(self, source: Any, handler: GetCoreSchemaHandler) -> CoreSchema:
        return core_schema.no_info_plain_validator_function(
            _validate,
            serialization=core_schema.plain_serializer_function_ser_schema(_serialize, info_arg=True),
        )

    def __get_pydantic_json_schema__(self, schema: CoreSchema, handler: GetJsonSchemaHandler) -> JsonSchemaValue:
        return {
            "type": "object",
            "properties": {
                "dtype": {"type": "string", "enum": sorted(ALLOWED_DTYPES)},
                "shape": {"type": "array", "items": {"type": "integer", "minimum": 0}},
                "data": {"type": "string", "contentEncoding": "base64"},
            },
            "required": ["dtype", "shape", "data"],
        }


NDArray = Annotated[np.ndarray, _NDArraySchema()]
