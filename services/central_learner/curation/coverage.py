"""Coverage of a corpus in an embedding space (paper, Data: representation-guided data acquisition).

Every episode is a point (its embedding) and a set of factor values read from its metadata (task,
embodiment, where its object starts, the object's colour, shape and size, the lighting, the table).
`knn_density` says how crowded each point's neighbourhood is, relative to the corpus's typical point
(1: typical, below: sparse). `find_gaps` turns that into the factor values a corpus lacks: values no
episode shows (the suite's vocabulary names them), then values whose episodes sit in sparse regions or
are too few, sparsest first. Pure functions; scikit-learn does the neighbour search.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from shared.sim import TASKS
from shared.sim.variation import (
    NEAR_MARGIN,
    SEEN_COLOURS,
    SEEN_REGION,
    UNSEEN_COLOURS,
    Region,
)

FACTORS = ("task", "embodiment", "region", "colour", "shape", "size", "lighting", "table")
"""What an episode's metadata says about it, in the order a report lists them."""

_SEEN_LIGHT = (0.65, 0.75)
_NEAR = Region(
    x=(SEEN_REGION.x[0] - NEAR_MARGIN, SEEN_REGION.x[1] + NEAR_MARGIN),
    y=(SEEN_REGION.y[0] - NEAR_MARGIN, SEEN_REGION.y[1] + NEAR_MARGIN),
)


def vocabulary() -> dict[str, tuple[str, ...]]:
    """Every value each factor can take in the suite (a value no episode shows is a gap)."""
    return {
        "task": tuple(TASKS),
        "embodiment": tuple(sorted({e for spec in TASKS.values() for e in spec.embodiments})),
        "region": ("seen", "near", "beyond"),
        "colour": (*SEEN_COLOURS, *UNSEEN_COLOURS),
        "shape": ("box", "cylinder"),
        "size": ("medium", "small", "large", "thin", "thick"),
        "lighting": ("seen", "dim", "bright"),
        "table": ("seen", "flat", "checker", "gradient"),
    }


def factor_values(embodiment: str, task: str, variation: Mapping[str, Any]) -> dict[str, str]:
    """The factors of one episode from its `Variation.as_dict()`: the object ones are the manipulated
    object's (the task's first movable object; recordings may store the objects in another order)."""
    movable = TASKS[task].factory().objects[0] if task in TASKS else None
    objects, placements = variation.get("objects", {}), variation.get("placements", {})
    look = variation.get("look", {})
    out = {"task": task, "embodiment": embodiment}
    if movable in placements:
        x, y = placements[movable][:2]
        out["region"] = "seen" if SEEN_REGION.contains(x, y) else "near" if _NEAR.contains(x, y) else "beyond"
    if movable in objects:
        obj = objects[movable]
        out |= {"colour": obj["colour"], "shape": obj["shape"], "size": obj["size"]}
    if look:
        level = max(look["light_diffuse"])
        lo, hi = _SEEN_LIGHT
        out["lighting"] = "seen" if lo - 1e-6 <= level <= hi + 1e-6 else "dim" if level < lo else "bright"
        # A seen table is flat in one colour; an unseen flat one blends a second colour in (sample_look).
        seen_table = look["table_texture"] == "flat" and look["table_rgb"] == look["table_rgb2"]
        out["table"] = "seen" if seen_table else look["table_texture"]
    return out


def knn_density(x: NDArray[np.floating], k: int = 5) -> NDArray[np.float64]:
    """(N,) each point's density relative to the median point: median kNN distance / its mean kNN distance."""
    from sklearn.neighbors import NearestNeighbors

    n = len(x)
    if n < 2:
        return np.ones(n)
    k = min(k, n - 1)
    dist, _ = NearestNeighbors(n_neighbors=k + 1).fit(x).kneighbors(x)
    spread = dist[:, 1:].mean(axis=1)  # the first neighbour is the point itself
    spread = np.maximum(spread, 1e-12)
    return np.median(spread) / spread


