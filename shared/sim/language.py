"""The suite's language: what its tasks say on every split, read without building a scene.

A policy's text tokenizer stands in for a pretrained VLM's, which knows the word "orange" before any
robot has seen an orange object. So the tokenizer trains on `suite_language` (every task's subtask
labels and its instructions on every split: text only) besides the text of its episodes, and unseen
attributes encode as words rather than falling apart into byte pieces. What the policy has not *seen*
stays unseen: a word's embedding trains only where episodes show it.
"""

from __future__ import annotations

from collections.abc import Iterable

from shared.sim.robots import get_robot
from shared.sim.tasks import TASKS, get_task
from shared.sim.tasks.base import draw_variation
from shared.sim.variation import SPLITS, get_split

LANGUAGE_SEEDS = 64
"""Variation seeds per task and split in `suite_language`: enough to meet every colour, size and shape."""


def instructions(task: str, split: str, seeds: Iterable[int]) -> list[str]:
    """The instruction of `task` on `split` for each variation seed (as the env would say it)."""
    spec = get_task(task)
    impl = spec.factory()
    sides = get_robot(spec.embodiments[0]).sides
    return [impl.instruction(draw_variation(impl, get_split(split), seed, sides)) for seed in seeds]


def suite_language(seeds: int = LANGUAGE_SEEDS) -> tuple[str, ...]:
    """Every task's subtask labels and its distinct instructions over `seeds` seeds of every split."""
    texts: dict[str, None] = {}  # ordered and deduplicated: the tokenizer's training is deterministic
    for name, spec in TASKS.items():
        texts.update(dict.fromkeys(spec.subtasks))
        for split in SPLITS:
            texts.update(dict.fromkeys(instructions(name, split, range(seeds))))
    return tuple(texts)
