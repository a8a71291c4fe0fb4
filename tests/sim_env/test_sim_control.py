"""Control: IK tracks tool targets, executed actions carry IK joints, canonical chunks replay exactly."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from shared.core.chunks import canonicalize_chunk
from shared.core.geometry import matrix_to_pose6, pose6_to_matrix
from shared.sim import execute_chunk, make_env
from shared.sim.ik import ArmIK
from shared.sim.robots import ELBOW_OUT, HOME_JOINTS
from shared.sim.tasks.primitives import top_down


def test_ik_tracks_a_moving_target_and_never_jumps() -> None:
    ik = ArmIK(HOME_JOINTS, ELBOW_OUT)
    start = ik.tcp_pose()[:3, 3]
    goal = np.array([0.55, 0.25, 0.05])
    q_prev = ik.q
    for s in np.linspace(0, 1, 30):
        q = ik.solve(top_down(start + s * (goal - start), np.pi / 2))
        assert np.abs(q - q_prev).max() <= ik.max_step * ik.max_iters + 1e-9
        q_prev = q
    for _ in range(3):
        ik.solve(top_down(goal, np.pi / 2))
    T = ik.tcp_pose()
    np.testing.assert_allclose(T[:3, 3], goal, atol=1e-3)
    np.testing.assert_allclose(T[:3, :3], top_down(goal, np.pi / 2)[:3, :3], atol=1e-2)
    # An unreachable target moves the arm by at most the capped step, without error.
    q_prev = ik.q
    q = ik.solve(top_down((3.0, 0.0, 0.0), 0.0))
    assert np.abs(q - q_prev).max() <= ik.max_step * ik.max_iters + 1e-9


def test_executed_action_carries_the_ik_joints_and_reaches_the_target() -> None:
    env = make_env("arm7", "cube_in_bin", seed=0, image_size=32)
    obs, info = env.reset()
    target = info["ee_world"]["right"].copy()
    target[:3, 3] += (0.05, 0.05, -0.05)
    action = obs["state"].copy()
    action[7:13] = matrix_to_pose6(np.linalg.inv(info["cam_world"]["head"]) @ target)
    for _ in range(10):
        obs, _, _, _, info = env.step(action)
    executed = info["action"]
    np.testing.assert_allclose(executed[:7], env.bound_robot.arms[0].ik.q, atol=1e-6)
    np.testing.assert_allclose(executed[7:], action[7:], atol=1e-6)
    np.testing.assert_allclose(info["ee_world"]["right"][:3, 3], target[:3, 3], atol=4e-3)
    np.testing.assert_allclose(obs["state"][:7], executed[:7], atol=0.02)
    env.close()


def test_execute_chunk_replays_a_canonicalised_expert_chunk() -> None:
    # Record 8 expert actions, canonicalise them against the state at chunk start, replay the chunk in
    # a second env from the same seed: the executed targets must match the recorded ones.
    def fresh():
        env = make_env("biarm", "cube_in_bin", seed=5, image_size=32)
        obs, info = env.reset()
        return env, obs, info

    env, obs, info = fresh()
    expert = env.make_expert()
    for _ in range(5):
        obs, _, _, _, info = env.step(expert.act(obs, info))
    state0, cam0 = obs["state"].copy(), info["cam_world"]["head"].copy()
    actions, states = [], []
    for _ in range(8):
        obs, _, _, _, info = env.step(expert.act(obs, info))
        actions.append(info["action"])
        states.append(obs["state"])
    actions = np.stack(actions)
    canon, mask = canonicalize_chunk(env.embodiment, actions, state0, cam0, np.repeat(cam0[None], 8, 0))
    assert mask[:, env.embodiment.canonical_index].all()

    env2, obs2, info2 = fresh()
    expert2 = env2.make_expert()
    for _ in range(5):
        obs2, _, _, _, info2 = env2.step(expert2.act(obs2, info2))
    results = execute_chunk(env2, canon, steps=6)
    assert len(results) == 6
    for r, a in zip(results, actions[:6], strict=False):
        for sl in (slice(7, 13), slice(21, 27)):
            np.testing.assert_allclose(pose6_to_matrix(r.info["action"][sl]), pose6_to_matrix(a[sl]), atol=1e-4)
    np.testing.assert_allclose(results[-1].obs["state"], states[5], atol=1e-3)
    env.close()
    env2.close()


def test_kkt_solver_matches_mink() -> None:
    # Without null-space objectives both solvers take the minimum-norm step that meets the linearised
    # tool constraint: identical for a translation offset.
    rng = np.random.default_rng(0)
    plain = {"max_iters": 1, "elbow_weight": 0.0, "posture_weight": 0.0}
    kkt = ArmIK(HOME_JOINTS, ELBOW_OUT, solver="kkt", **plain)
    ref = ArmIK(HOME_JOINTS, ELBOW_OUT, solver="mink", **plain)
    for _ in range(5):
        q0 = HOME_JOINTS + rng.uniform(-0.3, 0.3, 7)
        kkt.reset(q0)
        ref.reset(q0)
        target = kkt.tcp_pose()
        target[:3, 3] += rng.uniform(-0.004, 0.004, 3)
        np.testing.assert_allclose(kkt.solve(target), ref.solve(target), atol=1e-6)
    # With the elbow objective both reach a far target exactly and keep the elbow out to the side.
    for solver in ("kkt", "mink"):
        ik = ArmIK(HOME_JOINTS, ELBOW_OUT, solver=solver)
        goal = top_down((0.45, 0.1, 0.06), 2.5)
        for _ in range(40):
            ik.solve(goal)
        np.testing.assert_allclose(ik.tcp_pose(), goal, atol=1e-4)
        assert ik.data.xpos[ik.model.body("link4").id][1] < -0.15, solver
