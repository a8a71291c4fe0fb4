"""Flow-matching math: the path, the masked loss and the temporal term's axis."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from shared.vlwa.flow import (
    MIN_GAP,
    euler_integrate,
    interpolate,
    masked_fm_loss,
    sample_tau,
    target_velocity,
    temporal_difference,
    velocity_from_clean,
    video_fm_loss,
)


def test_path_endpoints_and_velocity() -> None:
    eps, y = torch.randn(3, 4, 5), torch.randn(3, 4, 5)
    assert torch.equal(interpolate(eps, y, torch.zeros(3)), eps)
    assert torch.allclose(interpolate(eps, y, torch.ones(3)), y)
    tau = torch.tensor([0.2, 0.5, 0.9])
    # d x_tau / d tau is the target velocity.
    dx = (interpolate(eps, y, tau + 1e-3) - interpolate(eps, y, tau)) / 1e-3
    assert torch.allclose(dx, target_velocity(eps, y), atol=1e-2)


def test_masked_loss_matches_formula_and_has_zero_gradient_on_masked_dims() -> None:
    g = torch.Generator().manual_seed(0)
    v_hat = torch.randn(4, 16, 130, generator=g, requires_grad=True)
    v_star = torch.randn(4, 16, 130, generator=g)
    mask = (torch.rand(4, 16, 130, generator=g) > 0.6).float()
    loss = masked_fm_loss(v_hat, v_star, mask)
    expected = torch.stack([((mask[i] * (v_hat[i] - v_star[i])) ** 2).sum() / mask[i].sum() for i in range(4)]).mean()
    assert torch.allclose(loss, expected)
    loss.backward()
    assert v_hat.grad is not None
    assert torch.count_nonzero(v_hat.grad[mask == 0]) == 0
    assert torch.count_nonzero(v_hat.grad[mask == 1]) > 0


def test_masked_loss_ignores_values_on_masked_dims() -> None:
    v_hat, v_star = torch.randn(2, 8, 130), torch.randn(2, 8, 130)
    mask = torch.zeros(2, 8, 130)
    mask[:, :, 54:68] = 1.0
    changed = v_hat.clone()
    changed[mask == 0] += 100.0
    assert torch.equal(masked_fm_loss(v_hat, v_star, mask), masked_fm_loss(changed, v_star, mask))
    assert masked_fm_loss(v_hat, v_star, torch.zeros_like(mask)) == 0.0


def test_temporal_term_differences_the_time_axis_not_the_channels() -> None:
    B, K, N, c = 2, 4, 3, 5
    v_star = torch.randn(B, K, N, c)
    # An error that is the same at every time step but varies across channels: a time-axis difference
    # cancels it, a channel-axis difference (the public implementation's mistake) would not.
    per_channel = torch.arange(c, dtype=torch.float32).view(1, 1, 1, c).expand(B, K, N, c)
    fm, td = video_fm_loss(v_star + per_channel, v_star, lambda_temporal=1.0)
    assert fm > 0
    assert td.abs() < 1e-10
    channel_axis = (per_channel.diff(dim=-1) ** 2).mean()
    assert channel_axis > 0.5
    # An error that changes over time but is the same in every channel: only the time axis sees it.
    per_step = torch.arange(K, dtype=torch.float32).view(1, K, 1, 1).expand(B, K, N, c)
    _, td_time = video_fm_loss(v_star + per_step, v_star, lambda_temporal=1.0)
    assert torch.allclose(td_time, torch.tensor(1.0))  # every adjacent difference is exactly 1
    assert (per_step.diff(dim=-1) ** 2).sum() == 0


def test_temporal_difference_is_adjacent_positions() -> None:
    v = torch.tensor([[[[1.0]], [[4.0]], [[9.0]]]])  # (1, K=3, 1, 1)
    assert torch.equal(temporal_difference(v, 1).flatten(), torch.tensor([3.0, 5.0]))


def test_video_loss_counts_only_valid_tokens() -> None:
    v_hat, v_star = torch.randn(2, 3, 6, 4), torch.randn(2, 3, 6, 4)
    valid = torch.ones(2, 6, dtype=torch.bool)
    valid[:, 4:] = False
    changed = v_hat.clone()
    changed[:, :, 4:] += 50.0
    a = video_fm_loss(v_hat, v_star, 1.0, valid)
    b = video_fm_loss(changed, v_star, 1.0, valid)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])


@settings(max_examples=20, deadline=None)
@given(steps=st.integers(1, 20), slope=st.floats(-3, 3))
def test_euler_is_exact_for_constant_velocity(steps: int, slope: float) -> None:
    x0 = torch.randn(2, 3)
    out = euler_integrate(lambda x, tau: torch.full_like(x, slope), x0, steps)
    assert torch.allclose(out, x0 + slope, atol=1e-5)


def test_velocity_from_the_exact_clean_sample_is_the_target_velocity() -> None:
    eps, y = torch.randn(4, 6, 3), torch.randn(4, 6, 3)
    tau = torch.tensor([0.0, 0.3, 0.7, 0.94])
    x = interpolate(eps, y, tau)
    assert torch.allclose(velocity_from_clean(y, x, tau), target_velocity(eps, y), atol=1e-5)
    # Near tau = 1 the divisor is bounded, so a wrong estimate cannot blow up.
    v = velocity_from_clean(y + 1.0, x, torch.full((4,), 1.0))
    assert v.abs().max() <= (y + 1.0 - x).abs().max() / MIN_GAP + 1e-4


def test_tau_schedules_have_their_stated_distributions() -> None:
    n = 200_000
    uniform = sample_tau(n, torch.Generator().manual_seed(0))
    heavy = sample_tau(n, torch.Generator().manual_seed(0), schedule="noise_heavy")
    for tau in (uniform, heavy):
        assert float(tau.min()) >= 0.0 and float(tau.max()) <= 1.0
    assert abs(float(uniform.mean()) - 0.5) < 0.01
    # Beta(1, 3): mean 1/4 and P(tau < 1/2) = 1 - (1/2)^3.
    assert abs(float(heavy.mean()) - 0.25) < 0.01
    assert abs(float((heavy < 0.5).float().mean()) - 0.875) < 0.01
    # Its density times the velocity loss's 1 / (1 - tau)^2 weight is flat: equal mass of weight per tau bin.
    w = 1.0 / (1.0 - heavy.clamp_max(0.95)) ** 2
    bins = torch.bucketize(heavy, torch.tensor([0.25, 0.5, 0.75]))
    mass = torch.stack([w[bins == b].sum() for b in range(3)]) / n  # the last bin is clamped: left out
    assert float(mass.max() / mass.min()) < 1.1


def test_an_unknown_tau_schedule_is_refused() -> None:
    with pytest.raises(ValueError, match="tau schedule"):
        sample_tau(4, schedule="cosine")
