"""Rendering: every view of every robot embodiment shows something and follows the robot."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np
import pytest

from shared.core.geometry import matrix_to_pose6
from shared.core.views import VIEW_ORDER
from shared.sim import make_env
from shared.sim.render import MultiViewRenderer


@pytest.mark.parametrize(("embodiment", "views"), [("arm7", ("head", "right")), ("biarm", ("head", "left", "right"))])
def test_each_view_is_not_blank_and_changes_when_the_robot_moves(embodiment: str, views: tuple[str, ...]) -> None:
    env = make_env(embodiment, "cube_in_bin", seed=3)
    obs0, info0 = env.reset()
    assert tuple(v for v in VIEW_ORDER if info0["cam_world"][v] is not None) == views
    # Swing every arm's tool sideways and down: the wrist cameras move, the arms cross the head view.
    action = obs0["state"].astype(np.float64).copy()
    ee = env.embodiment.native_slices
    for side in env.robot.sides:
        sl = ee[f"{side}.ee_pose"]
        target = info0["ee_world"][side].copy()
        target[:3, 3] += (0.12, 0.15 if side == "right" else -0.15, -0.12)
        cam_inv = np.linalg.inv(info0["cam_world"]["head"])
        action[sl] = matrix_to_pose6(cam_inv @ target)
    for _ in range(8):
        obs1, *_ = env.step(action.astype(np.float32))
    for v in VIEW_ORDER:
        img0, img1 = obs0[v], obs1[v]
        assert img0.shape == (64, 64, 3) and img0.dtype == np.uint8
        if v not in views:
            assert not img0.any() and not img1.any(), f"absent view {v} must be a zero image"
            continue
        assert img0.std() > 5.0, f"{embodiment} view {v} looks blank (std {img0.std():.1f})"
        changed = np.abs(img0.astype(int) - img1.astype(int)).max(axis=-1) > 20
        assert changed.mean() > 0.02, f"{embodiment} view {v}: only {changed.mean():.1%} of pixels changed"
    env.close()


def test_depth_is_metric_and_matches_a_ray_cast() -> None:
    env = make_env("arm7", "cube_in_bin", seed=1)
    _, info = env.reset()
    depth = info["depth"]["head"]
    assert depth.dtype == np.float32 and depth.shape == (64, 64)
    assert info["depth"]["left"] is None
    m, d = env.model, env.data
    cam = m.camera("head").id
    R = d.cam_xmat[cam].reshape(3, 3)
    f = 0.5 * 64 / np.tan(np.deg2rad(m.cam_fovy[cam]) / 2)
    for row, col in ((5, 5), (32, 32), (60, 40)):
        ray_cam = np.array([(col + 0.5 - 32) / f, -(row + 0.5 - 32) / f, -1.0])
        ray = R @ ray_cam
        geom = np.array([-1], np.int32)
        dist = mujoco.mj_ray(m, d, d.cam_xpos[cam], ray / np.linalg.norm(ray), None, 1, -1, geom)
        expected = dist / np.linalg.norm(ray_cam)  # distance along the optical axis
        assert depth[row, col] == pytest.approx(expected, rel=2e-3)
    env.close()


def test_multi_view_renderer_matches_mujoco_renderer() -> None:
    env = make_env("biarm", "block_on_mat", seed=2)
    env.reset()
    cams = [env.model.camera(n).id for n in ("head", "left/wrist", "right/wrist")]
    ours = MultiViewRenderer(64, 3)
    ours.bind(env.model, cams)
    rgb, depth = ours.render(env.data)
    ref = mujoco.Renderer(env.model, 64, 64)
    ref.update_scene(env.data, cams[0])
    # Colour is identical for the first camera; the others differ slightly because the headlight
    # stays where the first camera put it (one scene update per frame).
    assert np.array_equal(ref.render(), rgb[0])
    for i, cam in enumerate(cams):
        ref.enable_depth_rendering()
        ref.update_scene(env.data, cam)
        np.testing.assert_allclose(ref.render(), depth[i], rtol=1e-5)
        ref.disable_depth_rendering()
    ref.close()
    ours.close()
    env.close()
