"""FAST tokenizer: round trip within the quantisation error, and loud failures on invalid sequences."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from shared.vlwa.config import FASTConfig
from shared.vlwa.fast import FASTDecodeError, FASTTokenizer
from shared.vlwa.text import BOS_ID, EOS_ID, PAD_ID

CFG = FASTConfig()
H = CFG.horizon


def _smooth_chunks(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    t = np.linspace(0, 1, H)[:, None]
    out = []
    for _ in range(n):
        d = int(rng.choice([14, 28, 42]))
        a, b, c = rng.normal(scale=0.5, size=(3, 1, d))
        out.append(np.clip(a + b * t + 0.2 * c * np.sin(6 * t), -1, 1))
    return out


@pytest.fixture(scope="module")
def fast() -> FASTTokenizer:
    return FASTTokenizer.train(CFG, _smooth_chunks(np.random.default_rng(0), 500))


def test_round_trip_on_smooth_chunks_compresses(fast: FASTTokenizer) -> None:
    for chunk in _smooth_chunks(np.random.default_rng(1), 20):
        ids = fast.encode(chunk)
        assert ids[-1] == EOS_ID
        assert len(ids) < chunk.size / 2  # BPE over the sparse DCT integers compresses
        back = fast.decode(ids, chunk.shape[1])
        bound = 0.5 * math.sqrt(H) / CFG.scale
        assert (np.linalg.norm(back - chunk, axis=0) <= bound + 1e-9).all()


@settings(max_examples=40, deadline=None)
@given(chunk=arrays(np.float64, (H, 7), elements=st.floats(-CFG.clip, CFG.clip)))
def test_round_trip_within_quantisation_error_for_any_chunk(fast: FASTTokenizer, chunk: np.ndarray) -> None:
    back = fast.decode(fast.encode(chunk), 7)
    # The DCT is orthonormal, so per dimension the L2 error is that of the rounded coefficients.
    assert (np.linalg.norm(back - chunk, axis=0) <= 0.5 * math.sqrt(H) / CFG.scale + 1e-9).all()


def test_invalid_sequences_raise(fast: FASTTokenizer) -> None:
    chunk = _smooth_chunks(np.random.default_rng(2), 1)[0]
    ids = fast.encode(chunk)
    d = chunk.shape[1]
    assert np.allclose(fast.decode([BOS_ID, *ids], d), fast.decode(ids, d))  # a leading [BOS] is fine
    with pytest.raises(FASTDecodeError, match="expected"):
        fast.decode([*ids[:-3], EOS_ID], d)  # truncated
    with pytest.raises(FASTDecodeError, match="expected"):
        fast.decode(ids, d + 1)  # wrong dimension count
    with pytest.raises(FASTDecodeError, match="not an action token"):
        fast.decode([ids[0], PAD_ID, *ids[1:]], d)
    with pytest.raises(FASTDecodeError, match="not an action token"):
        fast.decode([10**6], d)
    with pytest.raises(FASTDecodeError):
        fast.decode([], d)


def test_json_round_trip(fast: FASTTokenizer, tmp_path) -> None:
    fast.save(tmp_path / "fast.json")
    again = FASTTokenizer.load(CFG, tmp_path / "fast.json")
    chunk = _smooth_chunks(np.random.default_rng(3), 1)[0]
    assert again.encode(chunk) == fast.encode(chunk)
    assert again.vocab_size == fast.vocab_size <= CFG.vocab_size


def test_rejects_bad_chunks(fast: FASTTokenizer) -> None:
    with pytest.raises(ValueError, match="chunk must be"):
        fast.encode(np.zeros((H + 1, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        fast.encode(np.full((H, 3), np.nan))
