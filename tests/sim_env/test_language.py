"""The suite's language: read without a scene, exactly what the env says, deterministic."""

from __future__ import annotations

import pytest

from shared.sim import TASKS, make_env
from shared.sim.language import LANGUAGE_SEEDS, instructions, suite_language
from shared.sim.variation import SPLITS


@pytest.mark.parametrize("split", ["seen", "ocag"])
def test_instructions_are_the_envs_own(split: str) -> None:
    for task, spec in TASKS.items():
        env = make_env(spec.embodiments[0], task, split=split, image_size=16)
        try:
            for seed in (3, 41):
                obs, _ = env.reset(options={"variation_seed": seed})
                assert obs["instruction"] == instructions(task, split, [seed])[0]
        finally:
            env.close()


def test_suite_language_is_deterministic_and_covers_every_split() -> None:
    language = suite_language()
    assert language == suite_language()
    for task in TASKS:
        for split in SPLITS:
            assert set(instructions(task, split, range(LANGUAGE_SEEDS))) <= set(language)
