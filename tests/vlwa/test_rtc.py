"""Real-time chunking: the soft mask, the guidance weight, the inpainting sampler and `act_batch` with prefixes."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from shared.core.embodiments import get_embodiment
from shared.vlwa import PolicyRequest, VLWAPolicy
from shared.vlwa.config import PolicyConfig
from shared.vlwa.expert import ExpertContext
from shared.vlwa.inputs import request_observation, state_tensors, wm_features
from shared.vlwa.rtc import guidance_weight, prefix_weights

INSTRUCTION = "put the red cube in the bin"


@st.composite
def masks(draw: st.DrawFn) -> tuple[int, int, int]:
    horizon = draw(st.integers(1, 32))
    prefix = draw(st.integers(0, horizon))
    return horizon, prefix, draw(st.integers(0, prefix))


@given(masks())
def test_the_soft_mask_freezes_the_delay_decays_over_the_overlap_and_ignores_the_rest(
    hpd: tuple[int, int, int],
) -> None:
    horizon, prefix, delay = hpd
    w = prefix_weights(horizon, prefix, delay)
    assert w.shape == (horizon,)
    assert torch.all(w[:delay] == 1.0) and torch.all(w[prefix:] == 0.0)
    overlap = w[delay:prefix]
    assert torch.all((overlap > 0) & (overlap < 1))
    assert torch.all(overlap[1:] < overlap[:-1])  # strictly decaying


def test_the_soft_mask_matches_the_papers_formula() -> None:
    H, P, d = 16, 12, 3
    w = prefix_weights(H, P, d)
    for i in range(d, P):
        c = (P - i) / (P - d + 1)
        assert w[i].item() == pytest.approx(c * (math.exp(c) - 1) / (math.e - 1), rel=1e-5)
    with pytest.raises(ValueError, match="delay <= prefix length"):
        prefix_weights(H, 4, 5)


@given(st.floats(0.0, 0.999), st.floats(0.5, 20.0))
def test_the_guidance_weight_is_capped_and_matches_its_formula(tau: float, cap: float) -> None:
    w = guidance_weight(torch.tensor(tau), cap).item()
    assert 0.0 <= w <= cap + 1e-6
    if tau > 0:
        r2 = (1 - tau) ** 2 / (tau**2 + (1 - tau) ** 2)
        assert w == pytest.approx(min(cap, (1 - tau) / (tau * r2)), rel=1e-4, abs=1e-6)
    else:
        assert w == pytest.approx(cap)


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _request(rng: np.random.Generator, random_views, random_state, name: str = "arm7") -> PolicyRequest:
    return PolicyRequest(random_views(rng, get_embodiment(name).views), INSTRUCTION, random_state(rng, name), name)


def _with_prefix(policy: VLWAPolicy, request: PolicyRequest, length: int, delay: int) -> PolicyRequest:
    """A prefix as the previous chunk would give it: another sample's first `length` native targets."""
    previous = policy.act_batch([request], generator=_gen(99))[0].native[:length]
    return dataclasses.replace(request, prefix=previous, delay=delay)


def _context(policy: VLWAPolicy, requests: list[PolicyRequest]) -> ExpertContext:
    model = policy.model
    obs = request_observation(policy, requests)
    state, state_mask = state_tensors(policy, [r.embodiment for r in requests], [r.state for r in requests])
    U, valid = model.vlm(obs)
    D, D_valid = wm_features(model, obs)
    return model.expert.context(
        U, valid, state=state, state_mask=state_mask, D=D, D_valid=D_valid, offset=model.object_token(U, valid)
    )


def test_zero_weights_leave_the_sampler_unguided(policy: VLWAPolicy, random_views, random_state, rng) -> None:
    expert, H = policy.model.expert, policy.config.expert.horizon
    with torch.no_grad():
        ctx = _context(policy, [_request(rng, random_views, random_state) for _ in range(2)])
        noise = torch.randn(2, H, 130, generator=_gen(3))
        plain = expert.sample(ctx, noise)
        guided = expert.sample_inpainted(ctx, noise, torch.randn(2, H, 130), torch.zeros(2, H, 130))
    torch.testing.assert_close(guided, plain, rtol=1e-4, atol=1e-5)


