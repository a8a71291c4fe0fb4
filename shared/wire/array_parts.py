"""A numpy array from its wire parts (dtype, shape, bytes), refusing what a wire must not carry."""

from __future__ import annotations

import numpy as np

ALLOWED_DTYPES = frozenset(
    {"bool", "uint8", "int8", "uint16", "int16", "uint32", "int32", "int64", "float16", "float32", "float64"}
)
MAX_ARRAY_BYTES = 256 * 1024 * 1024


def array_from_parts(dtype: str, shape: list[int] | tuple[int, ...], data: bytes) -> np.ndarray:
    """Rebuild an array from wire parts, refusing unknown dtypes and size mismatches."""
    dt = np.dtype(dtype)
    if dt.name not in ALLOWED_DTYPES:
        raise ValueError(f"dtype {dtype!r} not allowed; allowed: {sorted(ALLOWED_DTYPES)}")
    if not isinstance(shape, list | tuple) or any(not isinstance(n, int) or n < 0 for n in shape):
        raise ValueError(f"shape must be a list of non-negative ints, got {shape!r}")
    expected = int(np.prod(shape, dtype=np.int64)) * dt.itemsize
    if expected > MAX_ARRAY_BYTES:
        raise ValueError(f"array of {expected} bytes exceeds the {MAX_ARRAY_BYTES}-byte limit")
    if len(data) != expected:
        raise ValueError(f"array data has {len(data)} bytes, shape {list(shape)} of {dt.name} needs {expected}")
    return np.frombuffer(data, dtype=dt).reshape(shape).copy()
