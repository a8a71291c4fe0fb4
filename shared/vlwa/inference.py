"""Inference: sampling action chunks (`act_batch`), the visual/semantic embedding and greedy VQA answers."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import cast

import numpy as np
import torch
from numpy.typing import NDArray

from shared.core.canonical import CANONICAL_DIM
from shared.core.embodiments import get_embodiment
from shared.vlwa.inputs import PolicyParts, composite_observation, pool, request_observation, state_tensors, wm_features
from shared.vlwa.policy_io import ActResult, PolicyRequest


@torch.inference_mode()
def act_batch(
    parts: PolicyParts,
    requests: Sequence[PolicyRequest],
    *,
    generator: torch.Generator | None = None,
    steps: int | None = None,
    noise_scale: float = 1.0,
) -> list[ActResult]:
    """One chunk per request (embodiments may differ). Noise is drawn per request, in order, from
    `generator`, so act_batch([a, b]) matches act(a) then act(b) with the same generator.

    `noise_scale` multiplies the starting noise: 1 samples the learned distribution, below 1 narrows
    it toward the flow's image of the prior's mean (0: one deterministic chunk per input)."""
    if not 0.0 <= noise_scale <= 1.0:
        raise ValueError(f"noise_scale must lie in [0, 1], got {noise_scale}")
    if not requests:
        return []
    model, action_space = parts.model, parts.action_space
    obs = request_observation(parts, requests)
    state, state_mask = state_tensors(parts, [r.embodiment for r in requests], [r.state for r in requests])
    U, U_valid = model.vlm(obs)
    D, D_valid = wm_features(model, obs)
    ctx = model.expert.context(
        U, U_valid, state=state, state_mask=state_mask, D=D, D_valid=D_valid, offset=model.object_token(U, U_valid)
    )
    H = parts.config.expert.horizon
    noise = torch.stack([torch.randn(H, CANONICAL_DIM, generator=generator) for _ in requests]) * noise_scale
    chunks = model.expert.sample(ctx, noise, steps).numpy()
    embeddings = pool(U, U_valid).numpy()
    version = parts.info.version
    results: list[ActResult | None] = [None] * len(requests)
    # Native conversion per embodiment, all its chunks at once (one batched pose conversion).
    for name in dict.fromkeys(r.embodiment for r in requests):
        idx = [i for i, r in enumerate(requests) if r.embodiment == name]
        emb = get_embodiment(name)
        mask = action_space.mask(emb)
        canonical = parts.normalizer.denormalize_action(name, chunks[idx]) * mask
        native = action_space.native_batch(emb, canonical, np.stack([requests[i].state for i in idx]))
        for j, i in enumerate(idx):
            results[i] = ActResult(native[j], canonical[j], mask, embeddings[i].copy(), version)
    return cast(list[ActResult], results)


@torch.inference_mode()
def embedding(
    parts: PolicyParts, views: Mapping[str, NDArray | None], instruction: str, state: NDArray, embodiment: str
) -> NDArray[np.float32]:
    """(d,) visual/semantic embedding for the edge's residual policy: the mean of the valid U_t tokens.

    It depends on the views and the instruction; `state` and `embodiment` are checked (so a bad
    request fails here as it would in `act`) but the residual policy takes the state separately.
    """
    parts.action_space.state(get_embodiment(embodiment), state)
    obs = request_observation(parts, [PolicyRequest(views, instruction, state, embodiment)])
    U, U_valid = parts.model.vlm(obs)
    return pool(U, U_valid)[0].numpy()


@torch.inference_mode()
def answer(parts: PolicyParts, composite: NDArray[np.uint8], present: NDArray[np.bool_], question: str) -> str:
    """Greedy VQA answer (for evaluating the VQA head)."""
    vlm = parts.model.vlm
    U, U_valid = vlm(composite_observation(parts, [composite], [present], [question]))
    return parts.text_tokenizer.decode(vlm.vqa.generate(U, U_valid)[0].tolist())
