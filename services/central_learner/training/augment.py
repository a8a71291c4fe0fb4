"""Image augmentation for stages 2-3: a random shift of every view (pad by replication, crop back).

A shift of up to `max_shift` pixels, drawn per sample and view, keeps what a policy needs (where the
gripper is relative to the object in the same view) and removes what it should not memorise (the exact
pixel where an object sat in a demonstration). The frozen LAC-WM features were computed on the
unshifted images once; they are a side input and stay as they are.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as nnf
from torch import Tensor

from shared.vlwa.observation import NUM_VIEWS


def random_shift(images: Tensor, max_shift: int, rng: np.random.Generator) -> Tensor:
    """(B, S, 3S, 3) uint8 composites -> the same, every view shifted by (dy, dx) in [-max_shift, max_shift]."""
    if max_shift == 0:
        return images
    B, S, W, C = images.shape
    V = W // S
    if V != NUM_VIEWS or C != 3:
        raise ValueError(f"random_shift: expected (B, S, {NUM_VIEWS}S, 3) composites, got {tuple(images.shape)}")
    views = images.view(B, S, V, S, C).permute(0, 2, 4, 1, 3).reshape(B * V, C, S, S).float()
    padded = nnf.pad(views, (max_shift,) * 4, mode="replicate")
    dy, dx = (rng.integers(0, 2 * max_shift + 1, size=B * V) for _ in range(2))
    out = torch.stack([padded[i, :, y : y + S, x : x + S] for i, (y, x) in enumerate(zip(dy, dx, strict=True))])
    return out.to(torch.uint8).view(B, V, C, S, S).permute(0, 3, 1, 4, 2).reshape(B, S, W, C)
