"""Stage 1: implicit alignment. Frame autoencoder, then the LAM, then the LAC-WM on LAM labels.

1. The text tokenizer (one for the LAC-WM and, later, the VLM) is trained on every instruction, subtask
   label and VQA text of the stage-1 clips and on the suite's language (`shared.sim.language`).
2. The frame autoencoder learns the latent space the LAC-WM predicts futures in; its per-channel
   statistics are then fitted on a sample of frames.
3. The LAM learns q(z | o_t, o_t+gap) and T(o_t, z) on pairs drawn evenly from every source.
4. The LAM encoder is frozen and labels every transition of every clip with its posterior mean.
5. The LAC-WM learns to predict frame-AE latents of o_t+gap .. o_t+K*gap from o_t and a condition
   sampled from {language, latent chunk, both} with latent dropout (`LACWM.loss`). With
   `WMConfig.latent_conditioning = False` (the "standard WM" ablation) no LAM is trained or used.

Every network trains in its own resumable `TrainLoop` (``<run>/stage1/<name>/train_state``) and is
saved as a component checkpoint (``<run>/stage1/<name>``); a component that is already saved is loaded,
not retrained, so an interrupted stage 1 continues where it stopped. Diagnostics (`stage1_metrics`)
go into ``<run>/stage1/manifest.json``.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn
from tqdm import tqdm

from services.central_learner.training.curves import plot_curves
from services.central_learner.training.episodes import data_hash, load, select_episodes
from services.central_learner.training.loop import TrainLoop, summary
from services.central_learner.training.policy_data import train_text_tokenizer
from services.central_learner.training.recipe import OptimConfig, Recipe, model_configs
from services.central_learner.training.stage1_data import (
    Clip,
    ClipSampler,
    encode_clips,
    frames_batch,
    label_clips,
    load_clips,
    pairs_batch,
    wm_batch,
)
from services.central_learner.training.stage1_metrics import stage1_metrics
from services.central_learner.training.vqa import corpus_for
from shared.vlwa.checkpoint import load_component, save_component
from shared.vlwa.frame_ae import FrameAutoencoder
from shared.vlwa.lam import LatentActionModel
from shared.vlwa.text import TextTokenizer
from shared.vlwa.wm import LACWM

TEXT_TOKENIZER = "text_tokenizer.json"
STATS_FRAMES = 2048


def _component(
    out: Path,
    kind: str,
    module: nn.Module,
    *,
    cfg: OptimConfig,
    step_fn: Callable[[np.random.Generator, torch.Generator], tuple[Tensor, dict[str, float]]],
    seed: int,
    progress: bool,
    histories: dict[str, list[dict[str, float]]],
    reused: dict[str, float],
    finish: Callable[[nn.Module], None] | None = None,
) -> nn.Module:
    """Train `module` unless its checkpoint exists; `finish` runs once after training, before saving.
    A loaded component adds the seconds its training took (its manifest's) to `reused`."""
    target = out / kind
    if (target / "manifest.json").is_file():
        loaded, manifest = load_component(target, kind)
        histories[kind] = manifest.get("history", [])
        for k in ("wall", "cpu"):
            reused[k] += float(manifest.get("seconds", {}).get(k, 0.0))
        return loaded
    loop = TrainLoop(
        f"stage1 {kind}", {kind: module}, list(module.parameters()), cfg, target / "train_state", seed, progress
    )
    result = loop.run(step_fn)
    if finish is not None:
        finish(module)
    histories[kind] = result.history
    extra = {"history": result.history, "seconds": {"wall": result.wall_s, "cpu": result.cpu_s}}
    save_component(target, kind, module, {**extra, "metrics": summary(result.history)})
    return module.eval()


def _floats(terms: dict[str, Tensor]) -> dict[str, float]:
    return {k: float(v.detach()) for k, v in terms.items()}


def episode_texts(clips_refs: Sequence[Any], progress: bool) -> list[str]:
    texts: list[str] = []
    for ref in tqdm(clips_refs, desc="text corpus", disable=not progress, dynamic_ncols=True):
        texts += corpus_for(load(ref))
    return texts


def split_holdout(clips: list[Clip], fraction: float, seed: int) -> tuple[list[Clip], list[Clip]]:
    """Per source, a `fraction` of its clips (at least one when it has two or more) kept out of training."""
    rng = np.random.default_rng(seed)
    train, held = [], []
    for source in sorted({c.source for c in clips}):
        mine = [c for c in clips if c.source == source]
        n = round(fraction * len(mine)) if len(mine) > 1 else 0
        n = max(n, 1) if fraction > 0 and len(mine) > 1 else n
        order = rng.permutation(len(mine))
        held += [mine[i] for i in order[:n]]
        train += [mine[i] for i in order[n:]]
    return train, held


def run_stage1(recipe: Recipe, run_dir: Path, progress: bool = True) -> dict[str, Any]:
    cfg = recipe.stage1
    if cfg is None:
        raise ValueError(f"recipe {recipe.name} has no stage1")
    ae_cfg, lam_cfg, wm_cfg, policy_cfg = model_configs(recipe)
    if wm_cfg is None:
        raise ValueError(f"recipe {recipe.name}: model.wm is null (no world model), stage 1 has nothing to train")
    out = Path(run_dir) / "stage1"
    out.mkdir(parents=True, exist_ok=True)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    refs = select_episodes(recipe.data, cfg.data)
    tok_path = out / TEXT_TOKENIZER
    if tok_path.is_file():
        tokenizer = TextTokenizer.load(tok_path)
    else:
        tokenizer = train_text_tokenizer(
            episode_texts(refs, progress),
            [wm_cfg.text.max_len, policy_cfg.vlm.text.max_len],
            policy_cfg.vlm.text.vocab_size,
        )
        tokenizer.save(tok_path)
    clips = load_clips(refs, ae_cfg.image_size, cfg.gap, progress)
    train, held = split_holdout(clips, cfg.holdout_fraction, recipe.seed)
    histories: dict[str, list[dict[str, float]]] = {}
    # Components trained by an earlier run (resumed or re-reported) still count in the stage's seconds.
    reused = {"wall": 0.0, "cpu": 0.0}
    seed = recipe.seed
    gap = cfg.gap

    torch.manual_seed(seed)
    ae = FrameAutoencoder(ae_cfg)
    frames = ClipSampler(train, 0)

    def ae_step(rng: np.random.Generator, _: torch.Generator) -> tuple[Tensor, dict[str, float]]:
        images, present = frames_batch(train, frames.draw(rng, cfg.frame_ae.batch_size))
        loss, terms = ae.loss(images, present)
        return loss, _floats(terms)

    def fit_stats(module: nn.Module) -> None:
        images, present = frames_batch(train, frames.draw(np.random.default_rng(seed), STATS_FRAMES))
        module.fit_latent_stats(images, present)  # type: ignore[operator]

    ae = _component(
        out, "frame_ae", ae, cfg=cfg.frame_ae, step_fn=ae_step, seed=seed, progress=progress, histories=histories,
        reused=reused, finish=fit_stats,
    )  # fmt: skip

    lam = None
    if wm_cfg.latent_conditioning:
        torch.manual_seed(seed + 1)
        lam = LatentActionModel(lam_cfg)
        pairs = ClipSampler(train, gap)

        def lam_step(rng: np.random.Generator, generator: torch.Generator) -> tuple[Tensor, dict[str, float]]:
            o_t, o_t1, present, depth = pairs_batch(train, pairs.draw(rng, cfg.lam.batch_size), gap)
            loss, terms = lam.loss(o_t, o_t1, present, depth, generator)  # type: ignore[union-attr]
            return loss, _floats(terms)

        lam = _component(
            out, "lam", lam, cfg=cfg.lam, step_fn=lam_step, seed=seed + 1, progress=progress, histories=histories,
            reused=reused,
        )  # fmt: skip

    latents = encode_clips(ae, train)  # type: ignore[arg-type]
    labels = label_clips(lam, train, gap) if lam is not None else None  # type: ignore[arg-type]
    text = tokenizer.batch([c.instruction for c in train], wm_cfg.text.max_len)
    torch.manual_seed(seed + 2)
    wm = LACWM(wm_cfg)
    windows = ClipSampler(train, wm_cfg.horizon * gap)

    def wm_step(rng: np.random.Generator, generator: torch.Generator) -> tuple[Tensor, dict[str, float]]:
        draws = windows.draw(rng, cfg.wm.batch_size)
        obs, future, chunk, current = wm_batch(
            train, latents, labels, draws, gap=gap, horizon=wm_cfg.horizon, text=text
        )
        B = len(draws)
        loss, terms = wm.loss(
            obs,
            future,
            latents=chunk,
            has_text=torch.ones(B, dtype=torch.bool),
            has_latent=torch.full((B,), chunk is not None),
            current=current,
            generator=generator,
        )
        return loss, _floats(terms)

    wm = _component(
        out, "wm", wm, cfg=cfg.wm, step_fn=wm_step, seed=seed + 2, progress=progress, histories=histories,
        reused=reused,
    )  # fmt: skip
    train_wall = time.perf_counter() - wall0 + reused["wall"]
    train_cpu = time.process_time() - cpu0 + reused["cpu"]
    plot_curves(histories, out / "loss.png", f"{recipe.name} stage 1")
    metrics = stage1_metrics(
        ae, lam, wm, tokenizer, clips, held=held or train, gap=gap, batch=cfg.diagnostics_batch, seed=seed
    )  # type: ignore[arg-type]
    manifest = {
        "stage": "stage1",
        "recipe": recipe.name,
        "config": {"stage": cfg.model_dump(mode="json"), "model": recipe.model.model_dump(mode="json")},
        "data_manifest_hash": data_hash(recipe.data, refs),
        "data": {
            "clips": len(clips),
            "held_out_clips": len(held),
            "frames": int(sum(len(c) for c in clips)),
            "clips_per_source": {s: sum(c.source == s for c in clips) for s in sorted({c.source for c in clips})},
        },
        "metrics": {**{k: summary(h) for k, h in histories.items()}, **metrics},
        "seconds": {
            "wall": time.perf_counter() - wall0 + reused["wall"],
            "cpu": time.process_time() - cpu0 + reused["cpu"],
            "train_wall": train_wall,
            "train_cpu": train_cpu,
            "reused_cpu": reused["cpu"],
        },
        "torch_threads": torch.get_num_threads(),
        "load_average": os.getloadavg(),
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1))
    return manifest
