"""Real-time chunking (Black, Galliker, Levine 2025, "Real-Time Execution of Action Chunking Flow
Policies"): a new chunk is sampled while the previous one still runs, inpainted onto the previous chunk's
not-yet-executed actions, with no retraining. Pure functions of the method; the sampler that uses them is
`ActionExpert.sample_inpainted`.

Index i of the new chunk is control step i after its observation. The previous chunk still holds P
actions for steps 0..P-1 (its unexecuted rest); `delay` d of them run while the new chunk is computed.
The soft mask W weighs how much the new chunk must agree with them:

- i < d: W = 1 (frozen: these steps will have run by the time the chunk arrives);
- d <= i < P: W = c (e^c - 1) / (e - 1) with c = (P - i) / (P - d + 1), decaying towards 0 over the
  overlap, so the new chunk leaves the old plan smoothly;
- i >= P: W = 0 (the previous chunk has nothing there).

Each Euler step of the flow (tau = 0 noise, 1 data) is guided (Pi-GDM): with the clean estimate
y_hat = x + (1 - tau) v, the velocity gains w(tau) (dy_hat/dx)^T [W (y - y_hat)], with
w(tau) = min(cap, (1 - tau) / (tau r^2)) and r^2 = (1 - tau)^2 / (tau^2 + (1 - tau)^2).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

DEFAULT_CAP = 5.0
"""the guidance weight's cap (beta in the paper; its experiments use 5)"""


def prefix_weights(horizon: int, prefix_len: int, delay: int) -> Tensor:
    """(horizon,) soft mask W for a previous chunk of `prefix_len` unexecuted actions, `delay` of them frozen."""
    if not 0 <= delay <= prefix_len <= horizon:
        raise ValueError(f"rtc: need 0 <= delay <= prefix length <= horizon, got {delay}, {prefix_len}, {horizon}")
    i = torch.arange(horizon, dtype=torch.float32)
    c = (prefix_len - i) / (prefix_len - delay + 1)
    w = c * torch.expm1(c) / (math.e - 1.0)
    w = torch.where(i < delay, torch.ones_like(w), w)
    return torch.where(i >= prefix_len, torch.zeros_like(w), w)


def guidance_weight(tau: Tensor, cap: float = DEFAULT_CAP) -> Tensor:
    """min(cap, (1 - tau) / (tau r^2)), r^2 = (1 - tau)^2 / (tau^2 + (1 - tau)^2); `cap` at tau = 0."""
    one_minus = 1.0 - tau
    r2 = one_minus.square() / (tau.square() + one_minus.square())
    raw = one_minus / (tau * r2)
    return torch.where(tau > 0, raw, torch.full_like(tau, math.inf)).clamp(max=cap)
