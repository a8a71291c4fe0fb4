"""Corruption injection: exact rates, every kind's damage matches its recorded ground truth."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shared.core.embodiments import get_embodiment
from shared.recording import EpisodeMeta, EpisodeWriter, Step, read_episode
from shared.sim.corruption import KINDS, Clip, Context, CorruptionSpec, assign, corrupt, corruption_rng

T = 40
S = 8
VIEWS = ("head", "right")
ARM7 = get_embodiment("arm7")


def _clip(n: int = T) -> Clip:
    rng = np.random.default_rng(0)
    steps = []
    for t in range(n):
        state = np.full(14, 0.01 * t)
        steps.append(
            Step(
                state=state,
                action=state + 0.01,
                images={v: rng.integers(0, 256, (S, S, 3), dtype=np.uint8) for v in VIEWS},
                instruction="put the red cube in the bin",
                depth={"head": np.full((S, S), 1.0 + 0.001 * t, np.float32)},
                cam_world={v: np.eye(4) for v in VIEWS},
                ee_world={"right": np.eye(4)},
                action_cam_world=np.eye(4),
            )
        )
    return Clip.of(steps, dt=0.05)


CTX = Context(ARM7, VIEWS, other_instructions=("put the green block on the mat", "open the drawer"))


def _images(clip: Clip, view: str) -> np.ndarray:
    return np.stack([s.images[view] for s in clip.steps])


def _actions(clip: Clip) -> np.ndarray:
    return np.stack([np.asarray(s.action, np.float64) for s in clip.steps])


@pytest.mark.parametrize("kind", KINDS)
def test_same_seed_same_damage(kind: str) -> None:
    a, ia = corrupt(_clip(), kind, CTX, corruption_rng(7, 3))
    b, ib = corrupt(_clip(), kind, CTX, corruption_rng(7, 3))
    assert ia == ib and a.times_ns == b.times_ns and a.omit_topics == b.omit_topics
    np.testing.assert_array_equal(_images(a, "head"), _images(b, "head"))
    np.testing.assert_array_equal(_actions(a), _actions(b))
    assert ia.kind == kind and len(ia.steps) >= 1


@pytest.mark.parametrize("seed", range(5))
def test_black_and_noise_frames_hit_exactly_the_reported_steps(seed: int) -> None:
    clean = _clip()
    for kind in ("black_frames", "noise_frames"):
        bad, what = corrupt(clean, kind, CTX, corruption_rng(seed, 0))
        view = what.params["view"]
        changed = np.flatnonzero((_images(bad, view) != _images(clean, view)).any(axis=(1, 2, 3)))
        assert changed.tolist() == list(what.steps)
        if kind == "black_frames":
            assert not _images(bad, view)[list(what.steps)].any()
        other = next(v for v in VIEWS if v != view)
        np.testing.assert_array_equal(_images(bad, other), _images(clean, other))


@pytest.mark.parametrize("seed", range(5))
def test_frozen_frames_repeat_the_held_frame(seed: int) -> None:
    clean = _clip()
    bad, what = corrupt(clean, "frozen_frames", CTX, corruption_rng(seed, 0))
    view, held = what.params["view"], what.params["held_step"]
    imgs = _images(bad, view)
    assert 3 <= len(what.steps) <= 8 and list(what.steps) == list(range(held + 1, held + 1 + len(what.steps)))
    for t in what.steps:
        np.testing.assert_array_equal(imgs[t], _images(clean, view)[held])
    changed = np.flatnonzero((imgs != _images(clean, view)).any(axis=(1, 2, 3)))
    assert changed.tolist() == list(what.steps)


def test_static_segment_inserts_identical_steps_that_hold_still() -> None:
    clean = _clip()
    bad, what = corrupt(clean, "static_segment", CTX, corruption_rng(1, 0))
    n = what.params["length"]
    assert 10 <= n <= 30 and len(bad.steps) == T + n == len(bad.times_ns)
    first = what.steps[0]
    for t in what.steps:
        np.testing.assert_array_equal(bad.steps[t].images["head"], bad.steps[first - 1].images["head"])
        np.testing.assert_array_equal(bad.steps[t].state, bad.steps[first - 1].state)
        np.testing.assert_array_equal(bad.steps[t].action, bad.steps[t].state)
    np.testing.assert_array_equal(bad.steps[what.steps[-1] + 1].state, clean.steps[first].state)
    assert np.all(np.diff(bad.times_ns) == clean.times_ns[1])


def test_timestamp_gap_shifts_every_later_step() -> None:
    clean = _clip()
    bad, what = corrupt(clean, "timestamp_gap", CTX, corruption_rng(2, 0))
    (at,) = what.steps
    jumps = np.diff(bad.times_ns) - clean.times_ns[1]
    assert np.flatnonzero(jumps).tolist() == [at - 1]
    assert jumps[at - 1] == what.params["gap_ns"] >= 5 * clean.times_ns[1]


@pytest.mark.parametrize("seed", range(5))
def test_action_spikes_are_far_outside_the_data(seed: int) -> None:
    clean = _clip()
    bad, what = corrupt(clean, "action_spike", CTX, corruption_rng(seed, 0))
    diff = np.abs(_actions(bad) - _actions(clean))
    assert np.flatnonzero(diff.max(axis=1) > 0).tolist() == list(what.steps)
    assert diff.max(axis=1)[list(what.steps)].min() >= 0.3  # beyond any real step-to-step change


def test_action_lag_delays_the_commands() -> None:
    clean = _clip()
    bad, what = corrupt(clean, "action_lag", CTX, corruption_rng(3, 0))
    lag = what.params["lag_steps"]
    np.testing.assert_array_equal(_actions(bad)[lag:], _actions(clean)[:-lag])
    np.testing.assert_array_equal(_actions(bad)[:lag], np.repeat(_actions(clean)[:1], lag, axis=0))


def test_language_mismatch_swaps_the_instruction_everywhere() -> None:
    bad, what = corrupt(_clip(), "language_mismatch", CTX, corruption_rng(4, 0))
    assert {s.instruction for s in bad.steps} == {what.params["injected"]}
    assert what.params["injected"] in CTX.other_instructions
    with pytest.raises(ValueError, match="other instructions"):
        corrupt(_clip(), "language_mismatch", Context(ARM7, VIEWS), corruption_rng(4, 0))


def test_missing_channel_is_absent_from_the_written_file(tmp_path: Path) -> None:
    bad, what = corrupt(_clip(), "missing_channel", CTX, corruption_rng(5, 0))
    meta = EpisodeMeta(source="arm7", embodiment="arm7", task="t", views=VIEWS, image_size=S, dt=0.05)
    with EpisodeWriter(tmp_path / "ep.mcap", meta, omit_topics=bad.omit_topics) as w:
        for step, time_ns in zip(bad.steps, bad.times_ns, strict=True):
            w.write_step(step, time_ns=time_ns)
    assert read_episode(tmp_path / "ep.mcap").missing_channels == (what.params["topic"],)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(0.0, 0.3), min_size=1, max_size=len(KINDS)).filter(lambda r: sum(r) <= 1),
    st.integers(0, 500),
    st.integers(0, 10_000),
)
def test_assign_gives_exact_counts(rates: list[float], n: int, seed: int) -> None:
    spec = CorruptionSpec(dict(zip(KINDS, rates, strict=False)))
    plan = assign(spec, n, seed)
    assert len(plan) == n
    for kind, rate in spec.rates.items():
        assert abs(plan.count(kind) - rate * n) <= 1
    assert sum(k is not None for k in plan) == min(round(sum(spec.rates.values()) * n), n)
    assert plan == assign(spec, n, seed)


def test_parse_forms_and_errors() -> None:
    assert CorruptionSpec.parse(["black_frames=0.1", "action_spike=0.05"]).rates == {
        "black_frames": 0.1,
        "action_spike": 0.05,
    }
    even = CorruptionSpec.parse(["0.9"]).rates
    assert set(even) == set(KINDS) and all(v == pytest.approx(0.1) for v in even.values())
    with pytest.raises(ValueError, match="unknown corruption kinds"):
        CorruptionSpec.parse(["blurry=0.1"])
    with pytest.raises(ValueError, match="sum to <= 1"):
        CorruptionSpec.parse(["black_frames=0.7", "action_lag=0.6"])
    with pytest.raises(ValueError, match="KIND=RATE"):
        CorruptionSpec.parse(["black_frames=lots"])


def test_action_spikes_skip_steps_without_a_measured_action() -> None:
    """A human clip that lost the hand at most steps still spikes, only where an action was measured."""
    clean = _clip()
    lost = [replace(s, action=np.full(14, np.nan)) if t % 5 else s for t, s in enumerate(clean.steps)]
    clip = replace(clean, steps=tuple(lost))
    for seed in range(10):
        _, what = corrupt(clip, "action_spike", CTX, corruption_rng(seed, 0))
        assert what.steps and all(t % 5 == 0 for t in what.steps)
