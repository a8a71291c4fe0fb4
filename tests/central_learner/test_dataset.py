"""The aggregated dataset: allocation by mixing ratios (properties), step draws, sources, training sets."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from services.central_learner.curation.manifest import DatasetManifest, EpisodeRecord
from services.central_learner.dataset import (
    SOURCES,
    AggregatedDataset,
    SourceEpisode,
    allocate,
    draw,
    forwarded_episodes,
    post_training_from_dir,
    post_training_from_manifest,
)
from services.central_learner.intake import EpisodeStore
from tests.central_learner.conftest import forwarded

available_st = st.fixed_dictionaries({s: st.integers(0, 1000) for s in SOURCES})
ratios_st = st.fixed_dictionaries({s: st.sampled_from([0.0, 0.1, 0.2, 0.5, 1.0, 3.0]) for s in SOURCES})


@given(available_st, ratios_st, st.integers(0, 5000))
def test_allocate_never_overdraws_a_source_and_shares_the_rest_by_ratio(available: dict, ratios: dict, n: int) -> None:
    counts = allocate(available, ratios, n)
    live = [s for s in SOURCES if available[s] > 0 and ratios[s] > 0]
    assert sum(counts.values()) == min(n, sum(available[s] for s in live))
    assert all(counts[s] == 0 for s in SOURCES if s not in live)
    assert all(0 <= counts[s] <= available[s] for s in SOURCES)
    free = [s for s in live if counts[s] < available[s]]  # not exhausted: shares by ratio of what is left
    budget = n - sum(counts[s] for s in live if s not in free)
    for s in free:
        assert abs(counts[s] - budget * ratios[s] / sum(ratios[f] for f in free)) < 1.0


@given(st.fixed_dictionaries({s: st.integers(5000, 10_000) for s in SOURCES}), ratios_st, st.integers(0, 5000))
def test_allocate_is_proportional_when_every_source_has_enough(available: dict, ratios: dict, n: int) -> None:
    counts = allocate(available, ratios, n)
    live = [s for s in SOURCES if ratios[s] > 0]
    for s in live:
        assert abs(counts[s] - n * ratios[s] / sum(ratios[x] for x in live)) < 1.0


def test_a_source_of_two_steps_gives_two_draws_and_the_others_take_its_share() -> None:
    counts = allocate({"post_training": 9000, "rollouts": 2, "interventions": 5382}, dict.fromkeys(SOURCES, 1.0), 5000)
    assert counts == {"post_training": 2499, "rollouts": 2, "interventions": 2499}


@given(st.lists(st.tuples(st.integers(0, 50), st.integers(1, 20)), min_size=1, max_size=5), st.integers(1, 200))
def test_draws_land_inside_the_usable_spans(spans: list[tuple[int, int]], n: int) -> None:
    ranges = tuple((s, s + length) for s, length in spans)
    ep = SourceEpisode("interventions", Path("x.mcap"), ranges, "x")
    refs = draw([ep], n, np.random.default_rng(0))
    assert len(refs) == n
    assert all(any(s <= r.step < e for s, e in ranges) for r in refs)


def test_draws_weigh_episodes_by_their_usable_steps() -> None:
    long = SourceEpisode("rollouts", Path("long.mcap"), ((0, 90),), "long")
    short = SourceEpisode("rollouts", Path("short.mcap"), ((0, 10),), "short")
    refs = draw([long, short], 4000, np.random.default_rng(1))
    share = sum(r.path == "long.mcap" for r in refs) / len(refs)
    assert 0.87 < share < 0.93


def test_a_stored_episode_feeds_its_autonomous_finish_when_successful_and_interventions_on_its_segments(
    tmp_path: Path, demos: list[Path]
) -> None:
    store = EpisodeStore(tmp_path / "episodes")
    clean = store.store(forwarded(demos[0], "ep-clean", success=True), "1-0")
    ok = store.store(forwarded(demos[0], "ep-ok", success=True, segments=[(8, 16), (20, 24)]), "1-1")
    failed = store.store(forwarded(demos[1], "ep-failed", success=False, segments=[(0, 8), (40, 10_000)]), "2-0")
    taken = store.store(forwarded(demos[2], "ep-taken", success=True, segments=[(5, 10_000)]), "3-0")
    assert clean is not None and ok is not None and failed is not None and taken is not None
    assert [(e.source, e.spans) for e in forwarded_episodes(clean, store.path(clean))] == [
        ("rollouts", ((0, clean.num_steps),))
    ]
    # the steps before a takeover (0-8, 16-20) are the stall it fixed: only the finish after the last one trains
    a = forwarded_episodes(ok, store.path(ok))
    assert [(e.source, e.spans) for e in a] == [
        ("rollouts", ((24, ok.num_steps),)), ("interventions", ((8, 16), (20, 24))),
    ]  # fmt: skip
    b = forwarded_episodes(failed, store.path(failed))
    assert [(e.source, e.spans) for e in b] == [("interventions", ((0, 8), (40, failed.num_steps)))]
    # the operator drove to the end: nothing autonomous to learn from
    assert [e.source for e in forwarded_episodes(taken, store.path(taken))] == ["interventions"]


def test_training_set_mixes_the_three_sources_by_ratio(tmp_path: Path, demos: list[Path]) -> None:
    store = EpisodeStore(tmp_path / "episodes")
    store.store(forwarded(demos[0], "ep-ok", success=True), "1-0")
    store.store(forwarded(demos[1], "ep-int", success=False, segments=[(8, 24)]), "2-0")
    post = post_training_from_dir(demos[0].parent)
    assert len(post) == 3 and all(e.source == "post_training" for e in post)
    dataset = AggregatedDataset(post, {"post_training": 0.5, "rollouts": 0.25, "interventions": 0.25})
    stored = [(r, store.path(r)) for r in store.records()]
    ts = dataset.training_set(stored, 60, seed=0)
    by_source = {s: sum(x.source == s for x in ts.samples) for s in SOURCES}
    assert by_source == {"post_training": 30, "rollouts": 15, "interventions": 15}
    assert all(8 <= x.step < 24 for x in ts.samples if x.source == "interventions")
    assert (ts.summary.episodes, ts.summary.successes, ts.summary.interventions) == (5, 1, 1)
    assert ts.summary.dataset_hash and dataset.training_set(stored, 60, seed=0) == ts  # reproducible
    # 16 intervention steps: a larger set draws each about once and gives the rest of their share away
    capped = dataset.training_set(stored, 200, seed=0).samples
    assert sum(x.source == "interventions" for x in capped) == 16 and len(capped) == 200
    # Without post-training data its share goes to the others.
    alone = AggregatedDataset([], dataset.ratios).training_set(stored, 30, seed=0)
    assert {s: sum(x.source == s for x in alone.samples) for s in SOURCES} == {
        "post_training": 0, "rollouts": 15, "interventions": 15,
    }  # fmt: skip


def test_post_training_from_a_curation_manifest_uses_kept_explicit_episodes_on_valid_steps(
    tmp_path: Path, demos: list[Path]
) -> None:
    def record(path: Path, **kw: object) -> EpisodeRecord:
        fields = {
            "episode_id": path.stem, "path": path.name, "source": "sim", "embodiment": "arm7", "task": "cube_in_bin",
            "control_interface": "ee", "group": "g", "num_steps": 50, "kept": True, "channels": ("explicit",), **kw,
        }  # fmt: skip
        return EpisodeRecord(**fields)

    manifest = DatasetManifest(
        created_at=datetime.now(UTC), data_root=str(demos[0].parent), config={},
        episodes=(
            record(demos[0], invalid_spans=((10, 20),)),
            record(demos[1], channels=("implicit",)),
            record(demos[2], kept=False, channels=()),
        ),
    )  # fmt: skip
    manifest.save(tmp_path / "manifest.json")
    items = post_training_from_manifest(tmp_path / "manifest.json")
    assert [(e.path, e.spans) for e in items] == [(demos[0], ((0, 10), (20, 50)))]
