"""The VLWA update under torchrun with two DDP ranks (gloo on this CPU machine): one set of weights, one version."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import zenoh

from services.central_learner.finetune import FinetuneJob
from services.central_learner.settings import FinetuneConfig
from services.central_learner.update import weights_digest
from shared.vlwa import VLWAPolicy
from shared.weights.artifacts import unbundle
from shared.wire.schemas.manifest import DataSummary
from shared.wire.settings import RedisSettings
from tests.central_learner.test_outer_loop import World, fit_to


def test_two_ranks_end_with_identical_weights_and_one_version_is_published(
    tmp_path: Path, zenoh_client: Callable[[], zenoh.Session], redis_settings: RedisSettings, demos: list[Path],
    policy_blob: Callable[[int], bytes],
) -> None:  # fmt: skip
    world = World(tmp_path, zenoh_client(), redis_settings, demos)
    world.publisher.publish_blob(policy_blob(0), data=DataSummary(notes="starter"))
    world.forward("ep-0", success=True)
    world.forward("ep-1", success=True)
    finetune = FinetuneJob(FinetuneConfig(samples=16, steps=12, batch_size=4, lr=1e-3, nproc=2))
    t0 = time.monotonic()
    report = world.loop(finetune=finetune, evaluate=fit_to(world.demos), margin=0.0).run_round("successes")
    seconds = time.monotonic() - t0
    assert report.outcome == "published", report.reason
    ranks = finetune.last_reports
    assert [(r.rank, r.world_size, r.backend) for r in ranks] == [(0, 2, "gloo"), (1, 2, "gloo")]
    assert ranks[0].digest == ranks[1].digest  # gradients averaged: the same update on both ranks
    assert ranks[0].losses != ranks[1].losses  # ... computed on different shards
    assert ranks[0].samples + ranks[1].samples == 16
    # Learning, not only plumbing: new weights, and a better fit to the data that determines the score.
    base, cand = report.base_scores, report.candidate_scores
    assert cand["digest_prefix"] != base["digest_prefix"]
    assert cand["loss"] < 0.9 * base["loss"], (base, cand)
    # Exactly one new version, and it holds rank 0's weights (rank 1 never wrote a checkpoint).
    versions = world.publisher.registry.versions("vlwa")
    assert [(m.version, m.status) for m in versions] == [(1, "superseded"), (2, "published")]
    unbundle(world.publisher.store.get(versions[1].sha256), tmp_path / "published")
    assert weights_digest(VLWAPolicy.load(tmp_path / "published")) == ranks[0].digest
    job = world.work / "checkpoints" / "candidate-1.job"
    assert sorted(p.name for p in job.glob("rank-*.json")) == ["rank-0.json", "rank-1.json"]
    update_s = report.seconds["finetune"]
    print(f"two-rank round: {seconds:.1f} s (torchrun job {update_s:.1f} s, in the ranks {ranks[0].seconds:.1f} s)")
