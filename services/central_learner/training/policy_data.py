"""From selected episodes to a model-ready `PolicyBatch` for stages 2-3 (and the outer loop's fine-tuning).

`collect` reads each episode once (images, no depth) and keeps only its samples; `fit_tokenizers_and_stats`
builds what a fresh policy needs from the data: the text tokenizer (instructions, subtask labels, VQA
questions and answers of every task), the quantile normaliser per embodiment, and the FAST tokenizer
fitted on normalised chunks. `to_batch` normalises (`VLWAPolicy.prepare`, in pieces, with a progress
bar) and precomputes the frozen LAC-WM features once.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from tqdm import tqdm

from services.central_learner.training.episodes import EpisodeRef, load
from services.central_learner.training.samples import episode_samples
from services.central_learner.training.vqa import corpus_for
from shared.core.embodiments import get_embodiment
from shared.sim.language import suite_language
from shared.vlwa import PolicyBatch, PolicyConfig, TrainSample, VLWAPolicy
from shared.vlwa.action_space import ActionSpace
from shared.vlwa.fast import FASTTokenizer
from shared.vlwa.normalization import Normalizer, QuantileStats
from shared.vlwa.text import SEED_CORPUS, TextTokenizer
from shared.vlwa.wm import LACWM

STATS_SAMPLES = 4000
"""Chunks per embodiment used for the quantile statistics and the FAST merges (plenty for 1st/99th
percentiles; all of them would only cost memory)."""


@dataclass
class Collected:
    chunks: list[TrainSample]
    vqa: list[TrainSample]
    corpus: list[str]
    episodes: Counter = field(default_factory=Counter)
    """(source, task) -> episodes read"""

    @property
    def samples(self) -> list[TrainSample]:
        return [*self.chunks, *self.vqa]

    def summary(self) -> dict[str, object]:
        return {
            "episodes": sum(self.episodes.values()),
            "episodes_per_group": {f"{s}/{t}": n for (s, t), n in sorted(self.episodes.items())},
            "chunk_samples": len(self.chunks),
            "vqa_samples": len(self.vqa),
        }


def collect(
    refs: Sequence[EpisodeRef],
    space: ActionSpace,
    *,
    horizon: int,
    image_size: int,
    stride: int,
    vqa_per_episode: int,
    seed: int,
    progress: bool = True,
) -> Collected:
    rng = np.random.default_rng(seed)
    out = Collected([], [], [])
    for ref in tqdm(refs, desc="reading episodes", disable=not progress, dynamic_ncols=True):
        ep = load(ref)
        chunks, vqa = episode_samples(
            space,
            ep,
            ref.usable(),
            horizon=horizon,
            image_size=image_size,
            stride=stride,
            vqa_per_episode=vqa_per_episode,
            rng=rng,
        )
        out.chunks += chunks
        out.vqa += vqa
        out.corpus += corpus_for(ep)
        out.episodes[(ref.source, ref.task)] += 1
    return out


def train_text_tokenizer(episode_texts: Iterable[str], windows: Iterable[int], vocab_size: int) -> TextTokenizer:
    """The tokenizer of a new LAC-WM or policy: trained on its episodes' text (instructions, subtask labels,
    VQA questions and answers of every source), the suite's language and the seed corpus. Raises when an
    instruction of any split would not fit one of the text `windows` (positions) it will be read in."""
    language = suite_language()
    tokenizer = TextTokenizer.train([*episode_texts, *language, *SEED_CORPUS], vocab_size)
    window = min(windows)
    longest = max(language, key=tokenizer.length)
    if tokenizer.length(longest) > window:
        raise ValueError(
            f"text.max_len {window} truncates the suite's instructions: {longest!r} takes "
            f"{tokenizer.length(longest)} positions ([BOS] included); raise model.*.text.max_len"
        )
    return tokenizer


def fit_normalizer(space: ActionSpace, chunks: Sequence[TrainSample], seed: int) -> Normalizer:
    """Quantile statistics of states and chunks per embodiment (up to STATS_SAMPLES chunks each)."""
    rng = np.random.default_rng(seed)
    by_emb: dict[str, list[TrainSample]] = {}
    for s in chunks:
        by_emb.setdefault(s.embodiment, []).append(s)
    state, action = {}, {}
    for name, items in by_emb.items():
        pick = rng.permutation(len(items))[:STATS_SAMPLES]
        emb = get_embodiment(name)
        st = [space.state(emb, items[i].state) for i in pick]
        state[name] = QuantileStats.fit(np.stack([v for v, _ in st]), np.stack([m for _, m in st]))
        action[name] = QuantileStats.fit(
            np.stack([np.nan_to_num(items[i].action) for i in pick]), np.stack([items[i].action_mask for i in pick])
        )
    for name in ("arm7", "biarm", "human"):  # every embodiment stays servable; unseen ones keep the identity
        state.setdefault(name, QuantileStats.identity())
        action.setdefault(name, QuantileStats.identity())
    return Normalizer(state, action)


def fit_fast(
    config: PolicyConfig, space: ActionSpace, normalizer: Normalizer, chunks: Sequence[TrainSample], seed: int
) -> FASTTokenizer:
    """BPE merges over the normalised, fully valid chunks (the embodiment's own dimensions only)."""
    rng = np.random.default_rng(seed)
    seqs = []
    for i in rng.permutation(len(chunks))[: 2 * STATS_SAMPLES]:
        s = chunks[int(i)]
        static = space.mask(get_embodiment(s.embodiment)).astype(bool)
        if (s.action_mask[:, static] == 1).all():
            norm = normalizer.normalize_action(s.embodiment, np.nan_to_num(s.action), s.action_mask)
            seqs.append(norm[:, static])
    if not seqs:
        raise ValueError("FAST: no fully valid chunk to fit the tokenizer on")
    return FASTTokenizer.train(config.fast, seqs)


def fresh_policy(
    config: PolicyConfig,
    data: Collected,
    *,
    wm: LACWM | None,
    seed: int,
    version: str,
    text: TextTokenizer | None = None,
) -> VLWAPolicy:
    """A new policy whose normaliser and FAST tokenizer are fitted on `data`, around the LAC-WM `wm`.

    `text`: the tokenizer the LAC-WM was trained with (stage 1), which the VLM must share; without a
    world model a new one is trained on `data`.
    """
    from shared.vlwa import PolicyInfo

    space = ActionSpace(config.action_space)
    if text is None:
        text = train_text_tokenizer(data.corpus, [config.vlm.text.max_len], config.vlm.text.vocab_size)
    normalizer = fit_normalizer(space, data.chunks, seed)
    fast = fit_fast(config, space, normalizer, data.chunks, seed)
    info = PolicyInfo(version=version, data_summary=data.summary())
    return VLWAPolicy.build(config, text, normalizer, fast_tokenizer=fast, wm=wm, seed=seed, info=info)


def to_batch(
    policy: VLWAPolicy, samples: Sequence[TrainSample], piece: int = 512, progress: bool = True
) -> PolicyBatch:
    """Normalised tensors of every sample plus the frozen D_t, computed once."""
    parts = []
    for start in tqdm(
        range(0, len(samples), piece), desc="preparing samples", disable=not progress, dynamic_ncols=True
    ):
        part = policy.precompute_wm_features(policy.prepare(samples[start : start + piece]))
        if policy.config.wm is not None:
            part = pad_wm_features(part, policy.config.wm.num_feature_tokens)
        parts.append(part)
    return PolicyBatch.concat(parts)


def thin_fast(batch: PolicyBatch, fraction: float, seed: int) -> PolicyBatch:
    """Keep the FAST target on a random `fraction` of the samples that have one (seeded)."""
    if fraction >= 1.0:
        return batch
    keep = torch.from_numpy(np.random.default_rng(seed).random(len(batch)) < fraction)
    return dataclasses.replace(batch, has_fast=batch.has_fast & keep)


def pad_wm_features(batch: PolicyBatch, length: int) -> PolicyBatch:
    """Pad D_t to `length` tokens (invalid zeros at the end) so pieces with different views concatenate.

    The LAC-WM drops token positions that no sample of a piece has (absent views); the expert reads
    D_t through its validity mask and without positional embeddings, so trailing padding changes nothing.
    """
    feats, valid = batch.wm_features, batch.wm_valid
    if feats is None or valid is None or feats.shape[1] == length:
        return batch
    B, L, d = feats.shape
    pad = length - L
    return dataclasses.replace(
        batch,
        wm_features=torch.cat([feats, feats.new_zeros(B, pad, d)], 1),
        wm_valid=torch.cat([valid, valid.new_zeros(B, pad)], 1),
    )
