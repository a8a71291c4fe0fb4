"""SemDeDup (Abbas et al. 2023) and group-relative keep/remove, pure numpy.

Within one compatible group (task, embodiment, control interface) episode embeddings are clustered
with spherical k-means; inside each cluster items are visited best quality first and an item whose
cosine similarity to an already kept item exceeds ``1 - epsilon`` is a near-duplicate of it. Of the
survivors, an item is removed as low quality only relative to its own cluster and group: it must fall
``quality_margin`` group spreads below its cluster's median quality (and the group's), and it must
not be protected as the cluster's representative, a rare scene (a small cluster) or a diverse
strategy (an item far from everything else kept in the group).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from services.central_learner.curation.metrics import robust_zscores

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]


def normalize_rows(x: ArrayLike) -> F64:
    """``(N, D)`` -> unit rows; an all-zero row stays zero (it is similar to nothing)."""
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 2:
        raise ValueError(f"embeddings must be (N, D), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("embeddings contain NaN or inf")
    norms = np.linalg.norm(arr, axis=1, keepdims=True)
    return np.divide(arr, norms, out=np.zeros_like(arr), where=norms > 0)


@dataclass(frozen=True)
class Clustering:
    """Spherical k-means result: ``labels`` (N,) in [0, k) and unit ``centroids`` (k, D)."""

    labels: I64
    centroids: F64


def _kmeans_once(u: F64, k: int, n_iter: int, rng: np.random.Generator) -> tuple[I64, F64, float]:
    n = len(u)
    centroids = np.empty((k, u.shape[1]))
    centroids[0] = u[rng.integers(n)]
    dist = 1.0 - u @ centroids[0]
    for c in range(1, k):
        weights = np.clip(dist, 0.0, None)
        pick = rng.choice(n, p=weights / weights.sum()) if weights.sum() > 0 else rng.integers(n)
        centroids[c] = u[pick]
        dist = np.minimum(dist, 1.0 - u @ centroids[c])
    labels = np.full(n, -1, dtype=np.int64)
    for _ in range(n_iter):
        sims = u @ centroids.T
        new_labels = np.argmax(sims, axis=1).astype(np.int64)
        if np.array_equal(new_labels, labels):
            break
        labels = new_labels
        for c in range(k):
            counts = np.bincount(labels, minlength=k)
            if counts[c] == 0:
                served = sims[np.arange(n), labels]
                served[counts[labels] <= 1] = np.inf  # never empty another cluster to fill this one
                labels[int(np.argmin(served))] = c
            centroids[c] = normalize_rows(u[labels == c].sum(axis=0, keepdims=True))[0]
    cohesion = float(np.sum(u * centroids[labels]))
    return labels, centroids, cohesion


def spherical_kmeans(x: ArrayLike, k: int, n_iter: int = 100, n_init: int = 8, seed: int = 0) -> Clustering:
    """Cluster rows of ``x`` by cosine similarity (k-means++ seeding, Lloyd steps on the sphere).

    ``k`` is capped at the number of distinct rows. Centroids are the normalised member means; an
    emptied cluster is re-seeded with the point worst served by its centroid. Of ``n_init`` seedings
    the one with the highest total member-to-centroid similarity wins (one seeding can put two
    centroids in one blob and never recover).
    """
    u = normalize_rows(x)
    if len(u) == 0:
        raise ValueError("cannot cluster zero embeddings")
    k = max(1, min(k, len(np.unique(u.round(12), axis=0))))
    rng = np.random.default_rng(seed)
    labels, centroids, _ = max((_kmeans_once(u, k, n_iter, rng) for _ in range(n_init)), key=lambda run: run[2])
    return Clustering(labels=labels, centroids=centroids)


@dataclass(frozen=True)
class Dedup:
    """``keep`` (N,) bool; ``duplicate_of`` (N,) index of the kept item a removed one duplicates, else -1;
    ``similarity`` (N,) the cosine similarity to that item (or to the most similar kept item, if kept;
    NaN for the first kept item of a cluster)."""

    keep: NDArray[np.bool_]
    duplicate_of: I64
    similarity: F64


def semdedup(x: ArrayLike, labels: ArrayLike, epsilon: float, priority: ArrayLike) -> Dedup:
    """Within each cluster, greedily keep items in descending ``priority`` (ties: lower index first);
    an item whose cosine similarity to an already kept item of its cluster exceeds ``1 - epsilon``
    is removed as that item's duplicate."""
    if not 0.0 <= epsilon <= 2.0:
        raise ValueError(f"epsilon must be in [0, 2], got {epsilon}")
    u = normalize_rows(x)
    lab = np.asarray(labels, dtype=np.int64)
    prio = np.asarray(priority, dtype=np.float64)
    if lab.shape != (len(u),) or prio.shape != (len(u),):
        raise ValueError(f"labels and priority must be ({len(u)},), got {lab.shape} and {prio.shape}")
    keep = np.zeros(len(u), dtype=bool)
    duplicate_of = np.full(len(u), -1, dtype=np.int64)
    similarity = np.full(len(u), np.nan)
    for c in np.unique(lab):
        members = np.nonzero(lab == c)[0]
        order = members[np.lexsort((members, -prio[members]))]
        kept: list[int] = []
        for i in order:
            if kept:
                sims = u[kept] @ u[i]
                j = int(np.argmax(sims))
                similarity[i] = sims[j]
                if sims[j] > 1.0 - epsilon:
                    duplicate_of[i] = kept[j]
                    continue
            kept.append(int(i))
            keep[i] = True
    return Dedup(keep=keep, duplicate_of=duplicate_of, similarity=similarity)


