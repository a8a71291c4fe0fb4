"""Targeted acquisition: every factor's gap becomes scenes that show it, and provenance survives curation."""

from __future__ import annotations

from pathlib import Path

import pytest

from services.central_learner.curation.acquisition import random_requests, targeted_requests
from services.central_learner.curation.coverage import FACTORS, Gap, factor_values
from services.central_learner.curation.embed import EncoderConfig
from services.central_learner.curation.pipeline import CurationConfig, curate
from shared.recording import read_episode
from shared.sim import TASKS
from shared.sim.generate import GenerateConfig, generate
from shared.sim.robots import get_robot
from shared.sim.tasks.base import draw_variation
from shared.sim.variation import get_split

# One value per factor that a seen arm7 corpus lacks.
GAPS = {
    "task": "cubes_in_bin", "embodiment": "biarm", "region": "beyond", "colour": "orange", "shape": "cylinder",
    "size": "large", "lighting": "dim", "table": "checker",
}  # fmt: skip


def test_every_factor_has_a_value_to_fill() -> None:
    assert set(GAPS) == set(FACTORS)


@pytest.mark.parametrize("factor", FACTORS)
def test_a_gap_of_any_factor_becomes_scenes_that_show_its_value(factor: str) -> None:
    gap = Gap(factor, GAPS[factor], episodes=0, density=0.0, reason="absent")
    requests = targeted_requests([gap], episodes=4)
    assert sum(r.episodes for r in requests) == 4
    for r in requests:
        assert r.provenance["gap"] == f"{factor}={GAPS[factor]}"
        impl, sides = TASKS[r.task].factory(), get_robot(r.source).sides
        for seed in r.variation_seeds:
            scene = draw_variation(impl, get_split(r.split), seed, sides).as_dict()
            assert factor_values(r.source, r.task, scene)[factor] == GAPS[factor]
    # Visual factors from human clips; where and what to act from a robot (cubes_in_bin: only biarm can).
    expected = {"task": "biarm", "embodiment": "biarm", "region": "arm7"}.get(factor, "human")
    assert {r.source for r in requests} == {expected}


def test_the_random_control_matches_sources_and_counts() -> None:
    gaps = [Gap("colour", "orange", 0, 0.0, "absent"), Gap("region", "beyond", 0, 0.0, "absent")]
    targeted = targeted_requests(gaps, episodes=6)
    control = random_requests(targeted, seed=1)
    assert [(r.source, r.episodes) for r in control] == [(r.source, r.episodes) for r in targeted]
    assert all(r.provenance["plan"] == "random" for r in control)


def test_provenance_survives_generation_and_curation(tmp_path: Path) -> None:
    (request,) = targeted_requests([Gap("colour", "orange", 0, 0.0, "absent")], episodes=3, top=1)[:1] or [None]
    assert request is not None
    config = GenerateConfig(
        source=request.source, task=request.task, episodes=request.episodes, out=tmp_path, split=request.split,
        seed=9, image_size=32, variation_seeds=request.variation_seeds, provenance=request.provenance,
        show_progress=False,
    )  # fmt: skip
    paths = generate(config)
    for path in paths:
        meta = read_episode(path, images=False).meta
        assert meta.info["provenance"] == request.provenance
        assert any(o["colour"] == "orange" for o in meta.variation["objects"].values())
    encoder = EncoderConfig(steps=10, batch_size=8, train_frames_per_episode=4, frames_per_clip=4)
    manifest = curate(tmp_path, CurationConfig(encoder=encoder), progress=False).manifest
    assert [e.provenance for e in manifest.episodes] == [request.provenance] * len(paths)