def test_one_guided_step_is_the_pi_gdm_update(policy: VLWAPolicy, random_views, random_state, rng) -> None:
    """x_1 = x_0 + (v + w(tau) J^T [W (y - y_hat)]) / n, with J = d y_hat / d x from the full Jacobian."""
    expert, H = policy.model.expert, policy.config.expert.horizon
    with torch.no_grad():
        ctx = _context(policy, [_request(rng, random_views, random_state)])
    x0 = torch.randn(1, H, 130, generator=_gen(4))
    target, weights = torch.randn(1, H, 130, generator=_gen(5)), torch.rand(1, H, 130, generator=_gen(6))
    tau = torch.tensor(0.0)
    bias = expert.queries + expert.time(tau[None])[:, None]

    def y_hat(x: torch.Tensor) -> torch.Tensor:
        return x + (1 - tau) * expert._velocity(ctx, x, tau, bias, ctx.kv)

    with torch.no_grad():
        v = expert._velocity(ctx, x0, tau, bias, ctx.kv)
        err = weights * (target - y_hat(x0))
    J = torch.autograd.functional.jacobian(y_hat, x0).reshape(H * 130, H * 130)
    expected = x0 + v + guidance_weight(tau) * (J.T @ err.reshape(-1)).reshape(1, H, 130)
    got = expert.sample_inpainted(ctx, x0, target, weights, steps=1)
    torch.testing.assert_close(got, expected.detach(), rtol=1e-3, atol=1e-4)


def test_the_frozen_prefix_is_reproduced_exactly(policy: VLWAPolicy, random_views, random_state, rng) -> None:
    H = policy.config.expert.horizon
    base = _request(rng, random_views, random_state)
    rtc = _with_prefix(policy, base, length=H - 4, delay=3)
    assert rtc.prefix is not None
    guided = policy.act_batch([rtc], generator=_gen(1))[0]
    free = policy.act_batch([base], generator=_gen(1))[0]
    assert np.array_equal(guided.native[:3], rtc.prefix[:3])
    assert not np.array_equal(guided.native[3:], free.native[3:])  # the rest was guided, not copied


