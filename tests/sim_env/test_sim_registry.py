"""The whole environment registry: every id is a working gymnasium env that passes the checker."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from shared.sim import ENV_IDS, TASKS, make_env
from shared.sim.registration import env_id
from shared.sim.tasks import CATEGORIES


def test_registry_covers_every_task_and_category() -> None:
    assert set(ENV_IDS) == {env_id(e, t) for t, spec in TASKS.items() for e in spec.embodiments}
    categories = [spec.category for spec in TASKS.values()]
    assert categories.count("pnp_easy") >= 2 and "pnp_hard" in categories and "long_horizon" in categories
    assert set(categories) <= set(CATEGORIES)
    assert any(len(spec.subtasks) >= 4 for spec in TASKS.values() if spec.category == "long_horizon")
    assert any("biarm" in spec.embodiments for spec in TASKS.values())


@pytest.mark.parametrize("eid", ENV_IDS)
def test_create_reset_step_without_nan(eid: str) -> None:
    env = gymnasium.make(eid, image_size=32)
    env.action_space.seed(0)
    obs, info = env.reset(seed=0)
    for _ in range(3):
        obs, reward, _, _, info = env.step(env.action_space.sample())
        assert obs in env.observation_space
        assert np.isfinite(obs["state"]).all()
        assert all(d is None or np.isfinite(d).all() for d in info["depth"].values())
        assert np.isfinite(reward) and 0.0 <= info["task_score"] <= 100.0
        assert len(info["subtasks_done"]) == len(TASKS[env.unwrapped.task.name].subtasks)
    env.close()


@pytest.mark.parametrize("eid", ENV_IDS)
def test_gymnasium_env_checker(eid: str) -> None:
    env = gymnasium.make(eid, image_size=32)
    check_env(env.unwrapped)
    env.close()


def test_bad_arguments_name_the_field() -> None:
    with pytest.raises(KeyError, match="unknown task"):
        make_env("arm7", "no_such_task")
    with pytest.raises(KeyError, match="unknown split"):
        make_env("arm7", "cube_in_bin", split="nope")
    with pytest.raises(ValueError, match="no 'biarm' version"):
        make_env("biarm", "drawer_stow")
    env = make_env("arm7", "cube_in_bin", image_size=16)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3, np.float32))
    bad = env.action_space.sample()
    bad[2] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        env.step(bad)
    env.close()
