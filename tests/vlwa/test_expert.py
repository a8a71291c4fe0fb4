"""Action expert: cached and uncached integration agree; shapes; the loss respects the mask."""

from __future__ import annotations

import torch

from shared.vlwa.config import ExpertConfig
from shared.vlwa.expert import ActionExpert
from shared.vlwa.flow import euler_integrate


def _inputs(batch: int = 2, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    U_valid = torch.ones(batch, 30, dtype=torch.bool)
    U_valid[0, 20:] = False
    D_valid = torch.ones(batch, 32, dtype=torch.bool)
    return {
        "U": torch.randn(batch, 30, 128, generator=g),
        "U_valid": U_valid,
        "D": torch.randn(batch, 32, 96, generator=g),
        "D_valid": D_valid,
        "state": torch.randn(batch, 130, generator=g),
        "state_mask": (torch.rand(batch, 130, generator=g) > 0.5).float(),
    }


def _expert_inputs_noise(noise_seed: int) -> tuple[ActionExpert, dict[str, torch.Tensor], torch.Tensor]:
    torch.manual_seed(0)
    expert = ActionExpert(ExpertConfig(), vlm_dim=128, wm_dim=96).eval()
    return expert, _inputs(), torch.randn(2, 16, 130, generator=torch.Generator().manual_seed(noise_seed))


def test_cached_and_uncached_integration_agree() -> None:
    expert, inp, noise = _expert_inputs_noise(1)
    with torch.no_grad():
        cached = expert.sample(expert.context(**inp), noise, steps=10)

        def uncached_velocity(x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
            return expert.velocity(expert.context(**inp), x, tau)  # C_t's keys/values rebuilt every step

        uncached = euler_integrate(uncached_velocity, noise, steps=10)
    assert cached.shape == (2, 16, 130)
    assert torch.allclose(cached, uncached, atol=1e-5)
    assert not torch.allclose(cached, noise)


def test_sampling_with_autograd_matches_the_buffered_inference_path() -> None:
    """Without autograd `sample` writes each step's keys into reused buffers; with it, it concatenates."""
    expert, inp, noise = _expert_inputs_noise(2)
    with torch.no_grad():
        buffered = expert.sample(expert.context(**inp), noise, steps=4)
    with_grad = expert.sample(expert.context(**inp), noise, steps=4)
    assert with_grad.requires_grad
    assert torch.allclose(buffered, with_grad.detach(), atol=1e-6)


def test_masked_context_tokens_do_not_matter() -> None:
    torch.manual_seed(0)
    expert = ActionExpert(ExpertConfig(layers=2), vlm_dim=128, wm_dim=96).eval()
    inp = _inputs()
    other = dict(inp)
    other["U"] = inp["U"].clone()
    other["U"][0, 20:] = 99.0  # masked for sample 0
    noise = torch.randn(2, 16, 130)
    with torch.no_grad():
        a = expert.sample(expert.context(**inp), noise, steps=3)
        b = expert.sample(expert.context(**other), noise, steps=3)
    assert torch.allclose(a, b, atol=1e-6)


def test_without_world_model_and_loss_gradient_mask() -> None:
    torch.manual_seed(0)
    expert = ActionExpert(ExpertConfig(layers=2), vlm_dim=128, wm_dim=None)
    inp = _inputs()
    ctx = expert.context(inp["U"], inp["U_valid"], state=inp["state"], state_mask=inp["state_mask"])
    actions = torch.randn(2, 16, 130)
    mask = torch.zeros(2, 16, 130)
    mask[:, :, 54:68] = 1.0
    loss = expert.loss(ctx, actions, mask, generator=torch.Generator().manual_seed(0))
    loss.backward()
    # The output layer's rows for masked action dimensions get no gradient.
    grad = expert.out.weight.grad
    assert grad is not None
    assert grad[:54].abs().sum() == 0 and grad[68:].abs().sum() == 0 and grad[54:68].abs().sum() > 0


def test_wm_norm_makes_the_expert_blind_to_the_world_models_feature_scale() -> None:
    """With `wm_norm` each D_t token is normalised before its projection: a per-token rescaling and
    shift of the frozen features (a world model whose residual stream grew) changes no chunk."""
    torch.manual_seed(0)
    expert = ActionExpert(ExpertConfig(layers=2, wm_norm=True), vlm_dim=128, wm_dim=96).eval()
    inp = _inputs()
    scaled = dict(inp, D=inp["D"] * 25.0 + 3.0)
    noise = torch.randn(2, 16, 130)
    with torch.no_grad():
        a = expert.sample(expert.context(**inp), noise, steps=3)
        b = expert.sample(expert.context(**scaled), noise, steps=3)
    assert torch.allclose(a, b, atol=1e-4)
    torch.manual_seed(0)
    plain = ActionExpert(ExpertConfig(layers=2), vlm_dim=128, wm_dim=96).eval()
    with torch.no_grad():
        c = plain.sample(plain.context(**inp), noise, steps=3)
        d = plain.sample(plain.context(**scaled), noise, steps=3)
    assert not torch.allclose(c, d, atol=1e-2)  # without it the same change moves the chunk
