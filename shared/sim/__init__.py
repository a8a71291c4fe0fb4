"""Tandem's MuJoCo manipulation suite: robots, tasks with subtasks, seeded splits, scripted experts.

Public interface (see docs/sim.md):

- `make_env(embodiment, task, split="seen", seed=None, image_size=64, **kw) -> TandemEnv`
- `ENV_IDS`: the registered gymnasium ids, ``tandem/<embodiment>-<task>-v0``
- `TASKS`: name -> `TaskSpec` (category, subtasks, embodiments, max_steps)
- `SPLITS`: name -> `SplitSpec` (seen, stg, ocag, big; near, the RL experiments' setting; broad, a corpus's breadth)
- `execute_chunk(env, canonical_chunk, steps=None)`: play a canonical action chunk
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import shared.sim.human  # noqa: F401  (registers the human source before the ids are listed)
from shared.sim.chunk import StepResult, execute_chunk
from shared.sim.env import TandemEnv
from shared.sim.registration import env_id, register_envs
from shared.sim.tasks import TASKS, TaskSpec
from shared.sim.variation import SEEN_REGION, SPLITS, WORKSPACE

ENV_IDS: tuple[str, ...] = register_envs()


def make_env(
    embodiment: str, task: str, split: str = "seen", seed: int | None = None, image_size: int = 64, **kw
) -> TandemEnv:
    """A `TandemEnv` (unwrapped; `gymnasium.make(env_id(embodiment, task))` gives the checked one)."""
    return TandemEnv(embodiment=embodiment, task=task, split=split, seed=seed, image_size=image_size, **kw)


__all__ = [
    "ENV_IDS",
    "SEEN_REGION",
    "SPLITS",
    "TASKS",
    "WORKSPACE",
    "StepResult",
    "TandemEnv",
    "TaskSpec",
    "env_id",
    "execute_chunk",
    "make_env",
]
