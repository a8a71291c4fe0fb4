"""Coverage: the density estimate finds a planted gap, factors read from real episodes, the report end to end."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from services.central_learner import coverage
from services.central_learner.curation.coverage import coverage as covered
from services.central_learner.curation.coverage import (
    factor_values,
    find_gaps,
    knn_density,
    nn_radius,
    vocabulary,
)
from shared.sim import make_env
from shared.sim.generate import GenerateConfig, generate
from shared.vlwa import VLWAPolicy


def test_the_density_estimate_finds_a_planted_gap() -> None:
    rng = np.random.default_rng(0)
    dense = [rng.normal(c, 0.05, size=(60, 8)) for c in (0.0, 3.0)]  # red and blue: two crowded clusters
    spread = rng.normal(-3.0, 1.5, size=(8, 8))  # green: a few episodes scattered far apart
    x = np.concatenate([*dense, spread])
    factors = [{"colour": c} for c in ["red"] * 60 + ["blue"] * 60 + ["green"] * 8]
    density = knn_density(x)
    gaps = find_gaps(density, factors, {"colour": ("red", "blue", "green", "orange")})
    assert [(g.value, g.reason) for g in gaps] == [("orange", "absent"), ("green", "sparse")]
    assert gaps[1].episodes == 8 and gaps[1].density < 0.2


@given(arrays(np.float64, st.tuples(st.integers(3, 40), st.just(4)), elements=st.floats(-10, 10)),
       st.floats(0.1, 10.0), st.floats(-5, 5))  # fmt: skip
@settings(max_examples=50, deadline=None)
def test_relative_density_ignores_the_units_and_the_origin(x: np.ndarray, scale: float, shift: float) -> None:
    x = x + np.arange(len(x))[:, None] * 1e-3  # distinct points
    np.testing.assert_allclose(knn_density(x * scale + shift), knn_density(x), rtol=1e-6)


points = arrays(np.float64, st.tuples(st.integers(2, 30), st.just(3)), elements=st.floats(-5, 5))


@given(points, points, st.floats(0.01, 3.0))
@settings(max_examples=60, deadline=None)
def test_coverage_grows_with_the_corpus_and_is_full_at_the_largest_distance(
    corpus: np.ndarray, probe: np.ndarray, radius: float
) -> None:
    part = corpus[: len(corpus) // 2 + 1]
    assert 0.0 <= covered(part, probe, radius) <= covered(corpus, probe, radius) <= 1.0
    assert covered(corpus[:0], probe, radius) == 0.0
    reach = float(np.max(np.min(np.linalg.norm(probe[:, None] - corpus[None], axis=-1), axis=1)))
    assert covered(corpus, probe, reach + 1e-6) == 1.0  # sklearn's distances carry ~1e-8 of rounding
    assert covered(corpus, probe, nn_radius(corpus, probe)) >= 0.5  # the median's side


def test_factors_read_the_recorded_variation() -> None:
    env = make_env("arm7", "cube_in_bin", split="ocag", image_size=16)
    env.reset(options={"variation_seed": 5})
    f = factor_values("arm7", "cube_in_bin", env.variation.as_dict())
    cube = env.variation.objects["cube"]
    assert f | {"colour": cube.colour, "shape": cube.shape} == f
    assert f["region"] == "seen" and f["lighting"] == "seen" and f["table"] == "seen"
    env.close()
    big = make_env("arm7", "cube_in_bin", split="big", image_size=16)
    big.reset(options={"variation_seed": 5})
    g = factor_values("arm7", "cube_in_bin", big.variation.as_dict())
    assert g["lighting"] in ("dim", "bright") and g["table"] in ("flat", "checker", "gradient")
    assert all(g[k] in vocabulary()[k] for k in g)
    big.close()


def test_the_report_names_what_a_seen_corpus_lacks(tmp_path: Path) -> None:
    for task in ("cube_in_bin", "block_on_mat"):
        generate(
            GenerateConfig(source="arm7", task=task, episodes=4, out=tmp_path / "data", seed=3, image_size=32,
                           show_progress=False)
        )  # fmt: skip
    VLWAPolicy.random_init(seed=0).save(tmp_path / "policy")
    out = tmp_path / "coverage"
    result = coverage.main([
        "--data", str(tmp_path / "data"), "--checkpoint", str(tmp_path / "policy"), "--out", str(out),
        "--frames", "2", "--no-progress",
    ])  # fmt: skip
    assert result["episodes"] == 8
    counts = {(r["factor"], r["value"]): r["episodes"] for r in result["table"]}
    assert counts[("task", "cube_in_bin")] == counts[("task", "block_on_mat")] == 4
    absent = {(g["factor"], g["value"]) for g in result["gaps"] if g["reason"] == "absent"}
    assert {("colour", "orange"), ("region", "beyond"), ("task", "peg_in_hole"), ("lighting", "dim")} <= absent
    assert json.loads((out / "gaps.json").read_text())["gaps"] == result["gaps"]
    assert (out / "coverage.png").stat().st_size > 5000 and "## Gaps" in (out / "coverage.md").read_text()
