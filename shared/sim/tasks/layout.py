"""Initial object positions per split: seen boxes, the spatial relation, and the STG ring around them.

Each task names a seen box per object (inside `variation.SEEN_REGION`) and one relation "a is left
of b" (larger y; the robot faces +x, so left is +y). ``seen`` samples every object in its box, which
keeps the relation by construction. ``stg`` samples every object in its `beyond` region (by default
`variation.WORKSPACE` minus its seen box) and keeps only draws where the relation is reversed and the
objects are at least `min_dist` apart. ``near`` samples every object in the `variation.NEAR_MARGIN`
ring around its seen box and keeps the relation. ``anywhere`` (a corpus's breadth) samples every
object in `variation.WORKSPACE` (one with a task-given `beyond` region, a fixture, in that region or its
seen box), in either relation.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

from shared.sim.variation import NEAR_MARGIN, WORKSPACE, Region, SplitSpec, sample_outside


def sample_layout(
    rng: np.random.Generator,
    split: SplitSpec,
    seen: Mapping[str, Region],
    *,
    left_of: tuple[str, str],
    min_dist: float,
    beyond: Mapping[str, Region] | None = None,
    valid: Callable[[dict[str, tuple[float, float]]], bool] | None = None,
    max_tries: int = 2000,
) -> dict[str, tuple[float, float]]:
    """Object name -> (x, y) for `split`; `valid` rejects draws a task cannot use (e.g. in the way)."""
    a, b = left_of
    for _ in range(max_tries):
        if split.positions == "seen":
            pos = {name: box.sample(rng) for name, box in seen.items()}
        elif split.positions == "near":
            pos = {name: sample_outside(rng, box, box.grown(NEAR_MARGIN, WORKSPACE)) for name, box in seen.items()}
        elif split.positions == "anywhere":  # a task-given beyond region (a fixture's) or its seen box
            pos = {
                name: (box if rng.random() < 0.5 else beyond[name]).sample(rng)
                if beyond and name in beyond
                else WORKSPACE.sample(rng)
                for name, box in seen.items()
            }
        else:
            pos = {
                name: (beyond[name].sample(rng) if beyond and name in beyond else sample_outside(rng, box, WORKSPACE))
                for name, box in seen.items()
            }
        names = list(pos)
        far_enough = all(
            np.hypot(pos[p][0] - pos[q][0], pos[p][1] - pos[q][1]) >= min_dist
            for i, p in enumerate(names)
            for q in names[i + 1 :]
        )
        relation_holds = pos[a][1] > pos[b][1]
        relation_ok = split.positions == "anywhere" or relation_holds == (split.positions != "beyond")
        if far_enough and relation_ok and (valid is None or valid(pos)):
            return pos
    raise RuntimeError(f"no layout for {sorted(seen)} in split {split.name} after {max_tries} draws")
