"""Stages 2 and 3: the VLWA objective l_VQA L_VQA + l_FAST L_FAST + l_FM L_FM with the LAC-WM frozen.

- Stage 2 (cross-embodiment pretraining): arm7, biarm and confident human trajectories; the policy is
  built fresh (tokenizers and normaliser fitted on this data) around the stage-1 LAC-WM.
- Stage 3 (target-robot post-training): the same objective on arm7 seen-split demonstrations, starting
  from the stage-2 policy (or fresh, when the recipe has no stage 2). Only arm7 samples enter, so only
  arm7's dimensions are valid in every chunk mask.

`VLWAPolicy.loss` applies each term only to the samples that carry it (chunk samples: FM, and FAST for
whole chunks; VQA samples: VQA). A stage directory holds ``init/`` (the policy before training, so a
resumed run continues with the same tokenizers and statistics), ``train_state/`` (resumable),
``policy/`` (the result), ``manifest.json`` and ``loss.png``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from services.central_learner.training.augment import photometric, random_shift
from services.central_learner.training.curves import plot_curves
from services.central_learner.training.episodes import data_hash, select_episodes
from services.central_learner.training.loop import LoopResult, TrainLoop, summary
from services.central_learner.training.policy_data import Collected, collect, fresh_policy, thin_fast, to_batch
from services.central_learner.training.recipe import (
    OptimConfig,
    Photometric,
    PolicyStageRecipe,
    Recipe,
    RecipeError,
    TrainPrefix,
    model_configs,
)
from services.central_learner.training.stage1 import TEXT_TOKENIZER
from shared.vlwa import PolicyBatch, PolicyInfo, VLWAPolicy
from shared.vlwa.action_space import ActionSpace
from shared.vlwa.checkpoint import load_component
from shared.vlwa.config import PolicyConfig, differences, to_dict
from shared.vlwa.text import TextTokenizer

Stage = Literal["stage2", "stage3"]


def stage_dir(run_dir: Path, stage: str) -> Path:
    return Path(run_dir) / stage


def policy_dir(run_dir: Path, stage: Stage) -> Path:
    return stage_dir(run_dir, stage) / "policy"


def draw(
    batch: PolicyBatch, size: int, shift: int, rng: np.random.Generator, jitter: Photometric | None = None
) -> PolicyBatch:
    """One mini-batch as stages 2-3 draw it: `size` samples uniformly with replacement, every view shifted
    at random by up to `shift` pixels, then photometrically jittered."""
    sub = batch[torch.from_numpy(rng.integers(len(batch), size=size))]
    if not shift and (jitter is None or jitter.off):
        return sub
    images = random_shift(sub.obs.images, shift, rng)
    if jitter is not None:
        images = photometric(images, jitter, rng)
    return dataclasses.replace(sub, obs=dataclasses.replace(sub.obs, images=images))


def train_policy(
    policy: VLWAPolicy,
    batch: PolicyBatch,
    optim: OptimConfig,
    state_dir: Path,
    *,
    seed: int,
    name: str,
    shift: int = 0,
    jitter: Photometric | None = None,
    progress: bool = True,
) -> LoopResult:
    """Optimise the VLM and the expert on uniformly drawn mini-batches of `batch` (in place), every view
    shifted at random by up to `shift` pixels and jittered by `jitter`."""

    def step(rng: np.random.Generator, generator: torch.Generator) -> tuple[torch.Tensor, dict[str, float]]:
        return policy.loss(draw(batch, optim.batch_size, shift, rng, jitter), generator)

    loop = TrainLoop(name, {"policy": policy.model}, policy.trainable_parameters(), optim, state_dir, seed, progress)
    result = loop.run(step)
    policy.model.eval()
    return result


def _initial_policy(recipe: Recipe, stage: Stage, run_dir: Path, data: Collected) -> VLWAPolicy:
    if stage == "stage3" and recipe.stage2 is not None:
        parent = policy_dir(run_dir, "stage2")
        if not (parent / "manifest.json").is_file():
            raise FileNotFoundError(f"stage 3 starts from the stage-2 policy, but {parent} has none: run stage2 first")
        return VLWAPolicy.load(parent)
    _, _, wm_config, config = model_configs(recipe)
    wm, text = None, None
    if wm_config is not None:
        stage1 = stage_dir(run_dir, "stage1")
        if not (stage1 / "wm" / "manifest.json").is_file():
            raise FileNotFoundError(f"{stage} needs the stage-1 LAC-WM, but {stage1 / 'wm'} has none: run stage1 first")
        module, _ = load_component(stage1 / "wm", "wm")
        wm = module  # type: ignore[assignment]
        text = TextTokenizer.load(stage1 / TEXT_TOKENIZER)
    return fresh_policy(config, data, wm=wm, seed=recipe.seed, version=f"{recipe.name}/{stage}-init", text=text)


def condition_on_prefixes(policy: VLWAPolicy, prefix: TrainPrefix) -> None:
    """From here on the expert trains with clean prefixes, and the saved policy serves prefixes that way.
    A stage setting, not a model one: the network is the same, only what it is trained (and asked) to do."""
    expert = dataclasses.replace(
        policy.config.expert, train_prefix_delay=prefix.max_delay, train_prefix_prob=prefix.prob
    )
    policy.config = dataclasses.replace(policy.config, expert=expert)
    policy.model.expert.config = expert


def _check_same_model(config: PolicyConfig, start: Path) -> None:
    """A stage continues the network in `start` (its own init or the stage-2 policy), so a model setting that
    differs from it would be silently ignored: refuse, naming every such field."""
    diffs = differences(VLWAPolicy.load(start).config, config)
    if diffs:
        listed = "; ".join(f"model.policy.{path}: {old!r} there, {new!r} here" for path, old, new in diffs)
        raise RecipeError(
            f"this stage continues the policy in {start}, whose model differs from the recipe's ({listed}): "
            "give it the model settings that policy was trained with"
        )


def run_policy_stage(recipe: Recipe, stage: Stage, run_dir: Path, progress: bool = True) -> dict[str, Any]:
    """Train one stage end to end (resuming where a previous run stopped); returns its manifest."""
    cfg: PolicyStageRecipe | None = getattr(recipe, stage)
    if cfg is None:
        raise ValueError(f"recipe {recipe.name} has no {stage}")
    out = stage_dir(run_dir, stage)
    out.mkdir(parents=True, exist_ok=True)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    refs = select_episodes(recipe.data, cfg.data)
    init_dir = out / "init"
    _, _, _, config = model_configs(recipe)
    parent = policy_dir(run_dir, "stage2") if stage == "stage3" and recipe.stage2 is not None else None
    for start in (init_dir, parent):
        if start is not None and (start / "manifest.json").is_file():
            _check_same_model(config, start)
            break
    horizon, image_size = config.expert.horizon, config.vlm.vision.image_size
    data = collect(
        refs,
        ActionSpace(config.action_space),
        horizon=horizon,
        image_size=image_size,
        stride=cfg.data.step_stride,
        vqa_per_episode=cfg.vqa_per_episode,
        seed=recipe.seed,
        progress=progress,
    )
    if (init_dir / "manifest.json").is_file():
        policy = VLWAPolicy.load(init_dir)
    else:
        policy = _initial_policy(recipe, stage, run_dir, data)
        policy.save(init_dir)
    if cfg.train_prefix is not None:
        condition_on_prefixes(policy, cfg.train_prefix)
    parent_version = policy.info.version
    digest = data_hash(recipe.data, refs)
    summary_data = {**data.summary(), "dataset_hash": digest}
    samples = data.samples
    del data  # the raw samples hold every image a second time; only the batch is needed from here on
    order = np.random.default_rng(recipe.seed).permutation(len(samples))
    batch = thin_fast(to_batch(policy, [samples[i] for i in order], progress=progress), cfg.fast_fraction, recipe.seed)
    del samples, order
    prep_wall, prep_cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    result = train_policy(
        policy,
        batch,
        cfg.optim,
        out / "train_state",
        seed=recipe.seed,
        name=f"{recipe.name} {stage}",
        shift=cfg.shift_augment,
        jitter=cfg.photometric,
        progress=progress,
    )
    policy.info = PolicyInfo(f"{recipe.name}/{stage}", parent_version, summary_data)
    policy.save(out / "policy")
    plot_curves({stage: result.history}, out / "loss.png", f"{recipe.name} {stage}")
    manifest = {
        "stage": stage,
        "recipe": recipe.name,
        "config": {"stage": cfg.model_dump(mode="json"), "policy": json.loads(json.dumps(to_dict(policy.config)))},
        "data_manifest_hash": digest,
        "data": summary_data,
        "metrics": summary(result.history),
        "steps": len(result.history),
        "resumed_from_step": result.resumed_from,
        "seconds": {
            "prepare_wall": prep_wall,
            "prepare_cpu": prep_cpu,
            "train_wall": result.wall_s,
            "train_cpu": result.cpu_s,
        },
        "torch_threads": torch.get_num_threads(),
        "load_average": os.getloadavg(),
        "policy": str(out / "policy"),
        "parent_version": parent_version,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1))
    return manifest