@dataclass(frozen=True)
class SelectionConfig:
    """Knobs of group-relative curation; every threshold is relative to the group or cluster."""

    epsilon: float = 0.003
    """SemDeDup: items with cosine similarity above 1 - epsilon to a kept item are duplicates. On the
    generated corpora (default video encoder) the same scene re-demonstrated scores >= 0.9976 and
    distinct scenes of one task <= 0.9945 (peg-in-hole scenes are the most alike)."""
    episodes_per_cluster: int = 8
    """k-means uses k = ceil(group size / this)."""
    quality_margin: float = 3.0
    """Remove a survivor whose quality is this many group spreads (1.4826 MAD) below the lower of its
    cluster's median and the group's median."""
    rare_cluster_size: int = 2
    """Clusters with at most this many members are rare scenes: never removed for quality."""
    min_spread: float = 0.1
    """Floor of the group's quality spread (quality units: mean signed z over the metrics), so that a
    group of near-identical scores does not condemn an episode for a hair's difference."""
    diversity_z: float = 2.0
    """A kept item whose nearest kept neighbour is this many robust z below the group's typical
    nearest-neighbour similarity adds a diverse strategy: never removed for quality."""
    seed: int = 0


@dataclass(frozen=True)
class Selection:
    """Per-item outcome of `select_group` (all arrays (N,)).

    ``reason``: "" kept, "near_duplicate" or "low_quality"; ``protected``: "" or "representative",
    "rare_scene", "diverse_strategy" (why a kept item was exempt from quality removal)."""

    cluster: I64
    keep: NDArray[np.bool_]
    reason: NDArray[np.str_]
    protected: NDArray[np.str_]
    duplicate_of: I64
    similarity: F64


def _nearest_kept_similarity(u: F64, keep: NDArray[np.bool_]) -> F64:
    """For each kept item, its highest cosine similarity to another kept item (-1 if it is alone)."""
    idx = np.nonzero(keep)[0]
    out = np.full(len(u), np.nan)
    if len(idx) == 1:
        out[idx] = -1.0
        return out
    sims = u[idx] @ u[idx].T
    np.fill_diagonal(sims, -np.inf)
    out[idx] = sims.max(axis=1)
    return out


def select_group(
    embeddings: ArrayLike, quality: ArrayLike, config: SelectionConfig, judged: ArrayLike | None = None
) -> Selection:
    """SemDeDup plus quality-relative removal over one compatible group.

    ``embeddings`` (N, D) episode embeddings; ``quality`` (N,) scores where higher is better (the
    group's spread is floored at ``min_spread``, otherwise only ranks and robust spreads matter).
    ``judged`` (N,) bool marks the items whose quality may remove them and that set the group's
    quality statistics (default all); the others are only deduplicated.
    """
    u = normalize_rows(embeddings)
    q = np.asarray(quality, dtype=np.float64)
    n = len(u)
    if q.shape != (n,):
        raise ValueError(f"quality must be ({n},), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError("quality scores contain NaN or inf")
    judge = np.ones(n, dtype=bool) if judged is None else np.asarray(judged, dtype=bool)
    if judge.shape != (n,):
        raise ValueError(f"judged must be ({n},), got {judge.shape}")
    k = int(np.ceil(n / config.episodes_per_cluster))
    clusters = spherical_kmeans(u, k, seed=config.seed).labels
    dd = semdedup(u, clusters, config.epsilon, priority=q)
    keep = dd.keep.copy()
    reason = np.where(keep, "", "near_duplicate").astype("<U16")
    protected = np.full(n, "", dtype="<U16")

    qj = q[judge] if judge.any() else q
    group_median = float(np.median(qj))
    spread = max(float(np.median(np.abs(qj - group_median))) * 1.4826, config.min_spread)
    nn_sim = _nearest_kept_similarity(u, keep)
    kept_idx = np.nonzero(keep)[0]
    diverse = np.zeros(n, dtype=bool)
    if len(kept_idx) > 2:
        # Low similarity to the nearest kept neighbour, relative to the group's own typical spacing.
        diverse[kept_idx] = robust_zscores(nn_sim[kept_idx], atol=1e-6) < -config.diversity_z
    for c in np.unique(clusters):
        members = np.nonzero((clusters == c) & keep)[0]
        best = members[np.argmax(q[members])]
        protected[best] = "representative"
        rare = (clusters == c).sum() <= config.rare_cluster_size
        # Below the cluster's own median and the group's: a small cluster's noisy median alone
        # would otherwise condemn ordinary episodes.
        peers = members[judge[members]]
        cluster_median = float(np.median(q[peers])) if len(peers) else group_median
        floor = min(cluster_median, group_median) - config.quality_margin * spread
        for i in members:
            if i == best:
                continue
            if rare:
                protected[i] = "rare_scene"
            elif diverse[i]:
                protected[i] = "diverse_strategy"
            elif judge[i] and q[i] < floor:
                keep[i] = False
                reason[i] = "low_quality"
    return Selection(
        cluster=clusters,
        keep=keep,
        reason=reason,
        protected=protected,
        duplicate_of=dd.duplicate_of,
        similarity=dd.similarity,
    )
