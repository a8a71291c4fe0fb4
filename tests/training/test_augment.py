"""Random view shifts: per view, a translated copy of that view only (replicated border), zero shift = identity."""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from services.central_learner.training.augment import random_shift


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 3), st.integers(0, 10_000))
def test_every_view_is_a_shifted_copy_of_itself(shift: int, seed: int) -> None:
    S = 8
    images = torch.from_numpy(np.random.default_rng(seed).integers(0, 256, (2, S, 3 * S, 3), dtype=np.uint8))
    images[:, :, S : 2 * S] = 0  # an absent view stays a zero image
    out = random_shift(images, shift, np.random.default_rng(seed))
    assert out.shape == images.shape and out.dtype == torch.uint8
    assert (out[:, :, S : 2 * S] == 0).all()
    for b in range(2):
        for v in (0, 2):
            src = images[b, :, v * S : (v + 1) * S]
            dst = out[b, :, v * S : (v + 1) * S]
            padded = torch.nn.functional.pad(src.permute(2, 0, 1)[None].float(), (shift,) * 4, mode="replicate")[0]
            crops = [
                padded[:, y : y + S, x : x + S].permute(1, 2, 0).to(torch.uint8)
                for y in range(2 * shift + 1)
                for x in range(2 * shift + 1)
            ]
            assert any(torch.equal(dst, c) for c in crops)
    if shift == 0:
        assert torch.equal(out, images)
