"""The human source as a gymnasium env: registration, checker, scripted hand, grasp, moving head, estimates."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from shared.sim import ENV_IDS, TASKS, make_env
from shared.sim.human import HUMAN_TASKS, BoundHuman, EstimatorConfig
from shared.sim.human.robot import SIDE
from shared.sim.registration import env_id


def test_human_envs_are_registered_for_their_tasks() -> None:
    assert {env_id("human", t) for t in HUMAN_TASKS} <= set(ENV_IDS)
    assert all("human" in TASKS[t].embodiments for t in HUMAN_TASKS)
    assert {"pnp_easy", "long_horizon"} <= {TASKS[t].category for t in HUMAN_TASKS}


@pytest.mark.parametrize("task", HUMAN_TASKS)
def test_gymnasium_checker_passes(task: str) -> None:
    env = gymnasium.make(env_id("human", task), image_size=32)
    check_env(env.unwrapped)
    env.close()


def _play(task: str, seed: int, noise: float = 0.0, image_size: int = 32):
    env = make_env("human", task, seed=seed, image_size=image_size)
    obs, info = env.reset(seed=seed)
    expert = env.make_expert(noise=noise, seed=seed)
    obj = env.task_impl.objects[0]
    trace = [(obs, info, env.bound_robot.holding, env.sim.body_pos(obj))]
    while True:
        obs, _, terminated, truncated, info = env.step(expert.act(obs, info))
        trace.append((obs, info, env.bound_robot.holding, env.sim.body_pos(obj)))
        if terminated or truncated:
            break
    return env, trace


@pytest.mark.parametrize("task", HUMAN_TASKS)
def test_scripted_hand_completes_the_task(task: str) -> None:
    results = []
    for seed in range(4):
        env, trace = _play(task, seed, noise=0.3)
        results.append(trace[-1][1]["success"])
        env.close()
    assert all(results), results


def test_hand_grasps_by_attachment_and_lets_go() -> None:
    env, trace = _play("cube_in_bin", seed=3)
    held = [h for _, _, h, _ in trace]
    assert "cube" in held and held[0] is None and held[-1] is None
    first, last = held.index("cube"), len(held) - 1 - held[::-1].index("cube")
    # While held (past the closing step, before the lowering touches the bin), the cube rides rigidly
    # with the hand's grasp point, up and over.
    carried = trace[first + 2 : last]
    tool = np.stack([info["ee_world"][SIDE][:3, 3] for _, info, _, _ in carried])
    cube = np.stack([p for *_, p in carried])
    offset = np.linalg.norm(cube - tool, axis=1)
    assert np.ptp(offset) < 1e-3 and offset.max() < 0.035
    assert np.ptp(cube[:, 2]) > 0.05 and np.linalg.norm(cube[-1, :2] - cube[0, :2]) > 0.1
    assert trace[-1][1]["moved_object"] == "cube" and trace[-1][1]["success"]
    env.close()


def test_head_camera_moves_and_only_the_head_view_exists() -> None:
    env, trace = _play("block_on_mat", seed=1)
    cams = np.stack([info["cam_world"]["head"] for _, info, *_ in trace])
    assert np.linalg.norm(cams[-1, :3, 3] - cams[0, :3, 3]) > 0.005
    assert np.abs(np.diff(cams[:, 2, 3])).max() > 1e-4  # it bobs
    heads = np.stack([obs["head"] for obs, *_ in trace]).astype(int)
    assert heads.std() > 10 and np.abs(np.diff(heads, axis=0)).mean() > 0.5  # not blank, changes
    assert all(not obs["left"].any() and not obs["right"].any() for obs, *_ in trace)
    assert trace[0][1]["cam_world"]["left"] is None and trace[0][1]["depth"]["right"] is None
    env.close()


def test_observation_is_the_true_pose_and_the_estimate_is_noisy_with_nan_left_hand() -> None:
    env = make_env("human", "cube_in_bin", image_size=16)
    qualities = {}
    for seed in range(40):
        obs, _ = env.reset(seed=seed)
        bound = env.bound_robot
        assert isinstance(bound, BoundHuman)
        emb = env.embodiment
        left = emb.native_slices["left.ee_pose"].start
        est = bound.pose_estimate()
        assert np.isnan(est[left : left + 21]).all() and (obs["state"][left : left + 21] == 0).all()
        right = slice(left + 21, left + 27)
        if bound.quality == "good" and bound.visible():
            assert 0.7 < bound.pose_confidence() <= 1.0
            assert np.linalg.norm(est[right][:3] - obs["state"][right][:3]) < 0.05
        if bound.quality == "missing":
            assert np.isnan(est).all() and bound.pose_confidence() == 0.0
        qualities[seed] = bound.quality
    env.close()
    cfg = EstimatorConfig()
    bad = sum(q != "good" for q in qualities.values()) / len(qualities)
    # Binomial(40, 0.3): mean 0.3, std 0.072; 3.5 sigma either side.
    assert abs(bad - (cfg.unreliable_fraction + cfg.missing_fraction)) < 0.26
    assert {"good", "unreliable", "missing"} <= set(qualities.values())