def coverage(train: NDArray[np.floating], probe: NDArray[np.floating], radius: float) -> float:
    """Fraction of `probe` rows whose nearest `train` row lies within `radius` (0 without train rows)."""
    from sklearn.neighbors import NearestNeighbors

    if len(train) == 0 or len(probe) == 0:
        return 0.0
    dist, _ = NearestNeighbors(n_neighbors=1).fit(train).kneighbors(probe)
    return float(np.mean(dist[:, 0] <= radius))


def nn_radius(corpus: NDArray[np.floating], probe: NDArray[np.floating]) -> float:
    """The median distance from a `probe` row to its nearest `corpus` row."""
    from sklearn.neighbors import NearestNeighbors

    dist, _ = NearestNeighbors(n_neighbors=1).fit(corpus).kneighbors(probe)
    return float(np.median(dist[:, 0]))


def tsne_map(x: NDArray[np.floating]) -> NDArray[np.float64]:
    """(N, 2) t-SNE map of `x`, seeded; the perplexity shrinks for small sets (it must stay below N)."""
    from sklearn.manifold import TSNE

    perplexity = max(2.0, min(30.0, (len(x) - 1) / 3))
    return TSNE(n_components=2, perplexity=perplexity, init="pca", random_state=0).fit_transform(x)


@dataclass(frozen=True)
class Gap:
    """A factor value the corpus lacks: absent, too few episodes, or only in sparse regions."""

    factor: str
    value: str
    episodes: int
    density: float
    """median relative density of its episodes (0 when it has none)"""
    reason: str
    success: float | None = None
    """downstream success rate of trials with this value, where evaluations were joined"""

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def factor_table(
    density: NDArray[np.floating], factors: Sequence[Mapping[str, str]], vocab: Mapping[str, Sequence[str]]
) -> list[dict[str, object]]:
    """One row per (factor, value) of `vocab` and of the data: episodes, share and median relative density."""
    rows = []
    for factor in FACTORS:
        seen_values = {f[factor] for f in factors if factor in f}
        for value in [*vocab.get(factor, ()), *sorted(seen_values - set(vocab.get(factor, ())))]:
            mine = np.array([f.get(factor) == value for f in factors], bool)
            rows.append({
                "factor": factor,
                "value": value,
                "episodes": int(mine.sum()),
                "share": float(mine.mean()) if len(mine) else 0.0,
                "density": float(np.median(density[mine])) if mine.any() else 0.0,
            })  # fmt: skip
    return rows


def find_gaps(
    density: NDArray[np.floating],
    factors: Sequence[Mapping[str, str]],
    vocab: Mapping[str, Sequence[str]],
    *,
    sparse: float = 0.7,
    min_share: float = 0.25,
    success: Mapping[tuple[str, str], float] | None = None,
) -> list[Gap]:
    """Absent values first, then values whose episodes' median density is below `sparse`, or that hold less
    than `min_share` of an even split of their factor's episodes; each group sparsest first."""
    gaps = []
    table = factor_table(density, factors, vocab)
    for row in table:
        factor, value, n = str(row["factor"]), str(row["value"]), int(row["episodes"])  # type: ignore[call-overload]
        values = sum(1 for r in table if r["factor"] == factor)
        total = sum(int(r["episodes"]) for r in table if r["factor"] == factor)  # type: ignore[call-overload]
        few = total > 0 and n < min_share * total / values
        dens = float(row["density"])  # type: ignore[arg-type]
        reason = "absent" if n == 0 else "sparse" if dens < sparse else "few" if few else ""
        if reason:
            rate = (success or {}).get((factor, value))
            gaps.append(Gap(factor, value, n, dens, reason, rate))
    order = {"absent": 0, "sparse": 1, "few": 2}
    return sorted(gaps, key=lambda g: (order[g.reason], g.density, g.episodes))