def test_a_batch_mixing_rtc_and_plain_requests_gives_each_its_chunk_alone(
    policy: VLWAPolicy, random_views, random_state, rng
) -> None:
    H = policy.config.expert.horizon
    plain = _request(rng, random_views, random_state, "biarm")
    rtc = _with_prefix(policy, _request(rng, random_views, random_state), length=H // 2, delay=2)
    both = policy.act_batch([rtc, plain], generator=_gen(7))
    g = _gen(7)  # noise is drawn per request, in order
    alone = [policy.act_batch([rtc], generator=g)[0], policy.act_batch([plain], generator=g)[0]]
    for a, b in zip(both, alone, strict=True):
        np.testing.assert_allclose(a.native, b.native, rtol=1e-4, atol=1e-4)


BAD_PREFIXES = [(0, None, 0, "prefix"), (100, None, 0, "prefix"), (4, 3, 0, "prefix"), (4, None, 5, "delay"),
                (4, None, -1, "delay")]  # fmt: skip
"""(rows, width (None: the embodiment's), delay, the field the error must name)"""


def test_a_prefix_that_does_not_fit_is_refused_naming_the_field(
    policy: VLWAPolicy, random_views, random_state, rng
) -> None:
    request = _request(rng, random_views, random_state)
    for length, width, delay, field in BAD_PREFIXES:
        dim = get_embodiment("arm7").native_dim if width is None else width
        bad = dataclasses.replace(request, prefix=np.zeros((length, dim)), delay=delay)
        with pytest.raises(ValueError, match=rf"^{field}:"):
            policy.act_batch([bad])
    with pytest.raises(ValueError, match=r"^delay:"):
        policy.act_batch([dataclasses.replace(request, delay=2)])


# ----- training-time real-time chunking (ExpertConfig.train_prefix_delay) ---------------------------------------


@pytest.fixture(scope="module")
def prefix_trained() -> VLWAPolicy:
    """A policy whose expert is configured for training-time RTC (up to 4 clean prefix steps)."""
    config = PolicyConfig()
    expert = dataclasses.replace(config.expert, train_prefix_delay=4, train_prefix_prob=0.5)
    return VLWAPolicy.random_init(dataclasses.replace(config, expert=expert), seed=0)


def test_training_prefixes_are_leading_steps_within_the_delay(prefix_trained: VLWAPolicy) -> None:
    expert, H = prefix_trained.model.expert, prefix_trained.config.expert.horizon
    expert.train()
    try:
        frozen = expert.train_prefix(4000, _gen(0), torch.device("cpu"))
    finally:
        expert.eval()
    assert frozen is not None and frozen.shape == (4000, H)
    delays = frozen.sum(1)
    assert torch.equal(frozen, torch.arange(H)[None] < delays[:, None])  # a prefix is the chunk's first steps
    assert int(delays.max()) == 4 and set(delays.tolist()) == {0, 1, 2, 3, 4}
    assert 0.45 < float((delays > 0).float().mean()) < 0.55  # train_prefix_prob
    assert expert.train_prefix(8, _gen(0), torch.device("cpu")) is None  # never outside training


def test_the_prefixed_loss_leaves_the_given_steps_out(
    prefix_trained: VLWAPolicy, random_views, random_state, rng
) -> None:
    expert, H = prefix_trained.model.expert, prefix_trained.config.expert.horizon
    requests = [_request(rng, random_views, random_state) for _ in range(3)]
    with torch.no_grad():
        ctx = _context(prefix_trained, requests)
    actions = torch.randn(3, H, 130, generator=_gen(1))
    first_step, last_step = torch.zeros(3, H, 130), torch.zeros(3, H, 130)
    first_step[:, 0], last_step[:, -1] = 1.0, 1.0
    always = dataclasses.replace(expert.config, train_prefix_prob=1.0)
    expert.config, saved = always, expert.config
    expert.train()
    try:
        with torch.no_grad():
            # with a prefix on every chunk, step 0 is always given: only the steps after it are learned
            assert float(expert.loss(ctx, actions, first_step, _gen(2))) == 0.0
            assert float(expert.loss(ctx, actions, last_step, _gen(2))) > 0.0
    finally:
        expert.eval()
        expert.config = saved


def test_prefixed_sampling_holds_the_prefix_and_is_plain_without_one(
    prefix_trained: VLWAPolicy, random_views, random_state, rng
) -> None:
    expert, H = prefix_trained.model.expert, prefix_trained.config.expert.horizon
    with torch.no_grad():
        ctx = _context(prefix_trained, [_request(rng, random_views, random_state) for _ in range(2)])
        noise, target = torch.randn(2, H, 130, generator=_gen(3)), torch.randn(2, H, 130, generator=_gen(4))
        frozen = torch.arange(H)[None] < torch.tensor([3, 0])[:, None]
        held = expert.sample_prefixed(ctx, noise, target, frozen)
        plain = expert.sample(ctx, noise)
    assert torch.equal(held[0, :3], target[0, :3]) and not torch.allclose(held[0, 3:], plain[0, 3:])
    torch.testing.assert_close(held[1], plain[1], rtol=1e-4, atol=1e-5)  # nothing frozen: the plain sampler


def test_a_prefix_trained_policy_continues_the_prefix_without_guidance(
    prefix_trained: VLWAPolicy, random_views, random_state, rng
) -> None:
    H = prefix_trained.config.expert.horizon
    rtc = _with_prefix(prefix_trained, _request(rng, random_views, random_state), length=H - 4, delay=3)
    plain = _request(rng, random_views, random_state, "biarm")
    assert rtc.prefix is not None
    results = prefix_trained.act_batch([rtc, plain], generator=_gen(5))
    assert np.array_equal(results[0].native[:3], rtc.prefix[:3])
    g = _gen(5)
    alone = [prefix_trained.act_batch([rtc], generator=g)[0], prefix_trained.act_batch([plain], generator=g)[0]]
    for a, b in zip(results, alone, strict=True):
        np.testing.assert_allclose(a.native, b.native, rtol=1e-4, atol=1e-4)
