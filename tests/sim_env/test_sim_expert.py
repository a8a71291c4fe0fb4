"""Scripted experts complete their tasks; episodes are deterministic; subtask scoring is latched."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from shared.sim import TASKS, make_env
from shared.sim.env import TandemEnv

ROBOT_ENVS = [(e, t) for t, spec in TASKS.items() for e in spec.embodiments if e in ("arm7", "biarm")]


def _episode(env: TandemEnv, variation_seed: int, noise: float = 0.0) -> list[tuple[dict, dict]]:
    expert = env.make_expert(noise=noise, seed=variation_seed)
    obs, info = env.reset(options={"variation_seed": variation_seed})
    trace = [(obs, info)]
    while True:
        obs, _, terminated, truncated, info = env.step(expert.act(obs, info))
        trace.append((obs, info))
        if terminated or truncated:
            return trace


@pytest.mark.parametrize(("embodiment", "task"), ROBOT_ENVS)
def test_expert_succeeds_on_seen_seeds(embodiment: str, task: str) -> None:
    env = make_env(embodiment, task, image_size=32)
    for seed in (0, 1):
        trace = _episode(env, seed, noise=0.3 * seed)
        _, last = trace[-1]
        assert last["success"] and last["task_score"] == 100.0, (seed, last["subtasks_done"])
        assert len(trace) - 1 < env.max_steps
        # Progress only grows, and subtasks complete in order (two may complete in one step).
        done = [info["subtasks_done"] for _, info in trace]
        counts = [sum(d) for d in done]
        assert counts == sorted(counts) and counts[0] == 0
        assert all(d == tuple(i < c for i in range(len(d))) for d, c in zip(done, counts, strict=True))
        assert last["moved_object"] in env.task_impl.objects
    env.close()


@pytest.mark.parametrize("split", ["stg", "ocag", "big"])
def test_expert_succeeds_on_unseen_splits(split: str) -> None:
    env = make_env("arm7", "cube_in_bin", split=split, image_size=32)
    assert _episode(env, 5)[-1][1]["success"]
    env.close()


def test_same_seed_gives_identical_observations() -> None:
    def run() -> list[tuple[dict, dict]]:
        env = make_env("arm7", "block_on_mat", seed=11, image_size=32)
        expert = env.make_expert(noise=0.5, seed=4)
        obs, info = env.reset()
        out = [(obs, info)]
        for _ in range(25):
            obs, _, _, _, info = env.step(expert.act(obs, info))
            out.append((obs, info))
        env.close()
        return out

    a, b = run(), run()
    for (oa, ia), (ob, ib) in zip(a, b, strict=True):
        for k in ("head", "left", "right", "state"):
            assert np.array_equal(oa[k], ob[k]), k
        assert oa["instruction"] == ob["instruction"]
        assert np.array_equal(ia["depth"]["head"], ib["depth"]["head"])
        assert ia["variation"] == ib["variation"] and ia["subtasks_done"] == ib["subtasks_done"]
    assert not np.array_equal(a[0][0]["head"], a[-1][0]["head"])


def test_different_seeds_give_different_episodes() -> None:
    env = make_env("arm7", "cube_in_bin", image_size=32)
    _, i0 = env.reset(seed=1)
    _, i1 = env.reset(seed=2)
    assert i0["variation"]["placements"] != i1["variation"]["placements"]
    _, again = env.reset(options={"variation_seed": i0["variation"]["seed"]})
    assert again["variation"] == i0["variation"]
    env.close()


def test_info_contract_at_reset() -> None:
    env = make_env("biarm", "cube_in_bin", image_size=32)
    obs, info = env.reset(seed=0)
    assert obs["state"].shape == (28,) and obs["state"].dtype == np.float32
    assert set(info["ee_world"]) == {"left", "right"}
    assert all(info["cam_world"][v].shape == (4, 4) for v in ("head", "left", "right"))
    assert info["subtask"] == 0 and info["progress"] == 0.0 and not info["success"]
    assert info["moved_object"] is None and info["action"] is None
    attrs = info["object_attributes"]["cube"]
    assert attrs["colour"] in obs["instruction"] and attrs["category"] == "cube"
    env.close()
