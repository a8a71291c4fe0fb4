"""Standardized multi-view observations (paper Eq. implicit_multiview_observation).

Views follow the fixed order (head, left, right). Every view is resized to one square size and
uint8 RGB; a missing view becomes a zero image. The composite is the three views side by side,
(S, 3*S, 3), which the latent-action model and the policy treat as a single image.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray
from PIL import Image

VIEW_ORDER: tuple[str, ...] = ("head", "left", "right")
DEFAULT_IMAGE_SIZE = 64

U8 = NDArray[np.uint8]


def preprocess_view(image: NDArray, size: int = DEFAULT_IMAGE_SIZE) -> U8:
    """Any (H, W, 3) RGB image (uint8, or float in [0, 1]) -> (size, size, 3) uint8."""
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[-1] != 3:
        raise ValueError(f"a view must be (H, W, 3) RGB, got {img.shape}")
    if img.dtype != np.uint8:
        if not np.issubdtype(img.dtype, np.floating):
            raise ValueError(f"a view must be uint8 or float in [0, 1], got {img.dtype}")
        img = (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    if img.shape[:2] != (size, size):
        img = np.asarray(Image.fromarray(img).resize((size, size), Image.Resampling.BILINEAR))
    return img


def composite(views: Mapping[str, NDArray | None], size: int = DEFAULT_IMAGE_SIZE) -> U8:
    """{view: image or None} -> (size, 3*size, 3); views absent from the mapping or None are zero images."""
    unknown = set(views) - set(VIEW_ORDER)
    if unknown:
        raise ValueError(f"unknown views {sorted(unknown)}; the order is {VIEW_ORDER}")
    tiles = [
        preprocess_view(img, size) if (img := views.get(name)) is not None else np.zeros((size, size, 3), np.uint8)
        for name in VIEW_ORDER
    ]
    return np.concatenate(tiles, axis=1)


def split(composite_image: NDArray) -> dict[str, U8]:
    """Inverse of `composite`: (S, 3*S, C) -> {view: (S, S, C)} (also works batched, (..., S, 3S, C))."""
    img = np.asarray(composite_image)
    size = img.shape[-3]
    if img.shape[-2] != len(VIEW_ORDER) * size:
        raise ValueError(f"composite must be (S, {len(VIEW_ORDER)}*S, C), got {img.shape}")
    return {name: img[..., :, i * size : (i + 1) * size, :] for i, name in enumerate(VIEW_ORDER)}


def view_present(views: Mapping[str, NDArray | None]) -> NDArray[np.bool_]:
    """(3,) which views of VIEW_ORDER carry an image (the policy masks the others)."""
    return np.array([views.get(name) is not None for name in VIEW_ORDER])
