"""FAST action tokenizer (Pertsch et al. 2025): DCT per dimension, scaled rounding, BPE.

encode: normalised chunk (H, D) -> clip to [-clip, clip] -> orthonormal DCT-II along time for every
dimension -> round(scale * coefficient) -> integers flattened frequency-major (all dimensions'
lowest frequency first, so a truncated sequence loses detail, not whole dimensions) -> one character
per integer -> BPE (the `tokenizers` library) -> ids + [EOS].
decode: the exact inverse up to the rounding, so per dimension ||x - decode(encode(x))||_2 <=
0.5 sqrt(H) / scale (the DCT is orthonormal). A sequence that does not describe exactly H x D
integers (unknown id, special token inside, wrong length) raises `FASTDecodeError`; it never
returns a silently wrong chunk.

D is the number of valid dimensions of an embodiment: the policy tokenises only the canonical slots
the embodiment writes and scatters them back (masked slots would be long runs of zeros).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import scipy.fft
from numpy.typing import ArrayLike, NDArray
from tokenizers import Tokenizer, models, trainers

from shared.vlwa.config import FASTConfig
from shared.vlwa.text import BOS, BOS_ID, EOS, EOS_ID, PAD, PAD_ID

_CHAR_BASE = 0x100  # integers map to consecutive code points from here (no whitespace or controls)


class FASTDecodeError(ValueError):
    """A FAST token sequence that does not decode to a whole chunk."""


class FASTTokenizer:
    def __init__(self, config: FASTConfig, tokenizer: Tokenizer) -> None:
        self.config = config
        self._tok = tokenizer
        for name, expected in ((PAD, PAD_ID), (BOS, BOS_ID), (EOS, EOS_ID)):
            if tokenizer.token_to_id(name) != expected:
                raise ValueError(f"FAST tokenizer: special token {name} must have id {expected}")

    @property
    def bound(self) -> int:
        return integer_bound(self.config)

    @property
    def vocab_size(self) -> int:
        return self._tok.get_vocab_size()

    @classmethod
    def train(cls, config: FASTConfig, chunks: Iterable[ArrayLike]) -> FASTTokenizer:
        """Fit the BPE merges on normalised chunks (each (H, D_e); D_e may differ between chunks)."""
        tok = Tokenizer(models.BPE())
        alphabet = [chr(_CHAR_BASE + i) for i in range(2 * integer_bound(config) + 1)]
        trainer = trainers.BpeTrainer(
            vocab_size=config.vocab_size,
            special_tokens=[PAD, BOS, EOS],
            initial_alphabet=alphabet,
            show_progress=False,
        )
        tok.train_from_iterator((_to_string(config, c) for c in chunks), trainer)
        return cls(config, tok)

    def encode(self, chunk: ArrayLike) -> list[int]:
        """(H, D) normalised chunk -> token ids ending with [EOS]."""
        return [*self._tok.encode(_to_string(self.config, chunk), add_special_tokens=False).ids, EOS_ID]

    def decode(self, ids: Sequence[int], n_dims: int) -> NDArray[np.float64]:
        """Token ids (up to and including [EOS], optional leading [BOS]) -> (H, n_dims) chunk."""
        H = self.config.horizon
        seq = [int(i) for i in ids]
        if seq and seq[0] == BOS_ID:
            seq = seq[1:]
        if EOS_ID in seq:
            seq = seq[: seq.index(EOS_ID)]
        text = []
        for pos, i in enumerate(seq):
            piece = self._tok.id_to_token(i)
            if piece is None or i in (PAD_ID, BOS_ID):
                raise FASTDecodeError(f"FAST: token {i} at position {pos} is not an action token")
            text.append(piece)
        values = np.array([ord(c) - _CHAR_BASE - self.bound for c in "".join(text)], dtype=np.int64)
        if len(values) != H * n_dims:
            raise FASTDecodeError(f"FAST: sequence decodes to {len(values)} integers, expected {H} x {n_dims}")
        if (np.abs(values) > self.bound).any():
            raise FASTDecodeError("FAST: sequence holds integers outside the tokenizer's range")
        coeffs = values.reshape(H, n_dims) / self.config.scale
        return scipy.fft.idct(coeffs, type=2, norm="ortho", axis=0)

    def to_json(self) -> str:
        return self._tok.to_str()

    @classmethod
    def from_json(cls, config: FASTConfig, text: str) -> FASTTokenizer:
        return cls(config, Tokenizer.from_str(text))

    def save(self, path: Path) -> None:
        path.write_text(self.to_json())

    @classmethod
    def load(cls, config: FASTConfig, path: Path) -> FASTTokenizer:
        return cls.from_json(config, path.read_text())


def integer_bound(config: FASTConfig) -> int:
    """Largest |integer| a clipped chunk can produce: |c_k| <= sqrt(2H) * clip for the orthonormal DCT."""
    return math.ceil(math.sqrt(2 * config.horizon) * config.clip * config.scale)


def fast_integers(config: FASTConfig, chunk: ArrayLike) -> NDArray[np.int64]:
    """(H, D) normalised chunk -> (H, D) rounded scaled DCT coefficients (frequency along axis 0)."""
    x = np.asarray(chunk, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] != config.horizon:
        raise ValueError(f"FAST: chunk must be ({config.horizon}, D), got {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError("FAST: chunk has non-finite values")
    coeffs = scipy.fft.dct(np.clip(x, -config.clip, config.clip), type=2, norm="ortho", axis=0)
    return np.rint(coeffs * config.scale).astype(np.int64)


def _to_string(config: FASTConfig, chunk: ArrayLike) -> str:
    offset = _CHAR_BASE + integer_bound(config)
    return "".join(chr(offset + int(v)) for v in fast_integers(config, chunk).reshape(-1))
