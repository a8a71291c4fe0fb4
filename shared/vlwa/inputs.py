"""Raw inputs -> model tensors, the one place that normalises: the composite and view mask, tokenisation,
the action representation (`ActionSpace`) and the per-embodiment quantile normalisation of states and
targets (`prepare`: `TrainSample`s -> `PolicyBatch`), plus the frozen LAC-WM's D_t features.

The functions read what they need from a `PolicyParts` (`VLWAPolicy` is one) at call time.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Protocol

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from shared.core.canonical import CANONICAL_DIM
from shared.core.embodiments import get_embodiment
from shared.vlwa.action_space import ActionSpace
from shared.vlwa.config import PolicyConfig
from shared.vlwa.fast import FASTTokenizer
from shared.vlwa.networks import PolicyModel
from shared.vlwa.normalization import Normalizer
from shared.vlwa.observation import Observation, observation_arrays, stack_observations
from shared.vlwa.policy_io import PolicyBatch, PolicyInfo, PolicyRequest, TrainSample
from shared.vlwa.text import PAD_ID, TextTokenizer


class PolicyParts(Protocol):
    """What the input, inference and loss functions read from a policy."""

    config: PolicyConfig
    model: PolicyModel
    text_tokenizer: TextTokenizer
    normalizer: Normalizer
    fast_tokenizer: FASTTokenizer | None
    action_space: ActionSpace
    info: PolicyInfo


def check_vocabularies(
    config: PolicyConfig, text_tokenizer: TextTokenizer, fast_tokenizer: FASTTokenizer | None
) -> None:
    """Raise unless every token id the tokenizers emit has a row in the model's embedding tables."""
    limits = [("vlm.text", config.vlm.text.vocab_size), ("vlm.vqa", config.vlm.vqa.vocab_size)]
    if config.wm is not None:
        limits.append(("wm.text", config.wm.text.vocab_size))
    for name, size in limits:
        if text_tokenizer.vocab_size > size:
            raise ValueError(f"policy: text tokenizer has {text_tokenizer.vocab_size} tokens > {name} {size}")
    if fast_tokenizer is not None and fast_tokenizer.vocab_size > config.vlm.fast.vocab_size:
        raise ValueError(
            f"policy: FAST tokenizer has {fast_tokenizer.vocab_size} tokens "
            f"> vlm.fast.vocab_size {config.vlm.fast.vocab_size}"
        )


def state_tensors(parts: PolicyParts, embodiments: Sequence[str], states: Sequence[NDArray]) -> tuple[Tensor, Tensor]:
    """Native states -> (B, 130) normalised canonical states and their masks."""
    vecs, masks = [], []
    for name, s in zip(embodiments, states, strict=True):
        vec, mask = parts.action_space.state(get_embodiment(name), s)
        vecs.append(parts.normalizer.normalize_state(name, vec, mask))
        masks.append(mask)
    return torch.from_numpy(np.stack(vecs)), torch.from_numpy(np.stack(masks))


def composite_observation(
    parts: PolicyParts, composites: Sequence[NDArray], present: Sequence[NDArray], texts: Sequence[str]
) -> Observation:
    images, pres = stack_observations(composites, present, parts.config.vlm.vision.image_size)
    ids, valid = parts.text_tokenizer.batch(texts, parts.config.vlm.text.max_len)
    return Observation(images, pres, ids, valid)


def request_observation(parts: PolicyParts, requests: Sequence[PolicyRequest]) -> Observation:
    obs = [observation_arrays(r.views, parts.config.vlm.vision.image_size) for r in requests]
    # Trimmed text: padding costs work but changes nothing (training batches keep the fixed length).
    texts = [r.instruction for r in requests]
    return composite_observation(parts, [o[0] for o in obs], [o[1] for o in obs], texts).trim_text()


def wm_features(model: PolicyModel, obs: Observation) -> tuple[Tensor | None, Tensor | None]:
    """D_t from the frozen LAC-WM, or (None, None) without a world model."""
    wm = model.wm
    if wm is None:
        return None, None
    with torch.no_grad():
        return wm.features(obs.truncate_text(wm.config.text.max_len))


