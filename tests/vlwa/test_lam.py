"""Latent action model: shapes, the KL term, the losses and the diagnostics."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch.distributions import Normal, kl_divergence

from shared.vlwa.config import LAMConfig
from shared.vlwa.diagnostics import effective_rank, linear_probe_r2
from shared.vlwa.image_losses import (
    box_mean,
    free_bits_kl,
    gaussian_kl,
    l1,
    masked_view_mean,
    moving_mask,
    ssim,
    transition_mean,
)
from shared.vlwa.lam import LatentActionModel, warp_views


def _pair(batch: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    o_t = torch.randint(0, 256, (batch, 64, 192, 3), generator=g, dtype=torch.uint8)
    o_t1 = o_t.clone()
    o_t1[:, 20:30, 20:30] = 255  # something moved in the head view
    return o_t, o_t1


@settings(max_examples=25, deadline=None)
@given(
    mu=st.lists(st.floats(-3, 3), min_size=4, max_size=4),
    logvar=st.lists(st.floats(-4, 2), min_size=4, max_size=4),
)
def test_kl_matches_the_closed_form(mu: list[float], logvar: list[float]) -> None:
    m, lv = torch.tensor([mu], dtype=torch.float64), torch.tensor([logvar], dtype=torch.float64)
    ref = kl_divergence(Normal(m, (0.5 * lv).exp()), Normal(torch.zeros_like(m), torch.ones_like(m))).sum(-1)
    assert torch.allclose(gaussian_kl(m, lv), ref, rtol=1e-9, atol=1e-12)


def test_kl_is_zero_at_the_prior() -> None:
    assert gaussian_kl(torch.zeros(3, 16), torch.zeros(3, 16)).abs().max() == 0


def test_shapes_and_loss_terms() -> None:
    torch.manual_seed(0)
    lam = LatentActionModel(LAMConfig())
    o_t, o_t1 = _pair(2)
    mu, logvar = lam.posterior(o_t, o_t1)
    assert mu.shape == logvar.shape == (2, 16)
    rgb, depth = lam.decode(o_t, mu)
    assert rgb.shape == (2, 3, 32, 96) and depth.shape == (2, 1, 32, 96)  # LAMConfig.resolution
    present = torch.tensor([[True, False, True]] * 2)
    total, terms = lam.loss(
        o_t, o_t1, present, depth_t1=torch.rand(2, 64, 192), generator=torch.Generator().manual_seed(1)
    )
    assert set(terms) == {"l1", "ssim", "motion", "kl", "depth"}
    assert torch.isfinite(total)
    total.backward()
    assert all(p.grad is not None for p in lam.encoder.parameters())
    cfg = lam.config
    expected = (
        cfg.l1_weight * terms["l1"]
        + cfg.ssim_weight * terms["ssim"]
        + cfg.motion_weight * terms["motion"]
        + cfg.beta * terms["kl"]
        + cfg.depth_weight * terms["depth"]
    )
    assert torch.allclose(total, expected)


def test_depth_target_averages_valid_pixels_only() -> None:
    lam = LatentActionModel(LAMConfig())
    depth = torch.zeros(1, 64, 192)
    depth[0, 0, 0] = 1.0  # one valid pixel in the first 2x2 window, three missing
    depth[0, 0, 2:4] = 0.5
    depth[0, 1, 2:4] = 0.5
    d = lam.depth_target(depth)
    assert d.shape == (1, 1, 32, 96)
    assert d[0, 0, 0, 0] == 1.0 / lam.config.depth_scale
    assert d[0, 0, 0, 1] == 0.5 / lam.config.depth_scale
    assert d[0, 0, 1:].eq(0).all()  # no depth stays "no depth"


def test_encode_mean_is_the_deterministic_posterior_mean() -> None:
    torch.manual_seed(0)
    lam = LatentActionModel(LAMConfig()).eval()
    o_t, o_t1 = _pair(3)
    z = lam.encode_mean(o_t, o_t1)
    assert torch.equal(z, lam.encode_mean(o_t, o_t1))
    assert torch.equal(z, lam.posterior(o_t, o_t1)[0])
    assert not z.requires_grad


def test_absent_views_do_not_count_in_the_reconstruction_terms() -> None:
    pred = torch.rand(2, 3, 3, 64, 64)
    target = torch.rand(2, 3, 3, 64, 64)
    present = torch.tensor([[True, False, True], [True, True, False]])
    changed = target.clone()
    changed[0, 1] = 0.0  # absent in sample 0
    changed[1, 2] = 1.0  # absent in sample 1
    for term in (l1, lambda a, b: 1.0 - ssim(a, b)):
        for mean in (masked_view_mean, transition_mean):
            assert torch.equal(mean(term(pred, target), present), mean(term(pred, changed), present))
    changed[0, 0] = 0.0  # present: now it must count
    assert not torch.equal(masked_view_mean(l1(pred, target), present), masked_view_mean(l1(pred, changed), present))


def test_transition_mean_weighs_every_transition_the_same() -> None:
    per_view = torch.tensor([[1.0, 1.0, 1.0], [4.0, 9.0, 9.0], [7.0, 7.0, 7.0]])
    present = torch.tensor([[True, True, True], [True, False, False], [False, False, False]])
    # Sample 0 (three views, mean 1) and sample 1 (one view, 4) count once each; sample 2 has no view.
    assert float(transition_mean(per_view, present)) == pytest.approx(2.5)
    assert float(masked_view_mean(per_view, present)) == pytest.approx(7.0 / 4.0)


def test_reconstruction_gap_reports_all_latents() -> None:
    torch.manual_seed(0)
    lam = LatentActionModel(LAMConfig()).eval()
    o_t, o_t1 = _pair(4)
    gap = lam.reconstruction_gap(o_t, o_t1, torch.ones(4, 3, dtype=torch.bool))
    assert set(gap) == {f"{n}_{m}" for n in ("inferred", "zeroed", "shuffled") for m in ("l1", "motion_l1")}
    assert all(np.isfinite(v) and v >= 0 for v in gap.values())


def test_ssim_is_one_for_identical_images_and_lower_otherwise() -> None:
    x = torch.rand(2, 3, 3, 32, 32)
    assert torch.allclose(ssim(x, x), torch.ones(2, 3), atol=1e-5)
    assert (ssim(x, (x + 0.3 * torch.randn_like(x)).clamp(0, 1)) < 0.9).all()


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 7), st.integers(7, 20), st.integers(7, 20), st.integers(0, 2**31 - 1))
def test_box_mean_is_the_mean_over_each_valid_window(window: int, h: int, w: int, seed: int) -> None:
    t = torch.rand(2, 3, h, w, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    reference = torch.stack(
        [
            torch.stack([t[..., i : i + window, j : j + window].mean(dim=(-2, -1)) for j in range(w - window + 1)], -1)
            for i in range(h - window + 1)
        ],
        -2,
    )
    assert torch.allclose(box_mean(t, window), reference, atol=1e-12)


def test_moving_mask_marks_changed_pixels_only() -> None:
    prev = torch.zeros(1, 1, 3, 16, 16)
    target = prev.clone()
    target[..., 8, 8] = 1.0
    m = moving_mask(target, prev, threshold=0.1, dilate=3)
    assert m[0, 0, 0, 7:10, 7:10].eq(1).all()
    assert m.sum() == 9


def test_effective_rank() -> None:
    rng = np.random.default_rng(0)
    iso = rng.normal(size=(5000, 8))
    assert 7.5 < effective_rank(iso) <= 8.0
    line = rng.normal(size=(500, 1)) * np.ones((1, 8))
    assert abs(effective_rank(line) - 1.0) < 1e-6
    assert effective_rank(np.ones((10, 4))) == 0.0


def test_linear_probe_r2() -> None:
    rng = np.random.default_rng(0)
    z = rng.normal(size=(1000, 16))
    W = rng.normal(size=(16, 3))
    r2 = linear_probe_r2(z, z @ W + 0.01 * rng.normal(size=(1000, 3)))
    assert r2.shape == (3,) and (r2 > 0.99).all()
    noise = linear_probe_r2(z, rng.normal(size=(1000, 2)))
    assert (noise < 0.05).all()


def test_the_warping_decoder_starts_at_the_copy_of_o_t() -> None:
    lam = LatentActionModel(LAMConfig())
    o_t, _ = _pair(2)
    x_t = lam.frames(o_t)
    rgb, _ = lam.decode(o_t, torch.randn(2, lam.config.z_dim))
    torch.testing.assert_close(rgb, x_t, atol=1e-5, rtol=0)


@settings(max_examples=20, deadline=None)
@given(dx=st.integers(-3, 3), dy=st.integers(-3, 3))
def test_warp_views_shifts_each_view_by_whole_pixels_without_crossing_views(dx: int, dy: int) -> None:
    r = 16
    x = torch.rand(1, 3, r, 3 * r, generator=torch.Generator().manual_seed(dx * 7 + dy))
    flow = torch.zeros(1, 2, r, 3 * r)
    flow[:, 0], flow[:, 1] = float(dx), float(dy)
    out = warp_views(x, flow)
    for v in range(3):
        src, dst = x[..., v * r : (v + 1) * r], out[..., v * r : (v + 1) * r]
        # out(i, j) = src(i + dy, j + dx), clamped to the view's own border.
        rows = torch.arange(r).add(dy).clamp(0, r - 1)
        cols = torch.arange(r).add(dx).clamp(0, r - 1)
        torch.testing.assert_close(dst, src[..., rows[:, None], cols[None, :]], atol=1e-5, rtol=0)


def test_the_decoder_kind_is_validated() -> None:
    with pytest.raises(ValueError, match="decoder"):
        LAMConfig(decoder="splat")


def test_free_bits_charge_only_the_nats_above_the_allowance() -> None:
    g = torch.Generator().manual_seed(0)
    mu, logvar = torch.randn(64, 16, generator=g), torch.randn(64, 16, generator=g) * 0.3
    plain = gaussian_kl(mu, logvar).mean()
    torch.testing.assert_close(free_bits_kl(mu, logvar, 0.0), plain)
    # A posterior at the prior costs the allowance of every dimension, and nothing flows back to it.
    at_prior = torch.zeros(8, 16, requires_grad=True)
    cost = free_bits_kl(at_prior, torch.zeros(8, 16), 0.5)
    cost.backward()
    assert float(cost.detach()) == 8.0 and at_prior.grad is not None and float(at_prior.grad.abs().sum()) == 0.0
    # Above the allowance the gradient is the plain KL's.
    big = (mu * 3).requires_grad_(True)
    free_bits_kl(big, logvar, 0.01).backward()
    ref = (mu * 3).requires_grad_(True)
    gaussian_kl(ref, logvar).mean().backward()
    torch.testing.assert_close(big.grad, ref.grad)
