"""Text: a byte-level BPE tokenizer trained here on our own instructions and questions, and a small encoder.

The tokenizer is built with the `tokenizers` library and trained on the project's corpus (task
instructions, VQA questions and answers); nothing is downloaded. Byte-level pre-tokenisation means
any string encodes (unseen words fall back to byte tokens), so a tokenizer trained on a small corpus
is still total. It is saved as JSON next to every checkpoint. One tokenizer serves the LAC-WM and
the VLM.

Sequences start with [BOS] (so a text never has zero valid tokens, which keeps every attention row
non-empty) and are padded with [PAD]; answers for the VQA decoder end with [EOS].
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

import torch
from tokenizers import Tokenizer, decoders, models, normalizers, pre_tokenizers, trainers
from torch import Tensor, nn

from shared.vlwa.config import TextConfig
from shared.vlwa.layers import Block, key_mask, sincos_1d

PAD, BOS, EOS = "[PAD]", "[BOS]", "[EOS]"
PAD_ID, BOS_ID, EOS_ID = 0, 1, 2

# Only for `VLWAPolicy.random_init` (an untrained model still needs a tokenizer); trainers train the
# tokenizer on the real corpus from the recordings.
SEED_CORPUS: tuple[str, ...] = (
    "pick up the red cube and place it in the bin",
    "put the blue block on the green mat",
    "insert the peg into the slot",
    "open the drawer, put the object inside and close the drawer",
    "which object is left of the bowl?",
    "what colour is the cube?",
    "is the gripper holding the object?",
    "what is the next subtask?",
)


class TextTokenizer:
    """Byte-level BPE over lowercased text with [PAD]=0, [BOS]=1, [EOS]=2."""

    def __init__(self, tokenizer: Tokenizer) -> None:
        for name, expected in ((PAD, PAD_ID), (BOS, BOS_ID), (EOS, EOS_ID)):
            if tokenizer.token_to_id(name) != expected:
                raise ValueError(f"text tokenizer: special token {name} must have id {expected}")
        self._tok = tokenizer

    @classmethod
    def train(cls, corpus: Iterable[str], vocab_size: int) -> TextTokenizer:
        tok = Tokenizer(models.BPE())
        tok.normalizer = normalizers.Sequence([normalizers.NFKC(), normalizers.Lowercase()])
        tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
        tok.decoder = decoders.ByteLevel()
        trainer = trainers.BpeTrainer(
            vocab_size=vocab_size,
            special_tokens=[PAD, BOS, EOS],
            initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
            show_progress=False,
        )
        tok.train_from_iterator(corpus, trainer)
        return cls(tok)

    @property
    def vocab_size(self) -> int:
        return self._tok.get_vocab_size()

    def ids(self, text: str) -> list[int]:
        return self._tok.encode(text, add_special_tokens=False).ids

    def length(self, text: str) -> int:
        """Positions `text` takes in a `batch` window: [BOS] and its tokens."""
        return 1 + len(self.ids(text))

    def decode(self, ids: Sequence[int]) -> str:
        """Token ids -> text, stopping at [EOS] and skipping [PAD]/[BOS]."""
        out: list[int] = []
        for i in ids:
            if i == EOS_ID:
                break
            if i not in (PAD_ID, BOS_ID):
                out.append(int(i))
        return self._tok.decode(out)

    def batch(self, texts: Sequence[str], max_len: int) -> tuple[Tensor, Tensor]:
        """Texts -> ids (B, max_len) int64 ([BOS] + text, truncated, padded) and validity (B, max_len) bool."""
        ids = torch.full((len(texts), max_len), PAD_ID, dtype=torch.long)
        for row, text in enumerate(texts):
            seq = [BOS_ID, *self.ids(text)][:max_len]
            ids[row, : len(seq)] = torch.tensor(seq)
        return ids, ids != PAD_ID

    def answer_batch(self, answers: Sequence[str], max_len: int) -> tuple[Tensor, Tensor]:
        """Answers -> decoder targets (B, max_len) = text + [EOS] (truncated, [PAD] after) and validity."""
        ids = torch.full((len(answers), max_len), PAD_ID, dtype=torch.long)
        for row, text in enumerate(answers):
            seq = [*self.ids(text), EOS_ID][:max_len]
            ids[row, : len(seq)] = torch.tensor(seq)
        return ids, ids != PAD_ID

    def to_json(self) -> str:
        return self._tok.to_str()

    @classmethod
    def from_json(cls, text: str) -> TextTokenizer:
        return cls(Tokenizer.from_str(text))

    def save(self, path: Path) -> None:
        path.write_text(self.to_json())

    @classmethod
    def load(cls, path: Path) -> TextTokenizer:
        return cls.from_json(path.read_text())


class TextEncoder(nn.Module):
    """ids (B, L) + validity -> contextual token features (B, L, dim) (bidirectional over valid tokens)."""

    def __init__(self, config: TextConfig) -> None:
        super().__init__()
        self.config = config
        self.embed = nn.Embedding(config.vocab_size, config.dim)
        self.pos = nn.Parameter(sincos_1d(config.max_len, config.dim))
        self.blocks = nn.ModuleList(Block(config.dim, config.heads) for _ in range(config.layers))

    def forward(self, ids: Tensor, valid: Tensor) -> Tensor:
        if ids.shape[1] > self.config.max_len:
            raise ValueError(f"text: {ids.shape[1]} tokens > max_len {self.config.max_len}")
        x = self.embed(ids) + self.pos[: ids.shape[1]]
        mask = key_mask(valid)
        for block in self.blocks:
            x = block(x, mask)
        return x
