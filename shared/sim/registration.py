"""Gymnasium registration: every task x embodiment as ``tandem/<embodiment>-<task>-v0``.

`gymnasium.make(id, split=..., seed=..., image_size=...)` forwards its keyword arguments to
`TandemEnv`. Episode limits are the env's own (`TaskSpec.max_steps`), so no TimeLimit wrapper is added.
"""

from __future__ import annotations

import gymnasium

from shared.sim.robots import ROBOTS
from shared.sim.tasks import TASKS

NAMESPACE = "tandem"


def env_id(embodiment: str, task: str) -> str:
    return f"{NAMESPACE}/{embodiment}-{task}-v0"


def register_envs() -> tuple[str, ...]:
    """Register every (task, embodiment) pair whose embodiment has a robot; returns all ids, sorted."""
    ids = []
    for task in TASKS.values():
        for emb in task.embodiments:
            if emb not in ROBOTS:
                continue
            eid = env_id(emb, task.name)
            ids.append(eid)
            if eid not in gymnasium.registry:
                gymnasium.register(
                    id=eid,
                    entry_point="shared.sim.env:TandemEnv",
                    kwargs={"embodiment": emb, "task": task.name},
                )
    return tuple(sorted(ids))
