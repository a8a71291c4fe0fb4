"""The outer loop's evaluation with the benchmark harness: ``evaluate(policy_dir, seeds) -> scores``.

Plugs into `services.central_learner.outer_loop.OuterLoop(evaluate=HarnessEvaluate(...))`. One trial
per seed on every suite (a task on a split; the seeds are variation seeds, as in the harness), so the
candidate and the base are compared on the same scenes. The first suite is the target: ``success_rate``
(what the margin rule compares) is its success rate. ``task_score`` is the mean over every trial, and per
suite ``score/<name>``, ``successes/<name>`` and ``trials/<name>`` (what `gate.judge` compares), with
`suite_name` ``<task>@<split>``: the target on the split beyond post-training and the guard tasks on the
post-training split are then distinct suites even for the same task.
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

Suite = tuple[str, str]
"""(task, split)"""


def suite_name(task: str, split: str) -> str:
    return f"{task}@{split}"


@dataclass(frozen=True)
class HarnessEvaluate:
    suites: tuple[Suite, ...] = (("cube_in_bin", "seen"),)
    """the target first, then the guard suites"""
    embodiment: str = "arm7"
    chunk_steps: int = 8
    max_steps: int | None = None
    """steps per trial (default: the task's limit)"""

    def __post_init__(self) -> None:
        if not self.suites:
            raise ValueError("evaluation: no suites")

    @property
    def target(self) -> str:
        return suite_name(*self.suites[0])

    def __call__(self, policy_dir: Path, seeds: Sequence[int]) -> dict[str, float]:
        if not seeds:
            raise ValueError("evaluation: no seeds")
        policy = VLWAPolicy.load(policy_dir)
        controller = PolicyController(policy)
        size = policy.config.vlm.vision.image_size
        by_suite: dict[str, list[TrialResult]] = {}
        for task, split in self.suites:
            env = make_env(self.embodiment, task, split, image_size=size, max_steps=self.max_steps)
            try:
                trials = [run_trial(env, controller, int(seed), self.chunk_steps).result for seed in seeds]
            finally:
                env.close()
            by_suite[suite_name(task, split)] = trials
        every = [r for trials in by_suite.values() for r in trials]
        scores = {
            "success_rate": float(np.mean([r.success for r in by_suite[self.target]])),
            "task_score": float(np.mean([r.score for r in every])),
            "trials": float(len(every)),
        }
        for name, trials in by_suite.items():
            scores[f"score/{name}"] = float(np.mean([r.score for r in trials]))
            scores[f"successes/{name}"] = float(sum(r.success for r in trials))
            scores[f"trials/{name}"] = float(len(trials))
        return scores
