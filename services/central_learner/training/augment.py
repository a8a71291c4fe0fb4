"""Image augmentation for stages 2-3: a random shift of every view, and photometric jitter.

A shift of up to `max_shift` pixels, drawn per sample and view, keeps what a policy needs (where the
gripper is relative to the object in the same view) and removes what it should not memorise (the exact
pixel where an object sat in a demonstration). Photometric jitter (brightness, contrast, per-channel
colour gains, drawn per sample and view) covers lighting and tables the demonstrations never showed.
Both are deterministic under the caller's generator, and an absent view (a zero image) stays zero. The
frozen LAC-WM features were computed on the unaugmented images once; they are a side input and stay.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as nnf
from torch import Tensor

from services.central_learner.training.recipe import Photometric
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


def photometric(images: Tensor, jitter: Photometric, rng: np.random.Generator) -> Tensor:
    """(B, S, 3S, 3) uint8 composites -> the same with every view's brightness, contrast and colour jittered."""
    if jitter.off:
        return images
    B, S, W, C = images.shape
    V = W // S
    if V != NUM_VIEWS or C != 3:
        raise ValueError(f"photometric: expected (B, S, {NUM_VIEWS}S, 3) composites, got {tuple(images.shape)}")

    def factor(strength: float, channels: int = 1) -> Tensor:
        draw = rng.uniform(1 - strength, 1 + strength, size=(B, 1, V, 1, channels))
        return torch.from_numpy(draw.astype(np.float32))

    views = images.view(B, S, V, S, C).float()
    mean = views.mean(dim=(1, 3, 4), keepdim=True)
    out = ((views - mean) * factor(jitter.contrast) + mean) * factor(jitter.brightness) * factor(jitter.color, C)
    return out.round().clamp(0, 255).to(torch.uint8).view(B, S, W, C)
