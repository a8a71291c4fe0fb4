"""The networks learn: the policy, the LAM and the LAC-WM each overfit a small fixed batch.

Plumbing tests (shapes, keys, step counts) pass just as well when no optimiser step changes anything;
these fail unless gradient steps drive the loss down by a stated factor. Each objective is made a
deterministic function of the weights (the same noise, flow times and dropout draws at every step),
so what falls is the fit, not sampling luck.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor, nn

from shared.vlwa import VLWAPolicy
from shared.vlwa.config import LAMConfig, WMConfig
from shared.vlwa.lam import LatentActionModel
from shared.vlwa.wm import LACWM
from tests.vlwa.test_lam import _pair
from tests.vlwa.test_policy import _train_samples
from tests.vlwa.test_wm import K, _future


def fit(params: list[nn.Parameter], loss: Callable[[], Tensor], steps: int, lr: float) -> tuple[float, float]:
    """(first, last) loss of `steps` AdamW steps on a fixed objective."""
    opt = torch.optim.AdamW(params, lr=lr, weight_decay=0.0)
    first = last = float("nan")
    for i in range(steps):
        opt.zero_grad()
        value = loss()
        value.backward()
        opt.step()
        last = float(value)
        if i == 0:
            first = last
    final = float(loss().detach())
    print(f"loss {first:.4f} -> {final:.4f} ({first / final:.1f}x) in {steps} steps")
    return first, final


def test_the_policy_overfits_a_small_batch(random_views, random_state, rng) -> None:
    torch.manual_seed(0)
    policy = VLWAPolicy.random_init(seed=1)
    batch = policy.precompute_wm_features(policy.prepare(_train_samples(policy, rng, random_views, random_state)))
    params = [p for p in policy.model.parameters() if p.requires_grad]
    first, last = fit(params, lambda: policy.loss(batch, generator=torch.Generator().manual_seed(0))[0], 60, 1e-3)
    assert last < first / 20, (first, last)


def test_the_latent_action_model_overfits_a_small_batch() -> None:
    torch.manual_seed(0)
    lam = LatentActionModel(LAMConfig())
    o_t, o_t1 = _pair(2)
    present = torch.ones(2, 3, dtype=torch.bool)
    depth = torch.rand(2, 64, 192, generator=torch.Generator().manual_seed(2))

    def loss() -> Tensor:
        return lam.loss(o_t, o_t1, present, depth_t1=depth, generator=torch.Generator().manual_seed(1))[0]

    first, last = fit(list(lam.parameters()), loss, 60, 1e-3)
    assert last < first / 2.5, (first, last)


def test_the_world_model_overfits_a_small_batch(tokenizer, random_observation, rng) -> None:
    torch.manual_seed(0)
    cfg = WMConfig()
    wm = LACWM(cfg)
    obs = random_observation(rng, tokenizer, 3)
    future, current = _future(3, cfg), _future(3, cfg)[:, 0]
    latents = torch.randn(3, K, cfg.z_dim)
    ones = torch.ones(3, dtype=torch.bool)

    def loss() -> Tensor:
        return wm.loss(
            obs, future, latents=latents, has_text=ones, has_latent=ones, current=current,
            generator=torch.Generator().manual_seed(0),
        )[0]  # fmt: skip

    first, last = fit(list(wm.parameters()), loss, 60, 1e-3)
    assert last < first / 6, (first, last)
