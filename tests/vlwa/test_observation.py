"""Observation input: composite + presence mask; an absent view's pixels cannot change any output."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from shared.core.views import composite
from shared.vlwa import TrainSample
from shared.vlwa.config import VisionConfig, VLMConfig
from shared.vlwa.observation import SpatialSoftmax, VisionEncoder, present_views, split_views, stack_observations
from shared.vlwa.vlm import VLM


def test_split_views_matches_the_composite_layout() -> None:
    img = torch.zeros(1, 64, 192, 3, dtype=torch.uint8)
    img[:, :, 64:128] = 255  # the left view
    views = split_views(img)
    assert views.shape == (1, 3, 3, 64, 64)
    assert views[0, 1].eq(1.0).all() and views[0, 0].eq(-1.0).all() and views[0, 2].eq(-1.0).all()


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 4), st.integers(1, 3), st.integers(0, 2**31 - 1))
def test_present_views_are_the_present_views_of_the_composite_in_channels_last(
    batch: int, size_exp: int, seed: int
) -> None:
    S = 4 * size_exp
    g = torch.Generator().manual_seed(seed)
    images = torch.randint(0, 256, (batch, S, 3 * S, 3), dtype=torch.uint8, generator=g)
    present = torch.rand(batch, 3, generator=g) < 0.6
    x = present_views(images, present)
    # Reference: each present view sliced out of the composite by hand, channels first.
    expected = [
        images[b, :, v * S : (v + 1) * S].permute(2, 0, 1).float() / 127.5 - 1.0
        for b in range(batch)
        for v in range(3)
        if present[b, v]
    ]
    assert x.shape == (len(expected), 3, S, S)
    assert all(torch.equal(x[i], e) for i, e in enumerate(expected))
    if len(x):
        assert x.is_contiguous(memory_format=torch.channels_last)


def test_vision_tokens_and_validity() -> None:
    torch.manual_seed(0)
    enc = VisionEncoder(VisionConfig())
    images = torch.randint(0, 256, (2, 64, 192, 3), dtype=torch.uint8)
    present = torch.tensor([[True, False, True], [True, True, True]])
    tokens, valid = enc(images, present)
    assert tokens.shape == (2, 48, 128) and valid.shape == (2, 48)
    assert valid[0].tolist() == [True] * 16 + [False] * 16 + [True] * 16 and valid[1].all()
    assert tokens[0, 16:32].eq(0).all()


def test_keypoints_add_one_token_per_present_view() -> None:
    torch.manual_seed(0)
    enc = VisionEncoder(VisionConfig(keypoints=8))
    images = torch.randint(0, 256, (2, 64, 192, 3), dtype=torch.uint8)
    present = torch.tensor([[True, False, True], [True, True, True]])
    tokens, valid = enc(images, present)
    assert tokens.shape == (2, 51, 128)
    assert valid[0].tolist() == [True] * 17 + [False] * 17 + [True] * 17 and valid[1].all()
    assert tokens[0, 17:34].eq(0).all() and tokens[0, 16].ne(0).any()


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 7), st.integers(0, 7))
def test_spatial_softmax_finds_the_peak_of_a_sharp_map(row: int, col: int) -> None:
    soft = SpatialSoftmax(channels=1, keypoints=1, size=8)
    with torch.no_grad():
        soft.conv.weight.fill_(1.0)
        soft.conv.bias.zero_()
        soft.log_temperature.fill_(-3.0)  # temperature 0.05: the softmax is all but an argmax
    maps = torch.zeros(1, 1, 8, 8)
    maps[0, 0, row, col] = 1.0
    x, y = soft(maps)[0].tolist()
    grid = torch.linspace(-1, 1, 8)
    assert x == pytest.approx(float(grid[col]), abs=1e-3) and y == pytest.approx(float(grid[row]), abs=1e-3)


def test_masked_view_pixels_cannot_change_the_vlm_output(tokenizer, random_observation, rng) -> None:
    torch.manual_seed(0)
    vlm = VLM(VLMConfig()).eval()
    obs = random_observation(rng, tokenizer, 2, present=(True, False, True))
    other = dataclasses.replace(obs, images=obs.images.clone())
    other.images[:, :, 64:128] = torch.randint(0, 256, (2, 64, 64, 3), dtype=torch.uint8)
    with torch.no_grad():
        U, valid = vlm(obs)
        U2, valid2 = vlm(other)
        # The same pixels with the view present do change the output.
        shown = dataclasses.replace(other, present=torch.ones(2, 3, dtype=torch.bool))
        U3, _ = vlm(shown)
    assert torch.equal(U, U2) and torch.equal(valid, valid2)
    assert U3.shape[1] > U.shape[1]


def test_masked_view_pixels_cannot_change_the_chunk(policy, random_views, random_state, rng) -> None:
    views = random_views(rng, ("head", "right"))
    state = random_state(rng, "arm7")
    a = policy.act(views, "pick up the red cube", state, "arm7", generator=torch.Generator().manual_seed(0))
    # arm7 has no left view; a dict with left=None is the same request as one without it.
    b = policy.act(
        {**views, "left": None}, "pick up the red cube", state, "arm7", generator=torch.Generator().manual_seed(0)
    )
    assert np.array_equal(a.native, b.native)


def test_masked_view_pixels_cannot_change_the_training_loss(policy, random_views, random_state, rng) -> None:
    views = random_views(rng, ("head", "right"))
    clean = composite(views, 64)
    dirty = clean.copy()
    dirty[:, 64:128] = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    present = np.array([True, False, True])
    action = np.zeros((16, 130), np.float32)
    mask = np.zeros((16, 130), np.float32)
    mask[:, 54:68] = 1.0
    state = random_state(rng, "arm7")

    def loss(img: np.ndarray) -> float:
        sample = TrainSample(img, present, "pick up the red cube", "arm7", state, action, mask, None)
        return policy.loss(policy.prepare([sample]), generator=torch.Generator().manual_seed(0))[1]["total"]

    assert loss(clean) == loss(dirty)


def test_stack_observations_checks_shapes() -> None:
    with pytest.raises(ValueError, match="uint8"):
        stack_observations([np.zeros((64, 128, 3), np.uint8)], [np.ones(3, bool)], 64)
    with pytest.raises(ValueError, match="presence"):
        stack_observations([np.zeros((64, 192, 3), np.uint8)], [np.ones(2, bool)], 64)
