"""The residual adapter (`shared.vlwa.residual`): starts at the base policy, bounded, round-trips as a blob."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from shared.core.canonical import CANONICAL_DIM
from shared.core.embodiments import get_embodiment
from shared.vlwa.residual import ResidualActor, ResidualConfig, apply_residual, from_blob, interpolation_matrix, to_blob
from shared.weights.artifacts import bundle_files


def inputs(rng: np.random.Generator, B: int = 3, H: int = 16, E: int = 128) -> tuple[np.ndarray, ...]:
    mask = np.stack([get_embodiment("arm7").mask] * B)
    reference = rng.normal(size=(B, H, CANONICAL_DIM)).astype(np.float32) * mask[:, None, :]
    return reference, rng.normal(size=(B, E)).astype(np.float32), rng.normal(size=(B, CANONICAL_DIM)), mask


def test_a_fresh_adapter_is_exactly_the_base_policy() -> None:
    ref, emb, state, mask = inputs(np.random.default_rng(0))
    refined, low = apply_residual(ResidualActor(ResidualConfig()), ref, emb, state, mask)
    assert np.array_equal(refined, ref) and not low.any()


def test_a_trained_adapter_moves_only_its_dims_and_stays_in_bounds() -> None:
    cfg = ResidualConfig(bound=0.02)
    actor = ResidualActor(cfg)
    torch.nn.init.normal_(actor.head.weight, std=5.0)
    torch.nn.init.normal_(actor.head.bias, std=5.0)
    ref, emb, state, mask = inputs(np.random.default_rng(1))
    refined, low = apply_residual(actor, ref, emb, state, mask)
    delta = refined - ref
    others = np.ones(CANONICAL_DIM, bool)
    others[list(cfg.dims)] = False
    assert np.abs(delta[:, :, list(cfg.dims)]).max() > 0.01
    assert not delta[:, :, others].any()
    assert np.abs(low).max() <= cfg.bound and np.abs(delta).max() <= cfg.bound + 1e-6
    assert low.shape == (3, cfg.knots, len(cfg.dims))


@settings(max_examples=30, deadline=None)
@given(st.integers(2, 32), st.data())
def test_interpolation_hits_the_knots_and_stays_between_them(H: int, data: st.DataObject) -> None:
    knots = data.draw(st.integers(1, H))
    W = interpolation_matrix(H, knots)
    assert W.shape == (H, knots)
    torch.testing.assert_close(W.sum(1), torch.ones(H))
    assert (W >= 0).all()
    if knots > 1:
        assert W[0, 0] == 1 and W[-1, -1] == 1  # the chunk starts at the first knot and ends at the last


def test_blob_round_trip() -> None:
    actor = ResidualActor(ResidualConfig(knots=3, hidden=(32,)))
    torch.nn.init.normal_(actor.head.weight)
    back = from_blob(to_blob(actor))
    assert back.config == actor.config
    ref, emb, state, mask = inputs(np.random.default_rng(2))
    ours, theirs = (apply_residual(a, ref, emb, state, mask)[0] for a in (actor, back))
    assert np.array_equal(ours, theirs)


def test_bad_blobs_and_configs_are_refused_by_name() -> None:
    with pytest.raises(ValueError, match="lacks"):
        from_blob(bundle_files({"config.json": b"{}"}))
    with pytest.raises(ValueError, match="ResidualConfig"):
        from_blob(bundle_files({"config.json": b'{"knots": 2}', "weights.safetensors": b"x"}))
    with pytest.raises(ValueError, match="not a"):
        from_blob(b"garbage")
    with pytest.raises(ValueError, match="dims"):
        ResidualConfig(dims=(1, 1))
    with pytest.raises(ValueError, match="knots"):
        ResidualConfig(knots=17)
