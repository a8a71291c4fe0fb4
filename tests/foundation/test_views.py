import numpy as np
import pytest

from shared.core.views import VIEW_ORDER, composite, preprocess_view, split, view_present


def test_order_and_zero_image_for_missing_view() -> None:
    rng = np.random.default_rng(0)
    head = rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)
    right = rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)
    comp = composite({"head": head, "right": right, "left": None}, size=64)
    assert comp.shape == (64, 192, 3) and comp.dtype == np.uint8
    parts = split(comp)
    assert list(parts) == list(VIEW_ORDER)
    np.testing.assert_array_equal(parts["head"], head)
    np.testing.assert_array_equal(parts["right"], right)
    assert not parts["left"].any()
    assert view_present({"head": head, "right": right}).tolist() == [True, False, True]


def test_uniform_preprocessing_resizes_and_converts() -> None:
    img = np.full((120, 80, 3), 0.5, dtype=np.float32)
    out = preprocess_view(img, 32)
    assert out.shape == (32, 32, 3) and out.dtype == np.uint8
    assert np.all(out == 128)
    comp = composite({"head": img}, size=32)
    assert comp.shape == (32, 96, 3)


def test_split_batched_and_errors() -> None:
    batch = np.zeros((5, 16, 48, 3), np.uint8)
    assert split(batch)["left"].shape == (5, 16, 16, 3)
    with pytest.raises(ValueError, match="unknown views"):
        composite({"back": np.zeros((8, 8, 3), np.uint8)})
    with pytest.raises(ValueError, match="RGB"):
        preprocess_view(np.zeros((8, 8)))
