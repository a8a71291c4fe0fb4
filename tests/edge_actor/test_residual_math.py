"""The residual's low-dim space: interpolation, fitting executed prefixes back to knots, the zero start."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from shared.vlwa.residual import (
    ResidualActor,
    ResidualConfig,
    apply_residual,
    executed_knots,
    executed_projector,
    from_blob,
    interpolation_matrix,
    knot_fit,
    to_blob,
)

shapes = st.integers(2, 24).flatmap(lambda H: st.tuples(st.just(H), st.integers(1, H), st.integers(1, H)))


@settings(max_examples=60, deadline=None)
@given(shapes, st.integers(0, 2**31 - 1))
def test_fitting_an_executed_prefix_reproduces_it(shape: tuple[int, int, int], seed: int) -> None:
    H, knots, steps = shape
    W = interpolation_matrix(H, knots).double().numpy()
    r = np.random.default_rng(seed).normal(size=(knots, 3))
    fitted = knot_fit(H, knots, steps) @ (W[:steps] @ r)
    # What the executed steps show of the residual is reproduced exactly (least squares, zero error).
    np.testing.assert_allclose(W[:steps] @ fitted, W[:steps] @ r, atol=1e-9)
    if steps == H:
        np.testing.assert_allclose(fitted, r, atol=1e-9)  # the whole chunk determines every knot


@settings(max_examples=60, deadline=None)
@given(shapes)
def test_executed_projector_is_an_orthogonal_projection(shape: tuple[int, int, int]) -> None:
    H, knots, steps = shape
    P = executed_projector(H, knots, steps)
    np.testing.assert_allclose(P @ P, P, atol=1e-9)
    np.testing.assert_allclose(P, P.T, atol=1e-9)
    if steps == H:
        np.testing.assert_allclose(P, np.eye(knots), atol=1e-9)


def test_knots_no_executed_step_depends_on_come_out_zero() -> None:
    # H=16, 4 knots, 8 executed steps: t = 0..1.4 in knot units, so knot 3 never contributes.
    W = interpolation_matrix(16, 4).double().numpy()
    assert (W[:8, 3] == 0).all()
    fitted = executed_knots(np.ones((8, 2)), np.zeros((16, 2)), 16, 4)
    np.testing.assert_allclose(fitted[3], 0.0)
    np.testing.assert_allclose(W[:8] @ fitted, np.ones((8, 2)), atol=1e-9)


def test_steps_outside_the_chunk_are_refused() -> None:
    with pytest.raises(ValueError, match="steps"):
        knot_fit(16, 4, 17)


def _inputs(cfg: ResidualConfig, B: int, seed: int = 0) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    ref = rng.normal(size=(B, cfg.horizon, 130)).astype(np.float32)
    emb = rng.normal(size=(B, cfg.embedding_dim)).astype(np.float32)
    state = rng.normal(size=(B, 130)).astype(np.float32)
    mask = (rng.random((B, 130)) > 0.3).astype(np.float32)
    return ref, emb, state, mask


def test_a_fresh_actor_is_exactly_the_base_policy_even_with_input_standardisation() -> None:
    cfg = ResidualConfig(explore_std=0.5)
    actor = ResidualActor(cfg)
    actor.set_input_stats(torch.randn(cfg.input_dim), torch.rand(cfg.input_dim) + 0.5)
    ref, emb, state, mask = _inputs(cfg, 5)
    refined, low = apply_residual(actor, ref, emb, state, mask)
    assert (low == 0).all()
    np.testing.assert_array_equal(refined, ref * mask[:, None, :])


def test_exploration_noise_only_on_explore_rows_and_within_the_bound() -> None:
    cfg = ResidualConfig(explore_std=0.5, bound=0.03)
    actor = ResidualActor(cfg)
    ref, emb, state, mask = _inputs(cfg, 6)
    explore = np.array([True, False, True, False, True, False])
    _, low = apply_residual(actor, ref, emb, state, mask, explore=explore, generator=torch.Generator().manual_seed(1))
    assert (low[~explore] == 0).all()
    assert (np.abs(low[explore]) > 0).any()
    assert np.abs(low).max() <= cfg.bound + 1e-7
    # Without the flag (what an eval request gets), no noise.
    _, low_eval = apply_residual(actor, ref, emb, state, mask)
    assert (low_eval == 0).all()


@settings(max_examples=20, deadline=None)
@given(st.lists(st.floats(1e-3, 1.0), min_size=4, max_size=4), st.integers(0, 2**31 - 1))
def test_each_dimension_stays_within_its_own_bound(bounds: list[float], seed: int) -> None:
    cfg = ResidualConfig(bounds=tuple(bounds), explore_std=1.0, hidden=(16,))
    actor = ResidualActor(cfg)
    torch.manual_seed(seed)
    torch.nn.init.normal_(actor.head.weight, std=10.0)  # saturate the tanh: outputs reach the bounds
    ref, emb, state, mask = _inputs(cfg, 8)
    for explore in (None, np.ones(8, bool)):
        noise = torch.Generator().manual_seed(seed)
        _, low = apply_residual(actor, ref, emb, state, mask, explore=explore, generator=noise)
        peak = np.abs(low).max(axis=(0, 1))
        assert (peak <= np.array(bounds, np.float32) * (1 + 1e-6)).all()
        assert (peak > 0.5 * np.array(bounds)).all()  # and each dimension uses its own range, not the smallest


def test_bounds_must_match_the_dims() -> None:
    with pytest.raises(ValueError, match="bounds must be 4 positive values"):
        ResidualConfig(bounds=(0.05, 0.5))
    with pytest.raises(ValueError, match="bounds must be 4 positive values"):
        ResidualConfig(bounds=(0.05, 0.05, 0.0, 0.5))
    assert ResidualConfig(bound=0.02).dim_bounds == (0.02,) * 4


def test_blob_round_trip_keeps_weights_and_input_stats() -> None:
    cfg = ResidualConfig(knots=3, hidden=(32,))
    actor = ResidualActor(cfg)
    torch.nn.init.normal_(actor.head.weight, std=0.1)
    actor.set_input_stats(torch.randn(cfg.input_dim), torch.rand(cfg.input_dim) + 0.5)
    back = from_blob(to_blob(actor))
    assert back.config == cfg
    ref, emb, state, mask = _inputs(cfg, 3)
    np.testing.assert_array_equal(
        apply_residual(actor, ref, emb, state, mask)[1], apply_residual(back, ref, emb, state, mask)[1]
    )
    assert (apply_residual(back, ref, emb, state, mask)[1] != 0).any()
