"""Closed-loop evaluation of a policy checkpoint: trials in simulation on held-out variation seeds.

Each trial resets the environment with ``variation_seed = seed``, then asks the policy for a chunk and
plays its first `chunk_steps` steps (`services.sim_env.execute_chunk`) until the episode terminates
(every subtask done) or truncates (the step limit). The policy's noise is seeded by the trial's seed,
so the same checkpoint on the same seeds gives the same scores. This is the outer loop's own
evaluation; the evaluation harness (`services.central_learner.evaluate`) can replace it through
`OuterLoop(evaluate=...)`.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from services.central_learner.settings import EvaluationConfig
from shared.embodiments import get_embodiment
from shared.vlwa import VLWAPolicy

log = logging.getLogger(__name__)


class SimEvaluate:
    """`evaluate(policy_dir, seeds) -> {"success_rate", "task_score", "trials"}`."""

    def __init__(self, config: EvaluationConfig) -> None:
        self.config = config

    def __call__(self, policy_dir: Path, seeds: Sequence[int]) -> dict[str, float]:
        from services.sim_env import execute_chunk, make_env

        cfg = self.config
        if not seeds:
            raise ValueError("evaluation: no seeds")
        policy = VLWAPolicy.load(policy_dir)
        emb = get_embodiment(cfg.embodiment)
        steps = min(cfg.chunk_steps, policy.config.expert.horizon)
        env = make_env(cfg.embodiment, cfg.task, cfg.split, image_size=cfg.image_size, max_steps=cfg.max_steps)
        successes, scores = [], []
        try:
            for seed in seeds:
                obs, info = env.reset(options={"variation_seed": seed})
                generator = torch.Generator().manual_seed(seed)
                done = False
                while not done:
                    views = {v: obs[v] for v in emb.views}
                    chunk = policy.act(views, obs["instruction"], obs["state"], emb.name, generator=generator)
                    last = execute_chunk(env, chunk.canonical, steps)[-1]
                    obs, info = last.obs, last.info
                    done = last.terminated or last.truncated
                successes.append(bool(info["success"]))
                scores.append(float(info["task_score"]))
        finally:
            env.close()
        result = {"success_rate": float(np.mean(successes)), "task_score": float(np.mean(scores)), "trials": len(seeds)}
        log.info("evaluated %s on %d seeds: %s", policy_dir.name, len(seeds), result)
        return result
