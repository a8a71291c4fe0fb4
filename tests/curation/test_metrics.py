"""Movement-quality metrics: textbook reference values and properties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.central_learner.curation import metrics as m
from services.central_learner.curation.quality import quality_features

FS = 100.0


def _gaussian_speed() -> np.ndarray:
    t = np.arange(-1.0, 1.0, 0.01)
    return np.exp(-5.0 * t**2)


def _minimum_jerk(n: int = 150, dims: int = 3, scale: float = 0.3) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)
    profile = 10 * s**3 - 15 * s**4 + 6 * s**5
    direction = np.arange(1, dims + 1, dtype=float)
    return scale * profile[:, None] * direction / np.linalg.norm(direction)


def test_reference_values_balasubramanian() -> None:
    v = _gaussian_speed()
    assert m.sparc(v, FS) == pytest.approx(-1.41403, abs=5e-6)
    assert m.ldlj(v, FS) == pytest.approx(-5.81636, abs=5e-6)


def test_tremor_and_submovements_make_a_profile_less_smooth() -> None:
    t = np.arange(-1.0, 1.0, 0.01)
    v = _gaussian_speed()
    tremor = v * (1.0 + 0.3 * np.sin(2 * np.pi * 4.0 * t))
    two_reaches = np.exp(-20.0 * (t + 0.4) ** 2) + np.exp(-20.0 * (t - 0.4) ** 2)
    for rough in (tremor, two_reaches):
        assert m.sparc(rough, FS) < m.sparc(v, FS)
        assert m.ldlj(rough, FS) < m.ldlj(v, FS)


@settings(max_examples=40, deadline=None)
@given(st.floats(0.01, 100.0))
def test_smoothness_is_amplitude_invariant(c: float) -> None:
    v = _gaussian_speed()
    assert m.sparc(c * v, FS) == pytest.approx(m.sparc(v, FS), rel=1e-9)
    assert m.ldlj(c * v, FS) == pytest.approx(m.ldlj(v, FS), rel=1e-9)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0.0, 10.0), min_size=8, max_size=200))
def test_sparc_is_never_positive(values: list[float]) -> None:
    v = np.asarray(values)
    if v.max() == 0:
        with pytest.raises(ValueError, match="motionless"):
            m.sparc(v, FS)
        return
    assert m.sparc(v, FS) <= 0.0


def test_motionless_profiles_raise() -> None:
    with pytest.raises(ValueError, match="motionless"):
        m.ldlj(np.zeros(50), FS)


def test_nan_input_is_rejected_with_a_clear_message() -> None:
    x = _minimum_jerk()
    x[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        m.speed_profile(x, FS)


def test_derivatives_of_linear_motion() -> None:
    t = np.arange(100)[:, None] / FS
    x = t * np.array([[0.3, -0.4, 0.0]])  # 0.5 m/s straight line
    stats = m.derivative_stats(x, FS)
    assert stats.speed_mean == pytest.approx(0.5)
    assert stats.speed_max == pytest.approx(0.5)
    assert stats.accel_max == pytest.approx(0.0, abs=1e-9)
    assert stats.jerk_rms == pytest.approx(0.0, abs=1e-6)


@settings(max_examples=30, deadline=None)
@given(st.floats(0.01, 50.0))
def test_derivative_stats_scale_linearly(c: float) -> None:
    x = _minimum_jerk()
    base, scaled = m.derivative_stats(x, FS), m.derivative_stats(c * x, FS)
    for field in ("speed_mean", "speed_max", "accel_rms", "accel_max", "jerk_rms", "jerk_max"):
        assert getattr(scaled, field) == pytest.approx(c * getattr(base, field), rel=1e-9)


def test_high_frequency_share_separates_slow_from_fast_sines() -> None:
    t = np.arange(300) / FS
    slow = np.sin(2 * np.pi * 1.0 * t)
    fast = np.sin(2 * np.pi * 30.0 * t)
    assert m.high_frequency_share(slow, FS, cutoff_hz=10.0) < 0.02
    assert m.high_frequency_share(fast, FS, cutoff_hz=10.0) > 0.98
    assert m.high_frequency_share(np.ones(50), FS, cutoff_hz=10.0) == 0.0


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(8, 200), st.integers(1, 4))
def test_high_frequency_share_is_a_fraction(seed: int, n: int, d: int) -> None:
    x = np.random.default_rng(seed).standard_normal((n, d))
    share = m.high_frequency_share(x, FS, cutoff_hz=10.0)
    assert 0.0 <= share <= 1.0


def test_smooth_reach_has_no_spikes_and_a_glitch_is_found() -> None:
    x = _minimum_jerk()
    assert len(m.motion_spikes(x, FS)) == 0
    glitched = x.copy()
    glitched[70] += 0.02  # a 2 cm one-sample jump
    spikes = m.motion_spikes(glitched, FS)
    assert 70 in spikes
    assert set(spikes) <= {69, 70, 71}


@settings(max_examples=30, deadline=None)
@given(st.integers(5, 140), st.floats(0.005, 0.2), st.floats(0.1, 10.0))
def test_spike_detection_is_scale_free(idx: int, jump: float, c: float) -> None:
    x = _minimum_jerk()
    x[idx:] += jump  # a step in position: two acceleration spikes around idx
    found = m.motion_spikes(x, FS)
    assert idx - 1 in found or idx in found
    assert np.array_equal(m.motion_spikes(c * x, FS), found)


def test_holds_do_not_turn_starts_and_stops_into_spikes() -> None:
    reach = _minimum_jerk(30)
    hold = np.repeat(reach[-1:], 60, axis=0)
    back = _minimum_jerk(30)[::-1]
    x = np.concatenate([np.repeat(reach[:1], 60, axis=0), reach, hold, back, np.repeat(back[-1:], 60, axis=0)])
    assert len(m.motion_spikes(x, FS)) == 0
    x[100] += 0.01  # but a 1 cm glitch during the hold is one
    assert 100 in m.motion_spikes(x, FS)


def test_still_trajectory_has_no_spikes() -> None:
    assert len(m.motion_spikes(np.full((80, 3), 0.25), FS)) == 0


def test_temporal_entropy_extremes() -> None:
    t = np.linspace(0.0, 1.0, 101)[:, None]
    assert m.temporal_entropy(t * np.ones((1, 3))) == pytest.approx(1.0, abs=1e-3)
    burst = np.zeros((101, 3))
    burst[50:, 0] = 0.1  # all motion in one step
    assert m.temporal_entropy(burst) == pytest.approx(0.0, abs=1e-12)
    assert m.temporal_entropy(np.zeros((101, 3))) == 0.0
    idle_half = np.concatenate([np.zeros((50, 1)), np.linspace(0, 1, 51)[:, None]])
    assert 0.2 < m.temporal_entropy(idle_half) < 0.8


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.01, 100.0), st.floats(-5.0, 5.0))
def test_temporal_entropy_is_bounded_and_invariant(seed: int, c: float, shift: float) -> None:
    x = np.cumsum(np.random.default_rng(seed).standard_normal((60, 2)), axis=0)
    h = m.temporal_entropy(x)
    assert 0.0 <= h <= 1.0 + 1e-12
    assert m.temporal_entropy(c * x + shift) == pytest.approx(h, abs=1e-9)


def test_robust_zscores_of_constant_data_are_zero() -> None:
    assert np.all(m.robust_zscores(np.full(10, 3.0)) == 0.0)


def test_quality_features_of_short_or_still_runs_are_undefined() -> None:
    state = np.zeros((40, 14))
    state[:, 7:10] = _minimum_jerk(40)
    valid = np.ones(40, dtype=bool)
    valid[::11] = False  # longest valid run: 10 steps
    short = quality_features(state, "arm7", FS, valid, task_score=50.0)
    assert np.isnan(short["sparc"]) and short["task_score"] == 50.0
    full = quality_features(state, "arm7", FS, np.ones(40, dtype=bool), task_score=100.0)
    assert np.isfinite([full[k] for k in ("sparc", "ldlj", "hf_share", "temporal_entropy")]).all()
    still = quality_features(np.zeros((40, 14)), "arm7", FS, np.ones(40, dtype=bool), task_score=0.0)
    assert np.isnan(still["ldlj"])
