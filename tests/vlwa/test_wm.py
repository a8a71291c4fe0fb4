"""LAC-WM: condition sampling and dropout, causal first-frame features, shapes, the standard-WM switch."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from shared.vlwa.config import WMConfig
from shared.vlwa.wm import LACWM, patchify, sample_conditions, unpatchify

K = 4


def _future(batch: int, cfg: WMConfig) -> torch.Tensor:
    return torch.randn(batch, cfg.horizon, 3, cfg.latent_channels, cfg.latent_grid, cfg.latent_grid)


def test_condition_dropout_rate_and_modes() -> None:
    g = torch.Generator().manual_seed(0)
    n = 20_000
    both = torch.ones(n, dtype=torch.bool)
    use_text, use_latent = sample_conditions(both, both, p_drop=0.3, generator=g)
    # Modes: language 1/3, latent 1/3, both 1/3; the latent survives dropout with probability 0.7.
    assert abs(use_latent.float().mean().item() - (2 / 3) * 0.7) < 0.015
    assert abs(use_text.float().mean().item() - 2 / 3) < 0.015
    # Among samples whose mode contains the latent (latent-only mode = no text), the drop rate is p_drop.
    latent_only = ~use_text
    assert abs(1 - use_latent[latent_only].float().mean().item() - 0.3) < 0.025
    # Only available conditions are ever used.
    none = torch.zeros(n, dtype=torch.bool)
    t, z = sample_conditions(none, both, 0.3, generator=g)
    assert not t.any() and abs(z.float().mean().item() - 0.7) < 0.015
    t, z = sample_conditions(both, none, 0.3, generator=g)
    assert t.all() and not z.any()
    # The standard WM never uses latent actions.
    _, z = sample_conditions(both, both, 0.0, latent_conditioning=False, generator=g)
    assert not z.any()


def test_null_condition_replaces_the_latent_chunk(tokenizer, random_observation, rng) -> None:
    torch.manual_seed(0)
    cfg = WMConfig()
    wm = LACWM(cfg).eval()
    torch.nn.init.normal_(wm.future_out.weight, std=0.1)  # as after training: the output starts at zero
    obs = random_observation(rng, tokenizer, 3)
    x = torch.randn(3, K, cfg.future_tokens_per_frame, cfg.future_token_dim)
    tau = torch.rand(3)
    yes, no = torch.ones(3, dtype=torch.bool), torch.zeros(3, dtype=torch.bool)
    z1, z2 = torch.randn(3, K, cfg.z_dim), torch.randn(3, K, cfg.z_dim)
    with torch.no_grad():
        dropped1 = wm.velocity(x, tau, obs, use_text=yes, latents=z1, use_latent=no)
        dropped2 = wm.velocity(x, tau, obs, use_text=yes, latents=z2, use_latent=no)
        none = wm.velocity(x, tau, obs, use_text=yes, latents=None, use_latent=no)
        used1 = wm.velocity(x, tau, obs, use_text=yes, latents=z1, use_latent=yes)
        used2 = wm.velocity(x, tau, obs, use_text=yes, latents=z2, use_latent=yes)
    assert torch.equal(dropped1, dropped2) and torch.equal(dropped1, none)
    assert not torch.allclose(used1, used2)
    # The null condition is a learned parameter that receives gradient when used.
    out = wm.velocity(x, tau, obs, use_text=yes, latents=z1, use_latent=no)
    out.square().mean().backward()
    assert wm.null_latent.grad is not None and wm.null_latent.grad.abs().sum() > 0


def test_first_frame_features_are_causal(tokenizer, random_observation, rng) -> None:
    torch.manual_seed(0)
    cfg = WMConfig()
    wm = LACWM(cfg).eval()
    obs = random_observation(rng, tokenizer, 2)
    captured: list[torch.Tensor] = []
    hook = wm.blocks[-1].register_forward_pre_hook(lambda _m, args: captured.append(args[0]))
    yes = torch.ones(2, dtype=torch.bool)
    with torch.no_grad():
        for seed in (1, 2):
            g = torch.Generator().manual_seed(seed)
            x = torch.randn(2, K, cfg.future_tokens_per_frame, cfg.future_token_dim, generator=g)
            z = torch.randn(2, K, cfg.z_dim, generator=g)
            wm.velocity(x, torch.rand(2, generator=g), obs, use_text=yes, latents=z, use_latent=yes)
        D, D_valid = wm.features(obs)
    hook.remove()
    T, N0 = obs.text_ids.shape[1], cfg.num_feature_tokens
    frame0 = [c[:, T : T + N0] for c in captured[:2]]
    # Different noise, flow time and latent actions leave the first-frame states untouched ...
    assert torch.equal(frame0[0], frame0[1])
    # ... and `features` (which never runs the future branch) gives exactly those states.
    assert D.shape == (2, N0, cfg.dim) and D_valid.all()
    assert torch.allclose(D, frame0[0], atol=1e-5)


def test_features_ignore_absent_views(tokenizer, random_observation, rng) -> None:
    torch.manual_seed(0)
    wm = LACWM(WMConfig()).eval()
    obs = random_observation(rng, tokenizer, 2, present=(True, False, True))
    other = dataclasses.replace(obs, images=obs.images.clone())
    other.images[:, :, 64:128] = 17
    with torch.no_grad():
        a, va = wm.features(obs)
        b, vb = wm.features(other)
    assert torch.equal(a, b) and torch.equal(va, vb)
    assert a.shape[1] == 32  # the absent view's 16 tokens are dropped


@pytest.mark.parametrize("latent_conditioning", [True, False])
def test_loss_and_prediction_shapes(tokenizer, random_observation, rng, latent_conditioning: bool) -> None:
    torch.manual_seed(0)
    cfg = WMConfig(latent_conditioning=latent_conditioning)
    wm = LACWM(cfg)
    assert (wm.latent_in is None) is (not latent_conditioning)
    obs = random_observation(rng, tokenizer, 3, present=(True, False, True))
    future = _future(3, cfg)
    current = _future(3, cfg)[:, 0]
    loss, terms = wm.loss(
        obs,
        future,
        latents=torch.randn(3, K, cfg.z_dim),
        has_text=torch.ones(3, dtype=torch.bool),
        has_latent=torch.ones(3, dtype=torch.bool),
        current=current,
        generator=torch.Generator().manual_seed(0),
    )
    assert torch.isfinite(loss) and set(terms) == {"fm", "temporal", "latent_rate"}
    if not latent_conditioning:
        assert terms["latent_rate"] == 0
    loss.backward()
    pred = wm.predict(
        obs,
        latents=None,
        use_text=torch.ones(3, dtype=torch.bool),
        use_latent=torch.zeros(3, dtype=torch.bool),
        current=current,
        steps=2,
    )
    assert pred.shape == future.shape
    with pytest.raises(ValueError, match="current"):
        wm.predict(
            obs, latents=None, use_text=torch.ones(3, dtype=torch.bool), use_latent=torch.zeros(3, dtype=torch.bool)
        )


def test_patchify_round_trip() -> None:
    cfg = WMConfig()
    lat = _future(2, cfg)
    tokens = patchify(lat, cfg.future_patch)
    assert tokens.shape == (2, K, cfg.future_tokens_per_frame, cfg.future_token_dim)
    assert torch.equal(unpatchify(tokens, cfg.future_patch, cfg.latent_channels), lat)
    # A token holds one view's cells only.
    lat2 = lat.clone()
    lat2[:, :, 1] += 1.0
    changed = (patchify(lat2, cfg.future_patch) != tokens).any(dim=(0, 1, 3))
    assert changed.tolist() == [False] * 4 + [True] * 4 + [False] * 4


def test_the_change_target_is_relative_to_the_current_latent(tokenizer, random_observation, rng) -> None:
    """With predict_change, shifting the current latent and the future by the same amount leaves the loss
    unchanged and shifts the predictions by that amount (the network models the change only); untrained,
    the mean prediction is "nothing moves"."""
    torch.manual_seed(0)
    cfg = WMConfig()
    wm = LACWM(cfg).eval()
    kw0 = {"latents": None, "use_text": torch.ones(2, dtype=torch.bool), "use_latent": torch.zeros(2, dtype=torch.bool)}
    obs0, current0 = random_observation(rng, tokenizer, 2), _future(2, cfg)[:, 0]
    untrained = wm.predict(obs0, **kw0, current=current0, steps=1)
    torch.testing.assert_close(untrained, current0[:, None].expand_as(untrained))
    torch.nn.init.normal_(wm.future_out.weight, std=0.1)
    obs = random_observation(rng, tokenizer, 2)
    future, current = _future(2, cfg), _future(2, cfg)[:, 0]
    shift = torch.randn_like(current)
    args = {
        "latents": None,
        "has_text": torch.ones(2, dtype=torch.bool),
        "has_latent": torch.zeros(2, dtype=torch.bool),
    }
    a, _ = wm.loss(obs, future, **args, current=current, generator=torch.Generator().manual_seed(1))
    b, _ = wm.loss(
        obs, future + shift[:, None], **args, current=current + shift, generator=torch.Generator().manual_seed(1)
    )
    torch.testing.assert_close(a, b)
    kw = {"latents": None, "use_text": torch.ones(2, dtype=torch.bool), "use_latent": torch.zeros(2, dtype=torch.bool)}
    p = wm.predict(obs, **kw, current=current, steps=1, generator=torch.Generator().manual_seed(2))
    q = wm.predict(obs, **kw, current=current + shift, steps=1, generator=torch.Generator().manual_seed(2))
    torch.testing.assert_close(q - p, shift[:, None].expand_as(p), atol=1e-5, rtol=1e-5)