def pool(U: Tensor, valid: Tensor) -> Tensor:
    """The mean of the valid tokens."""
    w = valid.to(U.dtype)[..., None]
    return (U * w).sum(1) / w.sum(1).clamp_min(1.0)


def prepare(parts: PolicyParts, samples: Sequence[TrainSample]) -> PolicyBatch:
    """Raw samples -> normalised tensors (do it once per dataset and index the batch per step)."""
    config, fast_tokenizer = parts.config, parts.fast_tokenizer
    H = config.expert.horizon
    obs = composite_observation(
        parts, [s.composite for s in samples], [s.present for s in samples], [s.text for s in samples]
    )
    state, state_mask = state_tensors(parts, [s.embodiment for s in samples], [s.state for s in samples])
    B = len(samples)
    action = np.zeros((B, H, CANONICAL_DIM), np.float32)
    action_mask = np.zeros_like(action)
    has_action = np.zeros(B, bool)
    has_fast = np.zeros(B, bool)
    fast_len = config.vlm.fast.max_len
    fast_ids = np.full((B, fast_len), PAD_ID, np.int64)
    for i, s in enumerate(samples):
        if s.action is None:
            continue
        if (
            s.action_mask is None
            or np.shape(s.action) != (H, CANONICAL_DIM)
            or np.shape(s.action_mask) != (H, CANONICAL_DIM)
        ):
            raise ValueError(f"sample {i}: action and action_mask must both be ({H}, {CANONICAL_DIM})")
        action[i] = parts.normalizer.normalize_action(s.embodiment, np.nan_to_num(s.action), s.action_mask)
        action_mask[i] = s.action_mask
        has_action[i] = True
        static = parts.action_space.mask(get_embodiment(s.embodiment)).astype(bool)
        # FAST supervises whole chunks only: a chunk with unmeasured steps would teach zeros.
        if fast_tokenizer is not None and (action_mask[i][:, static] == 1).all():
            seq = fast_tokenizer.encode(action[i][:, static])[:fast_len]
            fast_ids[i, : len(seq)] = seq
            has_fast[i] = True
    ans_len = config.vlm.vqa.max_len
    has_vqa = np.array([s.answer is not None for s in samples])
    answer_ids, answer_valid = parts.text_tokenizer.answer_batch([s.answer or "" for s in samples], ans_len)
    fast_t = torch.from_numpy(fast_ids)
    has_object = np.array([s.object_offset is not None for s in samples], bool)
    offsets = np.zeros((B, 3), np.float32)
    for i, s in enumerate(samples):
        if s.object_offset is not None:
            if np.shape(s.object_offset) != (3,):
                raise ValueError(f"sample {i}: object_offset must be (3,), got {np.shape(s.object_offset)}")
            offsets[i] = s.object_offset
    return PolicyBatch(
        obs=obs,
        state=state,
        state_mask=state_mask,
        action=torch.from_numpy(action),
        action_mask=torch.from_numpy(action_mask),
        has_action=torch.from_numpy(has_action),
        fast_ids=fast_t,
        fast_valid=fast_t != PAD_ID,
        has_fast=torch.from_numpy(has_fast),
        answer_ids=answer_ids,
        answer_valid=answer_valid & torch.from_numpy(has_vqa)[:, None],
        has_vqa=torch.from_numpy(has_vqa),
        object_offset=torch.from_numpy(offsets),
        has_object=torch.from_numpy(has_object),
    )


@torch.no_grad()
def precompute_wm_features(model: PolicyModel, batch: PolicyBatch, chunk: int = 256) -> PolicyBatch:
    """The frozen D_t of every sample, computed once (stages 2-3 then never run the LAC-WM)."""
    if model.wm is None:
        return batch
    feats, valids = [], []
    for start in range(0, len(batch), chunk):
        f, v = wm_features(model, batch.obs[start : start + chunk])
        feats.append(f)
        valids.append(v)
    return dataclasses.replace(batch, wm_features=torch.cat(feats), wm_valid=torch.cat(valids))
