"""Stage-1 diagnostics (reconstruction and latent-action quality), computed on clips the networks did not train on.

- LAM reconstruction gap: next-frame L1 (all pixels and moving pixels) with the inferred latent versus
  a zeroed and a shuffled one (`LatentActionModel.reconstruction_gap`), over all sources and per source.
  Target: inferred motion error <= half the shuffled one.
- Linear probe: ridge regression from the posterior mean z to the true end-effector translation over
  the same transition (head-camera frame of the first frame; `diagnostics.linear_probe_r2`), R^2 per
  source (every arm's translation) and across sources (the right side's, pooled). Target: >= 0.5 on arm7.
- Effective rank of z over all sources.
- LAC-WM future-prediction error: mean squared error of the sampled future frame-AE latents against
  the true ones, with the latent-action chunk as condition versus without it (language only).
  Target: lower with it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from services.central_learner.training.stage1_data import (
    Clip,
    ClipSampler,
    encode_clips,
    label_clips,
    pairs_batch,
    wm_batch,
)
from shared.vlwa.diagnostics import effective_rank, linear_probe_r2
from shared.vlwa.frame_ae import FrameAutoencoder
from shared.vlwa.lam import LatentActionModel
from shared.vlwa.text import TextTokenizer
from shared.vlwa.wm import LACWM

PROBE_ROWS = 3000
"""Transitions per source for the probe (subsampled at random, seeded)."""


def lam_gap(lam: LatentActionModel, clips: Sequence[Clip], gap: int, batch: int, seed: int) -> dict[str, Any]:
    out: dict[str, Any] = {}
    groups = {"all": list(clips), **{s: [c for c in clips if c.source == s] for s in sorted({c.source for c in clips})}}
    for name, group in groups.items():
        try:
            sampler = ClipSampler(group, gap)
        except ValueError:
            continue
        o_t, o_t1, present, _ = pairs_batch(group, sampler.draw(np.random.default_rng(seed), batch), gap)
        gap_terms = lam.reconstruction_gap(o_t, o_t1, present)
        gap_terms["inferred_over_shuffled_motion"] = gap_terms["inferred_motion_l1"] / max(
            gap_terms["shuffled_motion_l1"], 1e-12
        )
        out[name] = gap_terms
    return out


def _r2(features: np.ndarray, targets: np.ndarray, seed: int) -> dict[str, Any] | None:
    ok = np.isfinite(targets).all(1)
    if ok.sum() < 10:
        return None
    r2 = linear_probe_r2(features[ok], targets[ok], seed=seed)
    return {"r2_mean": float(np.mean(r2)), "r2_per_dim": [float(v) for v in r2], "rows": int(ok.sum())}


def probe(lam: LatentActionModel, clips: Sequence[Clip], gap: int, seed: int) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    per: dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}
    for c, z in zip(clips, label_clips(lam, clips, gap), strict=True):
        n = len(z)
        per.setdefault(c.source, []).append((z.numpy(), c.ee_motion[:n], c.ee_right[:n]))
    out: dict[str, Any] = {"probe_r2": {}}
    pooled_z, pooled_right = [], []
    for source, items in sorted(per.items()):
        Z, Y, R = (np.concatenate([it[k] for it in items]) for k in range(3))
        pick = rng.permutation(len(Z))[:PROBE_ROWS]
        out["probe_r2"][source] = _r2(Z[pick], Y[pick], seed)
        pooled_z.append(Z[pick])
        pooled_right.append(R[pick])
    Z_all = np.concatenate(pooled_z)
    out["probe_r2_across_sources"] = _r2(Z_all, np.concatenate(pooled_right), seed)
    out["effective_rank"] = effective_rank(Z_all)
    out["z_dim"] = int(Z_all.shape[1])
    return out


def wm_error(
    wm: LACWM,
    ae: FrameAutoencoder,
    lam: LatentActionModel | None,
    tokenizer: TextTokenizer,
    clips: Sequence[Clip],
    *,
    gap: int,
    batch: int,
    seed: int,
) -> dict[str, float]:
    cfg = wm.config
    sampler = ClipSampler(clips, cfg.horizon * gap)
    draws = sampler.draw(np.random.default_rng(seed), batch)
    latents = encode_clips(ae, clips)
    labels = label_clips(lam, clips, gap) if lam is not None else None
    text = tokenizer.batch([c.instruction for c in clips], cfg.text.max_len)
    obs, future, chunk, current = wm_batch(clips, latents, labels, draws, gap=gap, horizon=cfg.horizon, text=text)
    B = len(draws)
    yes, no = torch.ones(B, dtype=torch.bool), torch.zeros(B, dtype=torch.bool)
    out: dict[str, float] = {}
    modes = {"without_latent": no}
    if chunk is not None and cfg.latent_conditioning:
        modes["with_latent"] = yes
    for name, use_latent in modes.items():
        errs = []
        for k in range(2):
            pred = wm.predict(
                obs,
                latents=chunk,
                use_text=yes,
                use_latent=use_latent,
                current=current,
                generator=torch.Generator().manual_seed(seed + k),
            )
            errs.append(float((pred - future).square().mean()))
        out[f"future_mse_{name}"] = float(np.mean(errs))
        # One Euler step over the whole path: the mean prediction (see `LACWM.predict`).
        mean = wm.predict(
            obs, latents=chunk, use_text=yes, use_latent=use_latent, current=current, steps=1,
            generator=torch.Generator().manual_seed(seed),
        )  # fmt: skip
        out[f"future_mse_mean_{name}"] = float((mean - future).square().mean())
    # The trivial predictor "nothing moves" (every future latent = the current frame's) for scale.
    out["future_mse_copy_current"] = float((current[:, None] - future).square().mean())
    return out


def stage1_metrics(
    ae: FrameAutoencoder,
    lam: LatentActionModel | None,
    wm: LACWM,
    tokenizer: TextTokenizer,
    clips: Sequence[Clip],
    *,
    held: Sequence[Clip],
    gap: int,
    batch: int,
    seed: int,
) -> dict[str, Any]:
    """Every diagnostic; the probe uses all clips (it splits its rows itself), the rest the held-out clips."""
    out: dict[str, Any] = {"wm_prediction": wm_error(wm, ae, lam, tokenizer, held, gap=gap, batch=batch, seed=seed)}
    if lam is not None:
        out["lam_reconstruction_gap"] = lam_gap(lam, held, gap, batch, seed)
        out.update(probe(lam, clips, gap, seed))
    return out
