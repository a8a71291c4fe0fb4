"""Outer-loop rounds on real parts: redis registry, Zenoh publisher, stored episodes, a torchrun update, sim trials."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pytest
import torch
import zenoh

from services.central_learner.dataset import AggregatedDataset, SampleRef, TrainingSet, post_training_from_dir
from services.central_learner.finetune import FinetuneJob
from services.central_learner.intake import EpisodeStore
from services.central_learner.metrics import Metrics
from services.central_learner.outer_loop import ROUND_TAG, Evaluate, Finetune, OuterLoop, ScoreBook
from services.central_learner.settings import EvaluationConfig, FinetuneConfig, OuterLoopConfig
from services.central_learner.update import build_samples, weights_digest
from shared.evaluation.outer import HarnessEvaluate
from shared.vlwa import VLWAPolicy
from shared.weights.artifacts import ArtifactStore
from shared.weights.publisher import WeightPublisher
from shared.weights.registry import WeightRegistry
from shared.wire import redis_client
from shared.wire.schemas.manifest import DataSummary
from shared.wire.settings import RedisSettings
from tests.central_learner.conftest import KEY, forwarded

TINY = FinetuneConfig(samples=16, steps=2, batch_size=4)
EVAL = EvaluationConfig(seeds=[100_000], max_steps=16)
HARNESS = HarnessEvaluate(suites=((EVAL.task, EVAL.split),), chunk_steps=EVAL.chunk_steps, max_steps=EVAL.max_steps)


class World:
    def __init__(self, tmp: Path, session: zenoh.Session, redis_settings: RedisSettings, demos: list[Path]) -> None:
        client = redis_client.connect(redis_settings)
        self.publisher = WeightPublisher(
            session, WeightRegistry(client, KEY.encode()), ArtifactStore(tmp / "artifacts"), KEY.encode()
        )
        self.publisher.start()
        self.store = EpisodeStore(tmp / "episodes")
        self.scores = ScoreBook(client)
        self.dataset = AggregatedDataset(post_training_from_dir(demos[0].parent), {"post_training": 1, "rollouts": 1})
        self.work = tmp / "work"
        self.demos = demos

    def loop(
        self, *, finetune: Finetune | None = None, evaluate: Evaluate | None = None, targets: tuple[str, ...] = (),
        **config: Any,
    ) -> OuterLoop:  # fmt: skip
        return OuterLoop(
            self.publisher, self.store, self.dataset, self.scores, Metrics(),
            config=OuterLoopConfig(**{"every_successes": 2, "every_minutes": None, **config}),
            finetune=finetune or FinetuneJob(TINY), evaluate=evaluate or HARNESS, seeds=EVAL.seeds,
            work_dir=self.work, samples=TINY.samples, targets=targets,
        )  # fmt: skip

    def forward(self, episode_id: str, *, success: bool) -> None:
        path = self.demos[len(self.store) % len(self.demos)]
        assert self.store.store(forwarded(path, episode_id, success=success, segments=[(0, 8)]), "0-1") is not None


@pytest.fixture
def world(
    tmp_path: Path, zenoh_client: Callable[[], zenoh.Session], redis_settings: RedisSettings, demos: list[Path],
    policy_blob: Callable[[int], bytes],
) -> World:  # fmt: skip
    w = World(tmp_path, zenoh_client(), redis_settings, demos)
    w.publisher.publish_blob(policy_blob(0), data=DataSummary(notes="starter"))
    return w


def test_a_round_after_n_successes_publishes_a_candidate_not_worse_than_the_current(world: World) -> None:
    loop = world.loop()
    world.forward("ep-0", success=True)
    world.forward("ep-1", success=False)
    assert loop.due() is None  # one success of the two needed
    world.forward("ep-2", success=True)
    assert loop.due() == "successes"
    report = loop.run_round("successes")
    assert report.outcome == "published", report.reason
    assert (report.base_version, report.candidate_version, report.new_successes, report.new_episodes) == (1, 2, 2, 3)
    assert report.samples["post_training"] + report.samples["rollouts"] == TINY.samples
    assert report.samples["interventions"] == 0  # weight 0 in this mix
    registry = world.publisher.registry
    v2 = registry.get("vlwa", 2)
    assert v2.status == "published" and v2.parent == 1 and v2.metrics == report.candidate_scores
    assert set(v2.metrics) == {"success_rate", "task_score", "trials"} | {
        f"{k}/{EVAL.task}@{EVAL.split}" for k in ("score", "successes", "trials")
    }
    assert (v2.data.episodes, v2.data.successes) == (3 + 3, 2) and v2.data.notes.startswith(ROUND_TAG)
    assert world.publisher.current is not None and world.publisher.current.manifest.version == 2
    assert world.scores.get(1).scores == report.base_scores and world.scores.get(2).scores == v2.metrics  # type: ignore[union-attr]
    assert registry.check("vlwa", world.publisher.store) == []
    assert not (world.work / "checkpoints" / "candidate-1").exists()  # unpacked copy dropped, blob kept
    # Every stored episode counted towards exactly one round, also for a loop started anew (a restart).
    assert loop.due() is None and world.loop().due() is None
    world.forward("ep-3", success=True)
    world.forward("ep-4", success=True)
    assert world.loop().due() == "successes"


def test_a_candidate_worse_than_the_margin_allows_is_rejected_with_its_scores(world: World) -> None:
    world.forward("ep-0", success=True)
    report = world.loop(margin=-1.0).run_round()  # must beat the current success rate by 1.0: impossible
    assert report.outcome == "rejected" and "margin -1.000" in report.reason
    registry = world.publisher.registry
    assert registry.get("vlwa", 2).status == "rejected" and registry.get("vlwa", 2).metrics == report.candidate_scores
    assert registry.rejections("vlwa")[2].reason == report.reason
    assert registry.current("vlwa").version == 1  # type: ignore[union-attr]


def test_a_failed_update_is_recorded_and_does_not_retrigger(world: World) -> None:
    def broken(base_dir: Path, training_set: TrainingSet, out_dir: Path) -> Path:
        raise RuntimeError("out of memory on rank 0")

    evaluated: list[Path] = []

    def evaluate(policy_dir: Path, seeds: Sequence[int]) -> dict[str, float]:
        evaluated.append(policy_dir)
        return {"success_rate": 0.0}

    world.forward("ep-0", success=True)
    world.forward("ep-1", success=True)
    loop = world.loop(finetune=broken, evaluate=evaluate)
    report = loop.run_round(loop.due() or "requested")
    assert report.outcome == "failed" and "out of memory on rank 0" in report.reason
    assert evaluated == [] and [m.version for m in world.publisher.registry.versions("vlwa")] == [1]
    assert loop.due() is None and loop.status().history[-1].outcome == "failed"


def test_the_time_trigger_needs_new_episodes(world: World) -> None:
    loop = world.loop(every_successes=100, every_minutes=1e-6)
    assert loop.due() is None  # time is up but nothing new came in
    world.forward("ep-0", success=False)
    assert loop.due() == "time"


def test_a_candidate_left_by_an_interrupted_round_is_rejected_at_start(
    world: World, policy_blob: Callable[[int], bytes]
) -> None:
    orphan = world.publisher.add_candidate(policy_blob(1), data=DataSummary(notes=f"{ROUND_TAG} 7 (successes)"))
    uploaded = world.publisher.add_candidate(policy_blob(2), data=DataSummary(notes="uploaded by an operator"))
    loop = world.loop().start()
    loop.close()
    registry = world.publisher.registry
    assert registry.get("vlwa", orphan.version).status == "rejected"
    assert "interrupted" in registry.rejections("vlwa")[orphan.version].reason
    assert registry.get("vlwa", uploaded.version).status == "candidate"


def fit_to(demos: Sequence[Path]) -> Evaluate:
    """A score the data determines: exp(-stage-3 loss) on the demonstrations' own steps (fixed noise), with
    a weights digest so a test can tell the candidate's weights from its base's."""
    refs = [SampleRef(source="post_training", path=str(p), step=t) for p in demos for t in (0, 10, 20, 30)]

    def evaluate(policy_dir: Path, seeds: Sequence[int]) -> dict[str, float]:
        policy = VLWAPolicy.load(policy_dir)
        batch = policy.prepare(build_samples(policy, refs))
        with torch.no_grad():
            loss = float(policy.loss(batch, generator=torch.Generator().manual_seed(0))[0])
        return {"success_rate": math.exp(-loss), "loss": loss, "digest_prefix": int(weights_digest(policy)[:8], 16)}

    return evaluate


def test_a_round_moves_the_weights_towards_its_data(world: World, tmp_path: Path) -> None:
    """Learning, not only plumbing: the candidate's weights differ from the base's, and on a score the data
    determines the candidate beats its base."""
    world.forward("ep-0", success=True)
    world.forward("ep-1", success=True)
    finetune = FinetuneJob(FinetuneConfig(samples=32, steps=25, batch_size=8, lr=1e-3))
    report = world.loop(finetune=finetune, evaluate=fit_to(world.demos), margin=0.0).run_round()
    assert report.outcome == "published", report.reason
    base, cand = report.base_scores, report.candidate_scores
    assert cand["digest_prefix"] != base["digest_prefix"]
    assert cand["loss"] < 0.9 * base["loss"], (base, cand)


def test_the_tasks_gate_rejects_a_candidate_that_forgets_a_guard_task(world: World) -> None:
    def evaluate_as(*answers: dict[str, float]) -> Evaluate:
        queue = list(answers)
        return lambda policy_dir, seeds: queue.pop(0)

    def counts(**c: tuple[int, int]) -> dict[str, float]:
        out = {"success_rate": 0.5}
        for task, (k, n) in c.items():
            out |= {f"successes/{task}": float(k), f"trials/{task}": float(n)}
        return out

    world.forward("ep-0", success=True)
    forgetting = evaluate_as(counts(cube=(19, 30), block=(0, 20)), counts(cube=(7, 30), block=(13, 20)))
    report = world.loop(evaluate=forgetting, gate="tasks", targets=("cube",)).run_round()
    assert report.outcome == "rejected" and "block 13/20 -> 0/20" in report.reason, report.reason
    assert world.publisher.registry.current("vlwa").version == 1  # type: ignore[union-attr]
    world.forward("ep-1", success=True)
    lifting = evaluate_as(counts(cube=(16, 30), block=(12, 20)))  # the base's scores are known by now
    report = world.loop(evaluate=lifting, gate="tasks", targets=("cube",)).run_round()
    assert report.outcome == "published" and "cube 7/30 -> 16/30 (target): ok" in report.reason, report.reason
