"""Targeted acquisition: a coverage gap list turned into generation requests for the sim's sources.

Each gap (a factor value the corpus lacks, `coverage.find_gaps`) becomes episodes whose scene shows the
value. Visual-semantic factors (colour, shape, size, lighting, table) go to the human source, the broad
and cheap one; execution factors (start region, task, embodiment) go to a robot, which must learn to act
there. The scenes are chosen, not hoped for: a variation is a pure function of (task, split, seed), so
`matching_seeds` reads candidate scenes without building them and keeps the seeds that show the value.
Every request carries its provenance (which gap, which round), which the recordings and the curation
manifest keep. `random_requests` is the control: the same sources and episode count, scenes drawn at
random from the same splits.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from services.central_learner.curation.coverage import FACTORS, Gap, factor_values
from shared.sim import TASKS
from shared.sim.robots import get_robot
from shared.sim.tasks.base import draw_variation
from shared.sim.variation import get_split

VISUAL = ("colour", "shape", "size", "lighting", "table")
"""Factors a human clip can teach (what the scene looks like)."""
ROBOT = "arm7"
SEARCH_SPLITS = ("broad", "near", "stg", "ocag", "big", "seen")
"""Splits searched for a scene showing a value, in order (a corpus split first, then evaluation splits)."""
SEED_BASE = 50_000_000
"""First variation seed searched: far from the evaluation's (10,000,000 + i) and training's (hashed) seeds."""


@dataclass(frozen=True)
class Request:
    """Episodes to generate: `source` performing `task` on `split`, one per variation seed."""

    source: str
    task: str
    split: str
    variation_seeds: tuple[int, ...]
    provenance: dict[str, Any] = field(default_factory=dict)

    @property
    def episodes(self) -> int:
        return len(self.variation_seeds)


def source_for(gap: Gap) -> str:
    if gap.factor == "embodiment":
        return gap.value
    if gap.factor == "task" and gap.value in TASKS:  # a robot that performs it, the target robot first
        robots = [e for e in TASKS[gap.value].embodiments if e != "human"]
        return ROBOT if ROBOT in robots or not robots else robots[0]
    return "human" if gap.factor in VISUAL else ROBOT


def tasks_for(gap: Gap, source: str) -> list[str]:
    tasks = [t for t, spec in TASKS.items() if source in spec.embodiments]
    return [gap.value] if gap.factor == "task" and gap.value in tasks else tasks


def matching_seeds(
    source: str, task: str, factor: str, value: str, count: int, *, start: int = SEED_BASE, tries: int = 400
) -> tuple[str, tuple[int, ...]] | None:
    """(split, `count` variation seeds) whose scenes show `factor` = `value`, or None if no split does."""
    impl = TASKS[task].factory()
    sides = get_robot(source).sides
    for split in SEARCH_SPLITS:
        spec = get_split(split)
        seeds: list[int] = []
        for seed in range(start, start + tries * max(1, count)):
            if seed - start == tries and not seeds:
                break  # no scene of this split in `tries` shows the value: try the next split
            if factor_values(source, task, draw_variation(impl, spec, seed, sides).as_dict()).get(factor) == value:
                seeds.append(seed)
                if len(seeds) == count:
                    return split, tuple(seeds)
    return None


def targeted_requests(gaps: Sequence[Gap], episodes: int, *, round_id: int = 0, top: int = 4) -> list[Request]:
    """`episodes` episodes over the first `top` gaps a source can fill (evenly, the first gaps get the rest),
    each spread over the tasks that can show its value."""
    sources = {e for spec in TASKS.values() for e in spec.embodiments}
    chosen = [g for g in gaps if g.factor in FACTORS and source_for(g) in sources][:top]
    if not chosen or episodes < 1:
        return []
    shares = [episodes // len(chosen) + (i < episodes % len(chosen)) for i in range(len(chosen))]
    out = []
    for gap, n in zip(chosen, shares, strict=True):
        source = source_for(gap)
        tasks = tasks_for(gap, source)
        for k, task in enumerate(tasks):
            count = n // len(tasks) + (k < n % len(tasks))
            if count == 0:
                continue
            found = matching_seeds(source, task, gap.factor, gap.value, count, start=SEED_BASE + 10_000 * round_id)
            if found is None:
                continue  # this task cannot show the value (e.g. a drawer has no cylinder)
            split, seeds = found
            tag = {"gap": f"{gap.factor}={gap.value}", "reason": gap.reason, "round": round_id, "plan": "targeted"}
            out.append(Request(source, task, split, seeds, tag))
    return out


def random_requests(like: Sequence[Request], *, round_id: int = 0, seed: int = 0) -> list[Request]:
    """The control for `like`: per request, as many episodes of the same source on a task and split drawn at
    random (of those the targeted plan used), scenes at random seeds."""
    rng = np.random.default_rng(seed)
    splits = sorted({r.split for r in like})
    out = []
    for r in like:
        tasks = [t for t, spec in TASKS.items() if r.source in spec.embodiments]
        task, split = tasks[int(rng.integers(len(tasks)))], splits[int(rng.integers(len(splits)))]
        seeds = tuple(int(s) for s in rng.integers(SEED_BASE, 2 * SEED_BASE, size=r.episodes))
        out.append(Request(r.source, task, split, seeds, {"round": round_id, "plan": "random"}))
    return out
