"""Closed-loop evaluation of a policy checkpoint for the outer loop: trials on held-out variation seeds.

A thin adapter from the service's `EvaluationConfig` to the benchmark harness's trial
(`evaluation.trials.run_trial` with a `PolicyController`): the environment is reset with
``variation_seed = seed`` and the policy's noise is seeded by the seed, so the same checkpoint on the
same seeds gives the same scores, and the outer loop's numbers are the harness's numbers.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from services.central_learner.settings import EvaluationConfig
from shared.evaluation.trials import PolicyController, run_trial
from shared.vlwa import VLWAPolicy

log = logging.getLogger(__name__)


class SimEvaluate:
    """`evaluate(policy_dir, seeds) -> {"success_rate", "task_score", "trials"}`."""

    def __init__(self, config: EvaluationConfig) -> None:
        self.config = config

    def __call__(self, policy_dir: Path, seeds: Sequence[int]) -> dict[str, float]:
        from shared.sim import make_env

        cfg = self.config
        if not seeds:
            raise ValueError("evaluation: no seeds")
        controller = PolicyController(VLWAPolicy.load(policy_dir))
        env = make_env(cfg.embodiment, cfg.task, cfg.split, image_size=cfg.image_size, max_steps=cfg.max_steps)
        try:
            results = [run_trial(env, controller, int(seed), cfg.chunk_steps).result for seed in seeds]
        finally:
            env.close()
        scores = {
            "success_rate": float(np.mean([r.success for r in results])),
            "task_score": float(np.mean([r.score for r in results])),
            "trials": float(len(results)),
        }
        log.info("evaluated %s on %d seeds: %s", policy_dir.name, len(seeds), scores)
        return scores
