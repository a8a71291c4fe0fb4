"""Random view shifts: per view, a translated copy of that view only (replicated border), zero shift = identity."""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from services.central_learner.training.augment import photometric, random_shift
from services.central_learner.training.recipe import Photometric


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 3), st.integers(0, 10_000))
def test_every_view_is_a_shifted_copy_of_itself(shift: int, seed: int) -> None:
    S = 8
    images = torch.from_numpy(np.random.default_rng(seed).integers(0, 256, (2, S, 3 * S, 3), dtype=np.uint8))
    images[:, :, S : 2 * S] = 0  # an absent view stays a zero image
    out = random_shift(images, shift, np.random.default_rng(seed))
    assert out.shape == images.shape and out.dtype == torch.uint8
    assert (out[:, :, S : 2 * S] == 0).all()
    for b in range(2):
        for v in (0, 2):
            src = images[b, :, v * S : (v + 1) * S]
            dst = out[b, :, v * S : (v + 1) * S]
            padded = torch.nn.functional.pad(src.permute(2, 0, 1)[None].float(), (shift,) * 4, mode="replicate")[0]
            crops = [
                padded[:, y : y + S, x : x + S].permute(1, 2, 0).to(torch.uint8)
                for y in range(2 * shift + 1)
                for x in range(2 * shift + 1)
            ]
            assert any(torch.equal(dst, c) for c in crops)
    if shift == 0:
        assert torch.equal(out, images)


def _composites(seed: int, low: int = 0, high: int = 256) -> torch.Tensor:
    S = 8
    images = torch.from_numpy(np.random.default_rng(seed).integers(low, high, (3, S, 3 * S, 3), dtype=np.uint8))
    images[:, :, S : 2 * S] = 0  # an absent view
    return images


@settings(max_examples=25, deadline=None)
@given(
    st.floats(0, 0.9), st.floats(0, 0.9), st.floats(0, 0.9), st.integers(0, 10_000),
)  # fmt: skip
def test_photometric_jitter_is_seeded_bounded_and_leaves_absent_views_zero(
    brightness: float, contrast: float, color: float, seed: int
) -> None:
    images = _composites(seed)
    jitter = Photometric(brightness=brightness, contrast=contrast, color=color)
    out = photometric(images, jitter, np.random.default_rng(seed))
    assert out.shape == images.shape and out.dtype == torch.uint8
    assert (out[:, :, 8:16] == 0).all()
    assert torch.equal(out, photometric(images, jitter, np.random.default_rng(seed)))  # deterministic under a seed
    if jitter.off:
        assert torch.equal(out, images)


@settings(max_examples=25, deadline=None)
@given(st.floats(0.05, 0.5), st.integers(0, 10_000))
def test_brightness_scales_each_view_by_one_factor_within_its_range(strength: float, seed: int) -> None:
    images = _composites(seed, high=128)  # no clipping at 255 for factors up to 1.5
    out = photometric(images, Photometric(brightness=strength), np.random.default_rng(seed))
    factors = set()
    for b in range(3):
        for v in (0, 2):
            src, dst = images[b, :, v * 8 : (v + 1) * 8].float(), out[b, :, v * 8 : (v + 1) * 8].float()
            ratio = dst.sum() / src.sum()
            assert 1 - strength - 0.02 <= ratio <= 1 + strength + 0.02
            assert (dst - src * ratio).abs().max() <= 1.0  # one factor per view (up to rounding)
            factors.add(round(float(ratio), 3))
    assert len(factors) > 1  # drawn per sample and view


def test_contrast_keeps_a_views_mean_and_colour_gains_act_per_channel() -> None:
    images = _composites(0, low=64, high=192)  # no clipping for contrast factors up to 1.5
    low = photometric(images, Photometric(contrast=0.5), np.random.default_rng(1))
    view, jittered = images[:, :, :8].float(), low[:, :, :8].float()
    assert torch.allclose(view.mean(dim=(1, 2, 3)), jittered.mean(dim=(1, 2, 3)), atol=1.0)
    coloured = photometric(images, Photometric(color=0.5), np.random.default_rng(2))[:, :, :8].float()
    gains = coloured.sum(dim=(1, 2)) / view.sum(dim=(1, 2))  # (B, 3): one gain per sample and channel
    assert ((gains - gains.mean(dim=1, keepdim=True)).abs() > 0.01).any()
