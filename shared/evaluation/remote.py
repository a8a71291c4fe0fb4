"""Evaluation episodes through a running inference service, without an operator.

`Evaluator` runs the harness's trials (`trials.run_trial`) in this process with a `RemoteController`:
reset with a held-out variation seed, ``POST /act`` (mode ``eval``, optionally naming a residual
adapter), execute K steps, repeat until the episode ends. The policy's noise is seeded by (seed,
decision), so two evaluations on the same seeds are paired: they differ only in the weights that
answered. Success rates come with 95% Wilson intervals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from shared.evaluation.scoring import wilson
from shared.evaluation.trials import RemoteController, run_trial
from shared.sim import make_env
from shared.wire.inference_client import InferenceClient

EVAL_SEED0 = 1_000_000
"""first held-out variation seed (rollout workers and demonstrations draw theirs elsewhere)"""


def eval_seeds(n: int) -> list[int]:
    return [EVAL_SEED0 + i for i in range(n)]


@dataclass(frozen=True)
class Evaluation:
    """One evaluation: per-seed outcomes and the weights that answered."""

    label: str
    seeds: tuple[int, ...]
    success: tuple[bool, ...]
    task_score: tuple[float, ...]
    model_versions: tuple[int, ...]
    """VLWA versions that answered (one, unless a sync happened mid-evaluation)"""
    adapter_versions: tuple[int, ...]
    """residual adapter versions applied (empty without an adapter)"""

    @property
    def n(self) -> int:
        return len(self.seeds)

    @property
    def successes(self) -> int:
        return sum(self.success)

    @property
    def rate(self) -> float:
        return self.successes / self.n if self.n else 0.0

    @property
    def mean_score(self) -> float:
        return float(np.mean(self.task_score)) if self.task_score else 0.0

    @property
    def ci95(self) -> tuple[float, float]:
        return wilson(self.successes, self.n)

    @property
    def adapter_version(self) -> int | None:
        return self.adapter_versions[-1] if self.adapter_versions else None


class Evaluator:
    """Trials without an operator against the service at `url`, in this process (one env, reused)."""

    def __init__(
        self,
        url: str,
        task: str,
        split: str,
        *,
        chunk_steps: int,
        gate: list[str],
        image_size: int,
        noise_scale: float = 1.0,
    ) -> None:
        self.env = make_env("arm7", task, split, image_size=image_size)
        self.client = InferenceClient(url, timeout_s=60.0, retry_for_s=120.0)
        self.chunk_steps = chunk_steps
        self.gate = frozenset(gate)
        self.noise_scale = noise_scale

    def run(self, seeds: list[int], adapter: str | None, label: str) -> Evaluation:
        controller = RemoteController(self.client, adapter, self.gate, self.noise_scale)
        results = [
            run_trial(self.env, controller, seed, self.chunk_steps).result
            for seed in tqdm(seeds, desc=f"eval {label}", leave=False)
        ]
        return Evaluation(
            label,
            tuple(seeds),
            tuple(r.success for r in results),
            tuple(r.score for r in results),
            tuple(sorted(controller.model_versions)),
            tuple(sorted(controller.adapter_versions)),
        )

    def close(self) -> None:
        self.client.close()
        self.env.close()
