"""The edge's episode table: success, intervention and autonomous rates, per served VLWA version."""

from __future__ import annotations

from datetime import UTC, datetime

from services.edge_actor.envs import EnvTable, EpisodeRecord
from shared.wire.schemas.transition import EpisodeSummary


def record(n: int, *, success: bool, interventions: int = 0, version: int = 1, complete: bool = True) -> EpisodeRecord:
    now = datetime.now(UTC)
    summary = EpisodeSummary(
        edge_id="edge-0", env_id="env-0", episode_id=f"ep-{n}", task="cube_in_bin", embodiment="arm7", split="near",
        seed=n, steps=50, task_score=100.0 if success else 0.0, success=success, complete=complete,
        interventions=interventions, intervention_steps=8 * interventions, recording=f"ep-{n}.mcap",
        model_version=version, started_at=now, ended_at=now,
    )  # fmt: skip
    return EpisodeRecord(summary=summary)


def test_autonomous_success_excludes_assisted_successes_and_rates_follow_the_version() -> None:
    table = EnvTable()
    outcomes = [(True, 0, 1), (True, 1, 1), (False, 1, 1), (False, 0, 1), (True, 0, 2), (True, 0, 2), (False, 2, 2)]
    for n, (success, interventions, version) in enumerate(outcomes):
        table.finish(record(n, success=success, interventions=interventions, version=version))
    table.finish(record(99, success=True, version=2, complete=False))  # cut short: not counted at all
    every = table.rates(window=100)
    assert (every.episodes, every.success, every.autonomous) == (7, 4 / 7, 3 / 7)
    v1, v2 = table.rates(100, model_version=1), table.rates(100, model_version=2)
    assert (v1.episodes, v1.success, v1.autonomous, v1.interventions) == (4, 0.5, 0.25, 0.5)
    assert (v2.episodes, v2.success, v2.autonomous, v2.interventions) == (3, 2 / 3, 2 / 3, 1 / 3)
    assert table.rates(2, model_version=1).episodes == 2 and table.rates(100, model_version=7).episodes == 0
