"""Camera images on the wire: encode for `POST /act`, decode safely on the server.

Decoding checks the claimed dimensions from the PNG/JPEG header *before* decompressing, so an image
that claims huge dimensions (a decompression bomb) is refused without allocating for it.
"""

from __future__ import annotations

import io
import warnings

import numpy as np
from numpy.typing import NDArray
from PIL import Image, UnidentifiedImageError

from shared.wire.schemas.act import ImageData

DEFAULT_MAX_PIXELS = 1024 * 1024
_FORMATS = {"png": "PNG", "jpeg": "JPEG"}


class ImageDecodeError(ValueError):
    """An image that is undecodable, of the wrong format or size, or too large to decode safely."""


def encode_image(image: NDArray[np.uint8], fmt: str = "png", *, quality: int = 90) -> ImageData:
    """(H, W, 3) uint8 -> an `ImageData` (PNG is lossless; raw skips compression entirely)."""
    img = np.ascontiguousarray(image)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"images must be (H, W, 3) uint8, got {img.shape} {img.dtype}")
    if fmt == "raw":
        return ImageData(format="raw", data=img.tobytes(), shape=img.shape)  # type: ignore[arg-type]
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format=_FORMATS[fmt], **({"quality": quality} if fmt == "jpeg" else {}))
    return ImageData(format=fmt, data=buf.getvalue())  # type: ignore[arg-type]


def decode_image(
    payload: ImageData, *, expected: tuple[int, int] | None = None, max_pixels: int = DEFAULT_MAX_PIXELS
) -> NDArray[np.uint8]:
    """`ImageData` -> (H, W, 3) uint8; `expected` (H, W) if the caller needs one size."""
    if payload.format == "raw":
        assert payload.shape is not None  # guaranteed by ImageData's validator
        h, w, _ = payload.shape
        _check_size(h, w, expected, max_pixels)
        return np.frombuffer(payload.data, np.uint8).reshape(payload.shape).copy()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            img = Image.open(io.BytesIO(payload.data), formats=[_FORMATS[payload.format]])
            w, h = img.size  # from the header; nothing decompressed yet
            _check_size(h, w, expected, max_pixels)
            img = img.convert("RGB")
    except ImageDecodeError:
        raise
    except (
        UnidentifiedImageError,
        OSError,
        SyntaxError,
        ValueError,
        Image.DecompressionBombWarning,
        Image.DecompressionBombError,
    ) as exc:
        raise ImageDecodeError(f"cannot decode {payload.format} image: {exc}") from None
    return np.asarray(img, dtype=np.uint8)


def _check_size(h: int, w: int, expected: tuple[int, int] | None, max_pixels: int) -> None:
    if h * w > max_pixels:
        raise ImageDecodeError(f"image of {w}x{h} exceeds the {max_pixels}-pixel limit")
    if expected is not None and (h, w) != tuple(expected):
        raise ImageDecodeError(f"image is {h}x{w}, expected {expected[0]}x{expected[1]}")
