"""The real-time chunk schedule (`shared.core.realtime`): pure functions, property-tested."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from shared.core.realtime import DelayEstimate, boundary_jumps, steps_in_flight, trigger_index


@given(st.floats(0.0, 5.0), st.sampled_from([0.02, 0.05, 0.1]))
def test_steps_in_flight_is_the_steps_begun_during_the_flight(latency: float, dt: float) -> None:
    d = steps_in_flight(latency, dt)
    assert d >= 0
    assert (d - 1) * dt < latency + 1e-6  # one step fewer would end before the answer came
    assert d * dt >= latency - 1e-6  # these many cover the whole flight


def test_steps_in_flight_at_the_boundaries() -> None:
    assert steps_in_flight(0.0, 0.1) == 0
    assert steps_in_flight(0.1, 0.1) == 1  # exactly one step: it was consumed, not two
    assert steps_in_flight(0.215, 0.1) == 3
    with pytest.raises(ValueError, match="latency"):
        steps_in_flight(-0.1, 0.1)


@given(st.integers(1, 64), st.integers(0, 64))
def test_the_request_leaves_delay_steps_early_but_after_one_step(execute: int, delay: int) -> None:
    t = trigger_index(execute, delay)
    assert 1 <= t <= execute
    assert t == execute - delay or t == 1


@given(st.lists(st.integers(0, 20), min_size=1, max_size=30), st.integers(1, 8))
def test_the_delay_estimate_is_the_largest_recent_flight(flights: list[int], window: int) -> None:
    est = DelayEstimate(window=window, initial=3)
    assert est.steps == 3  # nothing seen yet
    for f in flights:
        est.observe(f)
    assert est.steps == max(flights[-window:])


def test_boundary_jumps_of_smooth_and_jumping_commands() -> None:
    dt = 0.1
    t = np.arange(20)[:, None]
    line = np.hstack([0.01 * t, np.zeros((20, 2))])  # 10 mm per step, constant velocity
    jumps = boundary_jumps(line, [8, 16], dt)
    np.testing.assert_allclose(jumps[:, 0], 0.01)
    np.testing.assert_allclose(jumps[:, 1], 0.0, atol=1e-12)
    jumped = line.copy()
    jumped[8:] += [0.0, 0.05, 0.0]  # the new chunk starts 50 mm to the side
    (pos, vel), *_ = boundary_jumps(jumped, [8], dt)
    assert pos == pytest.approx(np.hypot(0.01, 0.05))
    assert vel == pytest.approx(0.05 / dt)
    assert boundary_jumps(line, [0, 1, 20], dt).shape == (0, 2)  # no two commands before, or none after
