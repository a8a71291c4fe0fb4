"""Quantile normalisation: quantiles map to +-1, masked entries to 0, exact inverse, JSON round trip."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shared.vlwa.normalization import MIN_RANGE, Normalizer, QuantileStats


def _data(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    x = rng.normal(loc=3.0, scale=2.0, size=(5000, 130))
    mask = np.zeros((5000, 130))
    mask[:, 54:68] = 1.0
    mask[::7, 60] = 0.0  # a dimension that is sometimes unmeasured
    x[mask == 0] = 1e6  # values under the mask must not enter the statistics
    return x, mask


def test_quantiles_map_to_unit_range_and_masked_entries_to_zero() -> None:
    x, mask = _data(np.random.default_rng(0))
    stats = QuantileStats.fit(x, mask)
    y = stats.normalize(x, mask)
    for d in range(54, 68):
        q = np.quantile(y[mask[:, d] == 1, d], [0.01, 0.99])
        assert np.allclose(q, [-1.0, 1.0], atol=1e-4)
    assert (y[mask == 0] == 0).all()
    assert (stats.low[:54] == -1).all() and (stats.high[:54] == 1).all()  # no data: identity


@settings(max_examples=30, deadline=None)
@given(scale=st.floats(1e-3, 1e3), shift=st.floats(-1e2, 1e2))
def test_denormalize_inverts_normalize_on_valid_dims(scale: float, shift: float) -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=(200, 130)) * scale + shift
    mask = np.ones((200, 130))
    stats = QuantileStats.fit(x, mask)
    back = stats.denormalize(stats.normalize(x, mask))
    assert np.allclose(back, x, rtol=1e-4, atol=1e-4 * max(scale, 1.0) + 1e-4 * abs(shift))


def test_constant_dimension_gets_minimum_range() -> None:
    x = np.ones((100, 130))
    stats = QuantileStats.fit(x, np.ones_like(x))
    assert np.allclose(stats.high - stats.low, MIN_RANGE)
    assert np.allclose(stats.normalize(x, np.ones_like(x)), 0.0, atol=1e-4)


def test_normalizer_per_embodiment_and_json() -> None:
    x, mask = _data(np.random.default_rng(2))
    norm = Normalizer({"arm7": QuantileStats.fit(x, mask)}, {"arm7": QuantileStats.fit(2 * x, mask)})
    again = Normalizer.from_dict(norm.to_dict())
    for a, b in ((norm.state["arm7"], again.state["arm7"]), (norm.action["arm7"], again.action["arm7"])):
        assert np.array_equal(a.low, b.low) and np.array_equal(a.high, b.high)
    with pytest.raises(KeyError, match="biarm"):
        norm.normalize_state("biarm", x[0], mask[0])
    assert not np.allclose(norm.normalize_state("arm7", x[0], mask[0]), norm.normalize_action("arm7", x[0], mask[0]))


def test_rejects_bad_stats() -> None:
    with pytest.raises(ValueError, match="130"):
        QuantileStats(np.zeros(3, np.float32), np.ones(3, np.float32))
    with pytest.raises(ValueError, match="MIN_RANGE"):
        QuantileStats(np.zeros(130, np.float32), np.zeros(130, np.float32))
