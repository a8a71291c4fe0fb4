"""Spherical k-means, SemDeDup and group-relative selection."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.central_learner.curation.dedup import (
    SelectionConfig,
    normalize_rows,
    select_group,
    semdedup,
    spherical_kmeans,
)


def _blobs(seed: int, k: int, per: int, dim: int = 16, noise: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    centres = normalize_rows(rng.standard_normal((k, dim)))
    truth = np.repeat(np.arange(k), per)
    x = centres[truth] + noise * rng.standard_normal((k * per, dim))
    return x, truth


def _same_partition(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.array_equal(a[:, None] == a[None, :], b[:, None] == b[None, :]))


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 6), st.integers(3, 10))
def test_kmeans_recovers_separated_directions(seed: int, k: int, per: int) -> None:
    x, truth = _blobs(seed, k, per)
    centres = normalize_rows(x[np.unique(truth, return_index=True)[1]])
    if np.max(centres @ centres.T - 2 * np.eye(k)) > 0.6:
        return  # random centres landed too close together to count as separated
    result = spherical_kmeans(x * 7.5, k, seed=seed)  # scale must not matter
    assert _same_partition(result.labels, truth)
    assert np.allclose(np.linalg.norm(result.centroids, axis=1), 1.0)


def test_kmeans_caps_k_at_distinct_points_and_never_empties_a_cluster() -> None:
    x = np.repeat(np.eye(3), 4, axis=0)
    result = spherical_kmeans(x, k=10)
    assert len(result.centroids) == 3
    assert set(result.labels.tolist()) == {0, 1, 2}


def test_semdedup_keeps_the_best_of_each_duplicate_set() -> None:
    rng = np.random.default_rng(0)
    base = normalize_rows(rng.standard_normal((5, 32)))
    x = np.concatenate([base, base + 1e-3 * rng.standard_normal((5, 32))])
    priority = np.concatenate([np.zeros(5), np.ones(5)])  # the copies are better
    result = semdedup(x, np.zeros(10, dtype=int), epsilon=0.01, priority=priority)
    assert result.keep.tolist() == [False] * 5 + [True] * 5
    assert result.duplicate_of[:5].tolist() == [5, 6, 7, 8, 9]
    assert np.all(result.similarity[:5] > 0.99)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 40), st.floats(0.0, 0.5), st.integers(1, 4))
def test_semdedup_invariants(seed: int, n: int, eps: float, n_clusters: int) -> None:
    rng = np.random.default_rng(seed)
    x = normalize_rows(rng.standard_normal((n, 4)))
    labels = rng.integers(0, n_clusters, n)
    result = semdedup(x, labels, eps, priority=rng.standard_normal(n))
    sims = x @ x.T
    for c in np.unique(labels):
        kept = np.nonzero(result.keep & (labels == c))[0]
        assert len(kept) >= 1
        off = sims[np.ix_(kept, kept)][~np.eye(len(kept), dtype=bool)]
        assert np.all(off <= 1.0 - eps + 1e-12)
    for i in np.nonzero(~result.keep)[0]:
        j = result.duplicate_of[i]
        assert result.keep[j] and labels[j] == labels[i]
        assert sims[i, j] > 1.0 - eps


def test_epsilon_zero_keeps_every_distinct_item() -> None:
    x = normalize_rows(np.random.default_rng(1).standard_normal((20, 8)))
    assert semdedup(x, np.zeros(20, dtype=int), 0.0, np.zeros(20)).keep.all()


def test_bad_shapes_are_named() -> None:
    with pytest.raises(ValueError, match="labels and priority"):
        semdedup(np.eye(3), np.zeros(2, dtype=int), 0.1, np.zeros(3))
    with pytest.raises(ValueError, match="quality"):
        select_group(np.eye(3), np.zeros(4), SelectionConfig())


def _group(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Four scenes of 10 distinct episodes each, plus one rare scene of 2; qualities around 0."""
    x, _ = _blobs(seed, 4, 10, dim=32, noise=0.15)
    rng = np.random.default_rng(seed + 1)
    rare = normalize_rows(rng.standard_normal((1, 32))) + 0.05 * rng.standard_normal((2, 32))
    x = np.concatenate([x, rare])
    q = 0.1 * rng.standard_normal(len(x))
    return x, q


def test_selection_removes_planted_duplicates_and_keeps_uniques() -> None:
    x, q = _group()
    rng = np.random.default_rng(5)
    dup_src = np.array([0, 11, 25, 38])
    dups = x[dup_src] + 1e-3 * rng.standard_normal((4, 32))
    xs = np.concatenate([x, dups])
    qs = np.concatenate([q, q[dup_src] - 0.01])
    sel = select_group(xs, qs, SelectionConfig(epsilon=0.02))
    assert not sel.keep[len(x) :].any()
    assert np.all(sel.reason[len(x) :] == "near_duplicate")
    assert sel.duplicate_of[len(x) :].tolist() == dup_src.tolist()
    assert sel.keep[: len(x)].all()


def test_low_quality_is_relative_and_rare_scenes_are_protected() -> None:
    x, q = _group()
    q[3] = -5.0  # a terrible episode inside a well-populated scene
    q[41] = -5.0  # equally terrible, but one of only two episodes of a rare scene
    sel = select_group(x, q, SelectionConfig())
    assert sel.reason[3] == "low_quality"
    assert sel.keep[41]
    assert sel.protected[41] in {"rare_scene", "representative"}
    assert sel.keep.sum() == len(x) - 1


@settings(max_examples=20, deadline=None)
@given(st.floats(1.0, 100.0), st.floats(-10.0, 10.0))
def test_selection_ignores_shift_and_scale_above_the_floor(scale: float, shift: float) -> None:
    x, q = _group(3)  # spread ~0.15, above the 0.1 floor, and scaling up keeps it above
    q[7] = -4.0
    a = select_group(x, q, SelectionConfig())
    b = select_group(x, scale * q + shift, SelectionConfig())
    assert np.array_equal(a.keep, b.keep)
    assert np.array_equal(a.reason, b.reason)


def test_a_flat_group_does_not_condemn_a_hair() -> None:
    x, _ = _group(4)
    q = np.zeros(len(x))
    q[5] = -0.05  # every score equal but one, a hair lower: MAD is 0, the floor holds
    assert select_group(x, q, SelectionConfig()).keep.all()
    q[5] = -2.0
    assert select_group(x, q, SelectionConfig()).reason[5] == "low_quality"


def test_unjudged_items_are_only_deduplicated() -> None:
    x, q = _group(5)
    q[3] = -5.0
    judged = np.ones(len(x), dtype=bool)
    judged[3] = False
    sel = select_group(x, q, SelectionConfig(), judged=judged)
    assert sel.keep[3]
    with pytest.raises(ValueError, match="judged"):
        select_group(x, q, SelectionConfig(), judged=judged[:-1])


def test_every_cluster_keeps_its_representative() -> None:
    x, q = _group(2)
    sel = select_group(x, q - 10.0 * (np.arange(len(q)) % 2), SelectionConfig(quality_margin=0.1))
    for c in np.unique(sel.cluster):
        members = np.nonzero(sel.cluster == c)[0]
        assert (sel.protected[members] == "representative").sum() == 1
        assert sel.keep[members].any()
