"""The outer loop's evaluation with the benchmark harness: ``evaluate(policy_dir, seeds) -> scores``.

Plugs into `services.central_learner.outer_loop.OuterLoop(evaluate=HarnessEvaluate(...))`. One trial
per seed on every configured task (the seeds are variation seeds, as in the harness), so the candidate
and the base are compared on the same scenes. Returns ``success_rate`` (what the publish rule compares),
``task_score`` (mean over every trial), ``trials``, and per task ``score/<task>``, ``successes/<task>`` and
``trials/<task>`` (what `gate.judge` compares).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shared.evaluation.scoring import TrialResult
from shared.evaluation.trials import PolicyController, run_trial
from shared.sim import make_env
from shared.vlwa import VLWAPolicy


@dataclass(frozen=True)
class HarnessEvaluate:
    tasks: tuple[str, ...] = ("cube_in_bin",)
    split: str = "seen"
    embodiment: str = "arm7"
    chunk_steps: int = 8
    max_steps: int | None = None
    """steps per trial (default: the task's limit)"""

    def __call__(self, policy_dir: Path, seeds: Sequence[int]) -> dict[str, float]:
        if not seeds:
            raise ValueError("evaluation: no seeds")
        policy = VLWAPolicy.load(policy_dir)
        controller = PolicyController(policy)
        results: list[TrialResult] = []
        for task in self.tasks:
            size = policy.config.vlm.vision.image_size
            env = make_env(self.embodiment, task, self.split, image_size=size, max_steps=self.max_steps)
            try:
                results += [run_trial(env, controller, int(seed), self.chunk_steps).result for seed in seeds]
            finally:
                env.close()
        scores = {
            "success_rate": float(np.mean([r.success for r in results])),
            "task_score": float(np.mean([r.score for r in results])),
            "trials": float(len(results)),
        }
        for task in self.tasks:
            mine = [r for r in results if r.task == task]
            scores[f"score/{task}"] = float(np.mean([r.score for r in mine]))
            scores[f"successes/{task}"] = float(sum(r.success for r in mine))
            scores[f"trials/{task}"] = float(len(mine))
        return scores
