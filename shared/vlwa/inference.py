"""Inference: sampling action chunks (`act_batch`), the visual/semantic embedding and greedy VQA answers."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import cast

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from shared.core.canonical import CANONICAL_DIM
from shared.core.embodiments import get_embodiment
from shared.vlwa.inputs import PolicyParts, composite_observation, pool, request_observation, state_tensors, wm_features
from shared.vlwa.policy_io import ActResult, PolicyRequest
from shared.vlwa.rtc import DEFAULT_CAP, prefix_weights


def act_batch(
    parts: PolicyParts,
    requests: Sequence[PolicyRequest],
    *,
    generator: torch.Generator | None = None,
    steps: int | None = None,
    noise_scale: float = 1.0,
    guidance_cap: float = DEFAULT_CAP,
) -> list[ActResult]:
    """One chunk per request (embodiments may differ). Noise is drawn per request, in order, from
    `generator`, so act_batch([a, b]) matches act(a) then act(b) with the same generator.

    `noise_scale` multiplies the starting noise: 1 samples the learned distribution, below 1 narrows
    it toward the flow's image of the prior's mean (0: one deterministic chunk per input). Requests with
    a `prefix` are inpainted onto it (real-time chunking, guidance weight capped at `guidance_cap`); the
    others in the same batch are sampled as without them."""
    if not 0.0 <= noise_scale <= 1.0:
        raise ValueError(f"noise_scale must lie in [0, 1], got {noise_scale}")
    if not requests:
        return []
    H = parts.config.expert.horizon
    for r in requests:
        check_prefix(r, get_embodiment(r.embodiment).native_dim, H)
    # Inpainting differentiates through the expert, which tensors made under inference mode cannot enter.
    guided = any(r.prefix is not None for r in requests)
    with torch.no_grad() if guided else torch.inference_mode():
        return _act_batch(
            parts, requests, generator=generator, steps=steps, noise_scale=noise_scale, guidance_cap=guidance_cap
        )


def check_prefix(request: PolicyRequest, native_dim: int, horizon: int) -> None:
    """A real-time-chunking prefix must fit the chunk and the embodiment; ValueError names what does not."""
    if request.prefix is None:
        if request.delay != 0:
            raise ValueError(f"delay: {request.delay} without a prefix (a delay counts prefix actions)")
        return
    shape = np.shape(request.prefix)
    if len(shape) != 2 or shape[1] != native_dim or not 1 <= shape[0] <= horizon:
        raise ValueError(f"prefix: {request.embodiment} needs (1..{horizon}, {native_dim}) targets, got {shape}")
    if not 0 <= request.delay <= shape[0]:
        raise ValueError(f"delay: must lie in [0, {shape[0]}] (the prefix's length), got {request.delay}")


def _act_batch(
    parts: PolicyParts,
    requests: Sequence[PolicyRequest],
    *,
    generator: torch.Generator | None,
    steps: int | None,
    noise_scale: float,
    guidance_cap: float,
) -> list[ActResult]:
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
    guided = [i for i, r in enumerate(requests) if r.prefix is not None]
    if not guided:
        chunks = model.expert.sample(ctx, noise, steps).numpy()
    else:
        plain = torch.tensor([i for i, r in enumerate(requests) if r.prefix is None], dtype=torch.long)
        rows = torch.tensor(guided, dtype=torch.long)
        out = torch.empty_like(noise)
        if len(plain):
            out[plain] = model.expert.sample(ctx.select(plain), noise[plain], steps)
        target, weights = prefix_targets(parts, [requests[i] for i in guided], H)
        if parts.config.expert.train_prefix_delay:  # trained to continue a prefix: hold its delay steps
            frozen = torch.arange(H)[None] < torch.tensor([requests[i].delay for i in guided])[:, None]
            out[rows] = model.expert.sample_prefixed(ctx.select(rows), noise[rows], target, frozen, steps)
        else:
            out[rows] = model.expert.sample_inpainted(
                ctx.select(rows), noise[rows], target, weights, steps=steps, cap=guidance_cap
            )
        chunks = out.numpy()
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
            results[i] = ActResult(
                freeze_prefix(native[j], requests[i]), canonical[j], mask, embeddings[i].copy(), version
            )
    return cast(list[ActResult], results)


def freeze_prefix(native: NDArray[np.float64], request: PolicyRequest) -> NDArray[np.float64]:
    """`native` (H, d_e) with its first `request.delay` targets replaced by the prefix's: those steps run
    from the previous chunk, so the answer states exactly them, not the guided estimate of them."""
    if request.prefix is not None and request.delay:
        native = native.copy()
        native[: request.delay] = np.asarray(request.prefix, dtype=np.float64)[: request.delay]
    return native


def prefix_targets(parts: PolicyParts, requests: Sequence[PolicyRequest], horizon: int) -> tuple[Tensor, Tensor]:
    """The inpainting target (B, H, 130), normalised as the expert predicts, and its weights (B, H, 130):
    the soft mask over the chunk's steps (`rtc.prefix_weights`) times the dimensions the prefix has
    (the embodiment's, and not a pose it left unmeasured). Steps past the prefix are weighed 0, never
    zero-padded into the target (a padded zero decodes to the normalisation's midpoint, not to 'no motion')."""
    targets = torch.zeros(len(requests), horizon, CANONICAL_DIM)
    weights = torch.zeros(len(requests), horizon, CANONICAL_DIM)
    eye = np.eye(4)
    for b, r in enumerate(requests):
        assert r.prefix is not None
        emb = get_embodiment(r.embodiment)
        P = len(r.prefix)
        canonical, mask = parts.action_space.chunk(emb, r.prefix, r.state, eye, np.repeat(eye[None], P, 0))
        mask = mask * parts.action_space.mask(emb)
        normalised = parts.normalizer.normalize_action(r.embodiment, np.nan_to_num(canonical), mask)
        targets[b, :P] = torch.from_numpy(np.asarray(normalised, dtype=np.float32))
        w = prefix_weights(horizon, P, r.delay)
        weights[b, :P] = w[:P, None] * torch.from_numpy(np.asarray(mask, dtype=np.float32))
    return targets, weights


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
