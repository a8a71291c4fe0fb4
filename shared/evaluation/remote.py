"""Evaluation episodes through a running inference service, without an operator, and their statistics.

`Evaluator` runs episodes in this process: reset with a held-out variation seed, ``POST /act`` (mode
``eval``, optionally naming a residual adapter), execute K steps, repeat until the episode ends. The
policy's noise is seeded by (seed, decision), so two evaluations on the same seeds are paired: they
differ only in the weights that answered. The residual acts only in the gated phases (the base chunk
is executed elsewhere), as the edge's design intends. Success rates come with 95% Wilson intervals.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from shared.sim import execute_chunk, make_env
from shared.sim.stages import current_phase
from shared.wire.inference_client import InferenceClient
from shared.wire.schemas.transition import EpisodeSummary

EVAL_SEED0 = 1_000_000
"""first held-out variation seed (rollout workers and demonstrations draw theirs elsewhere)"""


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate k / n."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def operator_share(episodes: Iterable[EpisodeSummary]) -> float:
    """Fraction of the episodes' env steps an operator drove (nan without steps)."""
    steps = interventions = 0
    for e in episodes:
        steps, interventions = steps + e.steps, interventions + e.intervention_steps
    return interventions / steps if steps else float("nan")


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
    """Episodes without an operator, in this process (one env, reused across evaluations)."""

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
        self.noise_scale = noise_scale
        self.env = make_env("arm7", task, split, image_size=image_size)
        self.client = InferenceClient(url, timeout_s=60.0, retry_for_s=120.0)
        self.chunk_steps = chunk_steps
        self.gate = set(gate)

    def run(self, seeds: list[int], adapter: str | None, label: str) -> Evaluation:
        success, scores, models, adapters = [], [], set(), set()
        emb = self.env.embodiment
        for seed in tqdm(seeds, desc=f"eval {label}", leave=False):
            obs, info = self.env.reset(options={"variation_seed": seed})
            decision = 0
            while True:
                resp = self.client.act(
                    embodiment=emb.name, instruction=obs["instruction"], state=obs["state"],
                    views={v: obs[v] for v in emb.views}, mode="eval", residual_adapter=adapter,
                    seed=(seed * 1000 + decision) % (2**31 - 1), client_id="evaluator", noise_scale=self.noise_scale,
                )  # fmt: skip
                models.add(resp.model_version)
                if resp.residual_version is not None:
                    adapters.add(resp.residual_version)
                gated = "*" in self.gate or current_phase(self.env) in self.gate
                chunk = resp.canonical if gated or resp.base_canonical is None else resp.base_canonical
                results = execute_chunk(self.env, chunk, steps=self.chunk_steps)
                obs, info = results[-1].obs, results[-1].info
                decision += 1
                if results[-1].terminated or results[-1].truncated:
                    break
            success.append(bool(info["success"]))
            scores.append(float(info["task_score"]))
        return Evaluation(
            label, tuple(seeds), tuple(success), tuple(scores), tuple(sorted(models)), tuple(sorted(adapters))
        )

    def close(self) -> None:
        self.client.close()
        self.env.close()
