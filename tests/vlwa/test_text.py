"""Text tokenizer (trained here) and encoder."""

from __future__ import annotations

import torch

from shared.vlwa.config import TextConfig
from shared.vlwa.text import BOS_ID, EOS_ID, PAD_ID, SEED_CORPUS, TextEncoder, TextTokenizer


def test_tokenizer_batches_round_trips_and_saves(tmp_path) -> None:
    tok = TextTokenizer.train(SEED_CORPUS, 400)
    assert tok.vocab_size <= 400
    ids, valid = tok.batch(["Pick up the red cube", "a very long instruction " * 10], 12)
    assert ids.shape == (2, 12) and ids[:, 0].eq(BOS_ID).all()
    assert valid[1].all() and not valid[0].all() and (ids[0][~valid[0]] == PAD_ID).all()
    assert tok.decode(ids[0].tolist()) == "pick up the red cube"  # lowercased
    # Unseen words still encode (byte-level fallback) and decode back.
    assert tok.decode(tok.ids("zebra ünïcode")) == "zebra ünïcode"
    # Known words compress into fewer tokens than characters.
    assert len(tok.ids("pick up the red cube")) < len("pick up the red cube") / 2
    answers, a_valid = tok.answer_batch(["yes", "the blue block"], 6)
    assert answers[0, int(a_valid[0].sum()) - 1] == EOS_ID
    tok.save(tmp_path / "t.json")
    again = TextTokenizer.load(tmp_path / "t.json")
    assert again.ids("open the drawer") == tok.ids("open the drawer")


def test_encoder_ignores_padding() -> None:
    torch.manual_seed(0)
    enc = TextEncoder(TextConfig()).eval()
    ids = torch.tensor([[BOS_ID, 40, 41, PAD_ID, PAD_ID]])
    valid = ids != PAD_ID
    other = ids.clone()
    other[0, 3:] = 77
    with torch.no_grad():
        a, b = enc(ids, valid), enc(other, valid)
    assert a.shape == (1, 5, 128)
    assert torch.allclose(a[:, :3], b[:, :3], atol=1e-6)
