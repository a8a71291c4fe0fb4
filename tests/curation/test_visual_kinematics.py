"""Frame statistics, kinematic checks and the instruction-object check: pure functions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.central_learner.curation import kinematics as kin
from services.central_learner.curation import visual as vis
from services.central_learner.curation.crossmodal import instruction_names_object
from services.central_learner.curation.digest import camera_motion, depth_change

RNG = np.random.default_rng(0)


def _scene(n: int = 12, size: int = 32) -> np.ndarray:
    """A smooth gradient with a square that moves one pixel per frame."""
    yy, xx = np.mgrid[0:size, 0:size]
    frames = np.empty((n, size, size, 3), np.uint8)
    for t in range(n):
        img = np.stack([100 + 2 * xx, 80 + yy, 120 + 0 * xx], axis=-1).astype(np.float64)
        img[10:16, 5 + t : 11 + t] = (220, 30, 30)
        frames[t] = np.clip(img, 0, 255).astype(np.uint8)
    return frames


def test_black_noise_and_blur_stand_out() -> None:
    frames = _scene()
    frames[3] = 0
    frames[5] = RNG.integers(0, 256, frames[5].shape, dtype=np.uint8)
    frames[7] = frames[7].mean(axis=(0, 1), keepdims=True).astype(np.uint8)  # all detail gone
    s = vis.frame_stats(frames)
    black = vis.black_frames(s, level=12.0)
    assert np.flatnonzero(black).tolist() == [3]
    ref_rough = float(np.median(s.roughness))
    assert np.flatnonzero(vis.corrupted_frames(s, ref_rough, 20.0, 40.0, black)).tolist() == [5]
    ref_sharp = float(np.median(s.sharpness))
    assert np.flatnonzero(vis.blurred_frames(s, ref_sharp, 0.15, black)).tolist() == [7]


def test_a_good_frame_between_black_ones_is_not_corrupted() -> None:
    frames = _scene()
    frames[4] = 0
    frames[6] = 0
    s = vis.frame_stats(frames)
    black = vis.black_frames(s, level=12.0)
    assert s.novelty[5] > 40.0  # it does stand out from its (black) neighbours
    assert not vis.corrupted_frames(s, float(np.median(s.roughness)), 20.0, 40.0, black).any()


def test_frame_stats_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="uint8"):
        vis.frame_stats(np.zeros((3, 8, 8, 3), np.float32))


def test_frozen_frames_and_runs() -> None:
    frames = _scene()
    frames[6:10] = frames[5]  # four repeats of frame 5
    repeats = vis.frozen_frames(vis.frame_stats(frames), level=0.01)
    assert np.flatnonzero(repeats).tolist() == [6, 7, 8, 9]
    assert not vis.runs(repeats, 5).any()
    assert np.array_equal(vis.runs(repeats, 4), repeats)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.booleans(), max_size=40), st.integers(1, 6))
def test_runs_keeps_only_long_runs(bits: list[bool], length: int) -> None:
    mask = np.array(bits, dtype=bool)
    out = vis.runs(mask, length)
    assert not (out & ~mask).any()
    for start, end in zip(*(np.flatnonzero(np.diff(np.r_[0, out.astype(int), 0]) == s) for s in (1, -1)), strict=True):
        assert end - start >= length


def test_depth_change_ignores_millimetre_creep() -> None:
    depth = np.full((4, 8, 8), 0.5, np.float32)
    depth[1] += 0.002  # the whole view creeps 2 mm: not scene motion
    depth[2, :2] += 0.05  # a quarter of the view moves 5 cm
    depth[3, 5, 5] = np.nan  # a pixel loses its depth
    share = depth_change(depth)
    assert share[1] == 0.0
    assert share[2] == pytest.approx(0.25)
    assert share[3] == pytest.approx(0.25 + 1 / 64)


def test_camera_motion_units() -> None:
    poses = np.repeat(np.eye(4)[None], 3, axis=0)
    poses[1, 0, 3] = 0.02  # 2 cm
    c, s = np.cos(0.04), np.sin(0.04)
    poses[2, :3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]  # back to the origin and a 0.04 rad turn
    assert camera_motion(poses) == pytest.approx([0.0, 2.0, 2.0])


# ------------------------------------------------------------------------------------------ kinematics

ARM = kin.blocks("arm7")
JOINTS = next(b for b in ARM if b.kind == "joints")
ROT = next(b for b in ARM if b.kind == "rotation")


def _arm_motion(n: int = 40) -> tuple[np.ndarray, np.ndarray]:
    t = np.linspace(0, 1, n)[:, None]
    state = np.zeros((n, 14))
    state[:, :7] = 0.5 * np.sin(2 * t + np.arange(7))
    state[:, 7:10] = [0.4, 0.0, 0.3] + 0.1 * t
    state[:, 10:13] = [np.pi - 0.05, 0.0, 0.0]
    state[:, 13] = 1.0
    action = np.concatenate([state[1:], state[-1:]])
    return state, action


def test_blocks_cover_the_native_layout() -> None:
    dims = sorted(i for b in kin.blocks("biarm") for i in range(b.dims.start, b.dims.stop))
    assert dims == list(range(28))
    assert {b.kind for b in kin.blocks("human")} == {"position", "rotation", "points"}


def test_rotation_distance_is_geodesic_across_the_wrap() -> None:
    a = np.array([[np.pi - 0.01, 0.0, 0.0]])
    b = np.array([[-(np.pi - 0.01), 0.0, 0.0]])  # the same axis flipped: 0.02 rad apart
    assert kin.pairwise_distance(a, b, "rotation")[0] == pytest.approx(0.02, abs=1e-6)
    assert kin.pairwise_distance(a, b, "position")[0] == pytest.approx(2 * (np.pi - 0.01))


@settings(max_examples=40, deadline=None)
# Sizes above threshold * end_factor (0.9): the bar at the last step, which has no later state to check.
@given(st.integers(0, 39), st.floats(0.95, 2.5), st.integers(0, 6))
def test_an_action_spike_is_found_where_it_is(t: int, size: float, joint: int) -> None:
    state, action = _arm_motion()
    action[t, joint] += size
    spikes = kin.action_spikes(state, action, JOINTS, threshold=0.6, lag=1)
    assert spikes[t]
    assert spikes.sum() == 1


def test_a_followed_excursion_is_not_an_action_fault() -> None:
    state, action = _arm_motion()
    state[11, 2] += 1.0  # the (estimated) state shows it too: action[10] = state[11]
    action = np.concatenate([state[1:], state[-1:]])
    assert not kin.action_spikes(state, action, JOINTS, threshold=0.6, lag=1).any()
    assert kin.spike_steps(state, JOINTS, threshold=0.6)[11]


def test_smooth_motion_and_the_axis_angle_wrap_are_not_spikes() -> None:
    state, action = _arm_motion()
    action[20:, 10:13] = [-(np.pi - 0.05), 0.0, 0.0]  # the same orientation written the other way
    for b in ARM:
        if b.kind != "gripper":
            assert not kin.action_spikes(state, action, b, threshold=0.5, lag=1).any(), b.name


def test_identical_and_still_steps() -> None:
    state, _ = _arm_motion()
    state[10:20] = state[10]
    same = kin.identical_steps(state)
    assert np.flatnonzero(same).tolist() == list(range(11, 20))
    speed = {"joints": 0.02, "gripper": 0.02, "points": 0.005, "position": 0.005, "rotation": 0.02}
    still = kin.still_steps(state, ARM, speed, fs=10.0)
    assert still[11:19].all() and not still[25:].any()
    assert not kin.still_steps(np.full((5, 14), np.nan), ARM, speed, fs=10.0).any()


def test_non_finite_allows_whole_missing_hands_only() -> None:
    x = np.zeros((3, 42))
    x[0, :21] = np.nan  # the left hand left the view
    x[1, 25] = np.nan  # one coordinate of the right wrist: malformed
    bad = kin.non_finite(x, allow_missing_blocks=True, embodiment="human")
    assert bad.tolist() == [False, True, False]
    assert kin.non_finite(x, allow_missing_blocks=False, embodiment="human").tolist() == [True, True, False]


@settings(max_examples=30, deadline=None)
@given(st.integers(-4, 6))
def test_lag_fit_recovers_a_delay(shift: int) -> None:
    n = 80
    t = np.arange(n) / 10.0
    state = np.zeros((n, 14))
    state[:, :7] = np.sin(t[:, None] * (1.0 + 0.1 * np.arange(7)))
    action = np.roll(state, -1 + shift, axis=0)  # state[t] reaches action[t + shift - 1]
    fit = kin.lag_fit(state, action, kin.tracking_dims("arm7"), max_lag=10)
    assert fit is not None
    assert fit.best == 1 - shift
    assert fit.at(1 - shift) == pytest.approx(0.0, abs=1e-9)


def test_lag_fit_needs_motion_and_actions() -> None:
    still = np.zeros((40, 14))
    assert kin.lag_fit(still, still, kin.tracking_dims("arm7")) is None
    state, _ = _arm_motion()
    assert kin.lag_fit(state, np.full_like(state, np.nan), kin.tracking_dims("arm7"), max_lag=5) is None


# ------------------------------------------------------------------------------------------ crossmodal


@pytest.mark.parametrize(
    ("text", "moved", "attributes", "expected"),
    [
        ("put the red cube in the white bin", "cube", {"category": "cube", "shape": "box", "colour": "red"}, True),
        ("put the small red cube in the bin", "cube", {"category": "cube", "colour": "red"}, True),
        ("put the red cylinder in the bin", "cube", {"category": "cube", "shape": "cylinder", "colour": "red"}, True),
        ("place the red block on the red mat", "cube", {"category": "cube", "shape": "box", "colour": "red"}, False),
        ("insert the green square peg into the white block", "cube", {"category": "cube", "colour": "green"}, False),
        ("put the blue cube in the bin", "cube", {"category": "cube", "colour": "red"}, False),
        (
            "put the yellow cube inside the drawer",
            "item",
            {"category": "item", "shape": "box", "colour": "yellow"},
            True,
        ),
        ("stack it", "obj/widget", {}, False),
        ("put the widget away", "obj/widget", {}, True),
    ],
)
def test_instruction_names_the_moved_object(text: str, moved: str, attributes: dict, expected: bool) -> None:
    spoken = {"put", "the", "red", "cube", "in", "bin", "place", "block", "on", "mat", "drawer", "yellow"}
    assert instruction_names_object(text, moved, attributes, spoken) is expected
