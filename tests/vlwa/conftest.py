"""Shared fixtures for the VLWA tests: small random observations and a seeded policy."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from shared.core.embodiments import get_embodiment
from shared.vlwa import VLWAPolicy
from shared.vlwa.observation import Observation
from shared.vlwa.text import TextTokenizer

S = 64


def _random_views(rng: np.random.Generator, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    return {n: rng.integers(0, 256, (S, S, 3), dtype=np.uint8) for n in names}


def _random_state(rng: np.random.Generator, embodiment: str) -> np.ndarray:
    emb = get_embodiment(embodiment)
    state = rng.normal(scale=0.3, size=emb.native_dim)
    for field in emb.fields:
        sl = emb.native_slices[field.slot]
        if field.kind == "gripper":
            state[sl] = rng.uniform(0, 1, size=sl.stop - sl.start)
    return state


def _random_observation(
    rng: np.random.Generator,
    tokenizer: TextTokenizer,
    batch: int,
    present: tuple[bool, bool, bool] = (True, True, True),
) -> Observation:
    images = torch.from_numpy(rng.integers(0, 256, (batch, S, 3 * S, 3), dtype=np.uint8))
    pres = torch.tensor([present] * batch)
    ids, valid = tokenizer.batch(["pick up the red cube"] * (batch - 1) + ["open the drawer"], 20)
    return Observation(images, pres, ids, valid)


@pytest.fixture(scope="session")
def policy() -> VLWAPolicy:
    return VLWAPolicy.random_init(seed=0)


@pytest.fixture(scope="session")
def tokenizer(policy: VLWAPolicy) -> TextTokenizer:
    return policy.text_tokenizer


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


@pytest.fixture
def random_views():
    """(rng, view names) -> {view: random 64x64 image}."""
    return _random_views


@pytest.fixture
def random_state():
    """(rng, embodiment) -> a plausible native state."""
    return _random_state


@pytest.fixture
def random_observation():
    """(rng, tokenizer, batch, present) -> an `Observation` batch."""
    return _random_observation
