"""Human source building blocks: hand geometry, head motion, simulated pose recovery."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shared.core.geometry import matrix_to_pose6, pose6_to_matrix
from shared.sim.human.estimator import EstimatorConfig, PoseEstimator, draw_quality
from shared.sim.human.hand import CLOSED_TIPS, OPEN_TIPS, closure_of, fingertips
from shared.sim.human.head import HeadMotion, head_pose
from shared.sim.human.robot import T_TOOL_WRIST, T_WRIST_TOOL


@settings(max_examples=50, deadline=None)
@given(st.floats(0.0, 1.0))
def test_closure_inverts_fingertips(c: float) -> None:
    assert closure_of(fingertips(c)) == pytest.approx(c, abs=1e-9)


def test_closed_hand_is_tighter_than_open() -> None:
    spread = lambda tips: np.linalg.norm(tips - tips.mean(axis=0), axis=1).mean()  # noqa: E731
    assert spread(CLOSED_TIPS) < 0.6 * spread(OPEN_TIPS)
    assert closure_of(fingertips(2.0)) == 1.0 and closure_of(fingertips(-1.0)) == 0.0


def test_tool_to_wrist_puts_the_palm_over_the_grasp_point() -> None:
    """A top-down tool (approach along world -z) gives a palm-down wrist above the tool point."""
    tool = np.eye(4)
    tool[:3, :3] = np.diag([-1.0, 1.0, -1.0])
    tool[:3, 3] = (0.4, 0.0, 0.05)
    wrist = tool @ T_TOOL_WRIST
    assert wrist[:3, 2] == pytest.approx([0.0, 0.0, 1.0])  # back of the hand up: palm faces down
    assert wrist[2, 3] > tool[2, 3] + 0.04
    np.testing.assert_allclose(T_TOOL_WRIST @ T_WRIST_TOOL, np.eye(4), atol=1e-12)


@pytest.mark.parametrize("seed", range(6))
def test_head_camera_moves_and_keeps_the_table_in_view(seed: int) -> None:
    motion = HeadMotion.sample(np.random.default_rng(seed))
    poses = np.stack([head_pose(motion, t) for t in np.arange(0.0, 6.0, 0.04)])
    R = poses[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
    centre = np.array([0.4, 0.0, 0.0, 1.0])
    in_cam = np.linalg.inv(poses) @ centre
    assert (in_cam[:, 2] < -0.3).all()  # MuJoCo cameras look along -z
    assert (np.abs(in_cam[:, :2] / -in_cam[:, 2:3]) < np.tan(np.deg2rad(35))).all()
    travel = np.linalg.norm(poses[-1, :3, 3] - poses[0, :3, 3])
    heights = poses[:, 2, 3]
    yaw = np.arctan2(poses[:, 1, 2], poses[:, 0, 2])
    assert travel > 0.03 and np.ptp(heights) > 0.01 and np.ptp(yaw) > 0.05  # walks, bobs, turns


def test_quality_fractions_follow_the_config() -> None:
    cfg = EstimatorConfig(unreliable_fraction=0.25, missing_fraction=0.15)
    rng = np.random.default_rng(0)
    draws = [draw_quality(cfg, rng) for _ in range(4000)]
    assert draws.count("missing") / 4000 == pytest.approx(0.15, abs=0.02)
    assert draws.count("unreliable") / 4000 == pytest.approx(0.25, abs=0.02)
    with pytest.raises(ValueError, match="sum <= 1"):
        EstimatorConfig(unreliable_fraction=0.7, missing_fraction=0.5)


def _run(quality: str, frames: int = 200, visible: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    est = PoseEstimator(EstimatorConfig(), quality, np.random.default_rng(1))  # type: ignore[arg-type]
    truth = pose6_to_matrix(np.array([0.05, -0.1, -0.5, 0.3, -0.2, 0.1]))
    tips = fingertips(0.3)
    out = [est.estimate(truth, tips, visible) for _ in range(frames)]
    hands = np.stack([h for h, _ in out])
    conf = np.array([c for _, c in out])
    err = np.linalg.norm(hands[:, :3] - truth[:3, 3], axis=1)
    return hands, conf, err


def test_good_clips_are_accurate_and_confident() -> None:
    hands, conf, err = _run("good")
    ok = ~np.isnan(hands).any(axis=1)
    assert ok.mean() > 0.95 and conf.mean() >= 0.75 and (conf[ok] > 0.7).all()
    assert np.nanmedian(err) < 0.015
    np.testing.assert_allclose(hands[ok, 6:].reshape(-1, 5, 3).mean(axis=0), fingertips(0.3), atol=2e-3)


def test_unreliable_clips_are_noisy_and_unconfident() -> None:
    hands, conf, err = _run("unreliable")
    assert conf.mean() < 0.4 and np.nanmedian(err) > 0.03
    assert np.isnan(hands).any(axis=1).mean() > 0.05


def test_missing_clips_and_out_of_view_frames_have_no_pose() -> None:
    for hands, conf, _ in (_run("missing"), _run("good", visible=False)):
        assert np.isnan(hands).all() and (conf == 0).all()


def test_estimates_are_in_the_native_layout() -> None:
    hands, _, _ = _run("good", frames=5)
    rot = pose6_to_matrix(hands[0, :6])[:3, :3]
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-9)
    assert hands.shape == (5, 21)
    assert matrix_to_pose6(pose6_to_matrix(hands[0, :6])) == pytest.approx(hands[0, :6], abs=1e-9)
