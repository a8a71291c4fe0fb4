"""Flow matching: the linear path, the paper's losses, and Euler integration (pure functions).

Path (paper Eq. flow_matching_path): x_tau = (1 - tau) eps + tau y, target velocity v* = y - eps,
tau ~ U(0, 1) or a noise-heavy schedule (`sample_tau`); tau = 0 is noise and tau = 1 is data, so
sampling integrates from 0 to 1.

The networks output a clean-sample estimate y_hat and the velocity is derived from it,
v_hat = (y_hat - x_tau) / (1 - tau) (`velocity_from_clean`), which is exactly the velocity of the
path through x_tau towards y_hat. The losses stay the paper's losses on velocities. Predicting y
directly is far more sample-efficient at this training budget: at tau = 0 the network only has to
produce E[y | context] instead of also learning to pass -eps through all its layers (measured here:
with direct velocity prediction, 600 steps left the sampled chunk worse than a constant).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from shared.vlwa.config import TAU_SCHEDULES


def sample_tau(
    batch: int,
    generator: torch.Generator | None = None,
    device: torch.device | None = None,
    schedule: str = "uniform",
) -> Tensor:
    """(batch,) flow times: ``"uniform"`` U(0, 1); ``"noise_heavy"`` density 3 (1 - tau)^2 (Beta(1, 3)).

    Why the second: with the clean-sample parameterisation the velocity error is the clean-sample error
    divided by (1 - tau), so under U(0, 1) a sample's weight on what the network must learn grows as
    1 / (1 - tau)^2, and about half of all gradient comes from tau > 0.95, where the input already holds
    95% of the answer, and 1/39 from tau < 0.5, where the network must infer the answer from its context.
    Beta(1, 3) cancels that weight (the expected weight on the clean-sample error is the same at every
    tau), in the spirit of pi0's noise-heavy Beta schedule; the per-sample loss stays the paper's."""
    u = torch.rand(batch, generator=generator, device=device)
    if schedule == "uniform":
        return u
    if schedule == "noise_heavy":
        return 1.0 - u.pow(1.0 / 3.0)
    raise ValueError(f"unknown tau schedule {schedule!r}; known: {TAU_SCHEDULES}")


def interpolate(eps: Tensor, y: Tensor, tau: Tensor) -> Tensor:
    """x_tau = (1 - tau) eps + tau y, with tau (B,) or per token (B, H) broadcast over the trailing dims."""
    t = tau.view(*tau.shape, *([1] * (y.dim() - tau.dim())))
    return (1.0 - t) * eps + t * y


def target_velocity(eps: Tensor, y: Tensor) -> Tensor:
    return y - eps


MIN_GAP = 0.05
"""Smallest 1 - tau divided by in `velocity_from_clean` (bounds the error gain near tau = 1)."""


def velocity_from_clean(y_hat: Tensor, x_tau: Tensor, tau: Tensor) -> Tensor:
    """v_hat = (y_hat - x_tau) / max(1 - tau, MIN_GAP); tau scalar, (B,) or per token (B, H), broadcast over
    the trailing dims."""
    gap = (1.0 - tau).clamp_min(MIN_GAP)
    if 0 < gap.dim() < x_tau.dim():
        gap = gap.view(*gap.shape, *([1] * (x_tau.dim() - gap.dim())))
    return (y_hat - x_tau) / gap


def masked_fm_loss(v_hat: Tensor, v_star: Tensor, mask: Tensor) -> Tensor:
    """Paper Eq. masked_flow_matching: mean over samples of ||M (v_hat - v*)||^2 / ||M||_1.

    v_hat, v_star, mask: (B, H, D); mask is the 0/1 validity of each action dimension. A sample whose
    mask is all zero contributes 0 (its denominator is clamped to 1).
    """
    sq = (mask * (v_hat - v_star)).square().flatten(1).sum(1)
    return (sq / mask.flatten(1).sum(1).clamp_min(1.0)).mean()


def temporal_difference(v: Tensor, time_dim: int = 1) -> Tensor:
    """Delta v_i = v_{i+1} - v_i between adjacent positions along the time axis."""
    n = v.shape[time_dim]
    return v.narrow(time_dim, 1, n - 1) - v.narrow(time_dim, 0, n - 1)


def video_fm_loss(
    v_hat: Tensor, v_star: Tensor, lambda_temporal: float, valid: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """LAC-WM objective (paper Eq. implicit_lacwm_objective): velocity term and temporal-difference term.

    v_hat, v_star: (B, K, N, c) velocities of K future frames, N tokens each, c channels. The
    differences are taken along K, the time axis. valid: optional (B, N) tokens that count (tokens of
    absent views do not). Both terms are means over the counted elements (the paper's sums up to a
    constant). Returns (velocity term, temporal term); the loss is ``fm + lambda_temporal * td``.
    """
    if v_hat.shape != v_star.shape or v_hat.dim() != 4:
        raise ValueError(f"video_fm_loss: expected two (B, K, N, c) tensors, got {v_hat.shape}, {v_star.shape}")
    w = torch.ones_like(v_hat[:, :1, :, :1]) if valid is None else valid[:, None, :, None].to(v_hat.dtype)
    fm = (w * (v_hat - v_star).square()).sum() / (w.sum() * v_hat.shape[1] * v_hat.shape[3]).clamp_min(1.0)
    if v_hat.shape[1] < 2 or lambda_temporal == 0.0:
        return fm, v_hat.new_zeros(())
    d = temporal_difference(v_hat, 1) - temporal_difference(v_star, 1)
    td = (w * d.square()).sum() / (w.sum() * d.shape[1] * d.shape[3]).clamp_min(1.0)
    return fm, td


def euler_integrate(velocity: Callable[[Tensor, Tensor], Tensor], x0: Tensor, steps: int) -> Tensor:
    """Integrate dx/dtau = velocity(x, tau) from tau = 0 (noise x0) to tau = 1 with `steps` Euler steps."""
    if steps < 1:
        raise ValueError(f"euler_integrate: steps must be >= 1, got {steps}")
    x = x0
    dt = 1.0 / steps
    for k in range(steps):
        tau = torch.full((x.shape[0],), k * dt, dtype=x.dtype, device=x.device)
        x = x + dt * velocity(x, tau)
    return x
