"""The text tokenizer of a new model: every split's instruction fits the text windows, unseen words stay words."""

from __future__ import annotations

import pytest

from services.central_learner.training.policy_data import train_text_tokenizer
from shared.sim import TASKS
from shared.sim.language import instructions
from shared.sim.variation import SPLITS
from shared.vlwa.config import PolicyConfig, WMConfig

FRESH_SEEDS = range(10_000, 10_300)
"""Seeds the tokenizer's corpus never drew (`suite_language` uses 0 .. LANGUAGE_SEEDS - 1)."""


def test_no_split_instruction_is_truncated_by_the_default_windows() -> None:
    policy, wm = PolicyConfig(), WMConfig()
    windows = [policy.vlm.text.max_len, wm.text.max_len]
    # The episodes' own text competes for the same merges; a corpus of only seen episodes is the worst case.
    seen_text = [text for task in TASKS for text in instructions(task, "seen", range(200))]
    tokenizer = train_text_tokenizer(seen_text, windows, policy.vlm.text.vocab_size)
    for task in TASKS:
        for split in SPLITS:
            for text in instructions(task, split, FRESH_SEEDS):
                assert tokenizer.length(text) <= min(windows), (task, split, text)


def test_unseen_attribute_words_encode_as_words() -> None:
    """Unseen colours and sizes cost about as many tokens as seen ones: no byte pieces."""
    tokenizer = train_text_tokenizer([], [PolicyConfig().vlm.text.max_len], PolicyConfig().vlm.text.vocab_size)
    seen = max(map(tokenizer.length, instructions("peg_in_hole", "seen", FRESH_SEEDS)))
    ocag = max(map(tokenizer.length, instructions("peg_in_hole", "ocag", FRESH_SEEDS)))
    assert ocag <= seen + 2  # one size word and a colour: with byte pieces the gap was 19 tokens


def test_a_window_too_short_for_the_suite_is_refused() -> None:
    with pytest.raises(ValueError, match=r"text.max_len 8 truncates .* positions"):
        train_text_tokenizer([], [20, 8], 512)
