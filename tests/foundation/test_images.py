import struct
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from shared.wire.images import ImageDecodeError, decode_image, encode_image
from shared.wire.schemas import ImageData


def _png_claiming(width: int, height: int) -> bytes:
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b"")
    )


@settings(max_examples=20, deadline=None)
@given(arrays(np.uint8, st.tuples(st.integers(1, 40), st.integers(1, 40), st.just(3))), st.sampled_from(["png", "raw"]))
def test_lossless_round_trip(img: np.ndarray, fmt: str) -> None:
    np.testing.assert_array_equal(decode_image(encode_image(img, fmt)), img)


def test_jpeg_round_trip_is_close_on_smooth_images() -> None:
    ramp = np.tile(np.linspace(0, 255, 64, dtype=np.uint8)[None, :, None], (64, 1, 3))
    out = decode_image(encode_image(ramp, "jpeg", quality=95))
    assert np.abs(out.astype(int) - ramp).mean() < 2


@pytest.mark.parametrize("side", [2000, 100_000])
def test_huge_claimed_dimensions_are_refused_before_decoding(side: int) -> None:
    with pytest.raises(ImageDecodeError, match="pixel"):
        decode_image(ImageData(format="png", data=_png_claiming(side, side)))


def test_wrong_size_truncated_and_garbage() -> None:
    img = np.zeros((64, 64, 3), np.uint8)
    with pytest.raises(ImageDecodeError, match="expected 32x32"):
        decode_image(encode_image(img), expected=(32, 32))
    with pytest.raises(ImageDecodeError, match="cannot decode"):
        decode_image(ImageData(format="png", data=encode_image(img).data[:60]))
    with pytest.raises(ImageDecodeError, match="cannot decode"):
        decode_image(ImageData(format="jpeg", data=b"definitely not a jpeg"))
    with pytest.raises(ImageDecodeError, match="exceeds"):
        decode_image(encode_image(img, "raw"), max_pixels=100)
