"""The CPU cost of one training step of a recipe's policy stage, in all and per loss term, on this host.

    .venv/bin/python benchmarks/policy_train_step.py [--config configs/fit.yaml] [--stage stage3] [--steps 20]

Prints the machine's matmul throughput (one thread), the median process time of a whole step (loss,
backward, gradient clipping, AdamW, as `TrainLoop` runs it) on mini-batches drawn as the stage draws them,
the marginal cost of each loss term (the step without it, subtracted from the whole step), the VLM's
forward and backward alone and its vision encoder's, the optimiser's share, and what the stage's steps
then cost here. A recipe's CPU-minute budget is a property of the host as much as of the recipe (two
hosts measured here differed by a quarter per step): this prints the figures that tell two hosts apart.

Needs the recipe's data (`train data --config ...`); reads every `--every`-th episode of the stage's
selection, so the mix of chunk and VQA samples is the stage's own. The networks are freshly initialised
around an untrained LAC-WM: D_t is precomputed once, as in training, and no cost depends on the weights.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from policy_forward import matmul_gflops

from services.central_learner.training.episodes import select_episodes
from services.central_learner.training.policy_data import collect, fresh_policy, thin_fast, to_batch
from services.central_learner.training.policy_stage import draw
from services.central_learner.training.recipe import load_recipe, model_configs
from shared.vlwa import PolicyBatch, VLWAPolicy
from shared.vlwa.action_space import ActionSpace
from shared.vlwa.wm import LACWM

Stage = Literal["stage2", "stage3"]


def without(batch: PolicyBatch, term: str) -> PolicyBatch:
    """The batch with one loss term's supervision removed (its rows stay: the VLM still sees them)."""
    off = {
        "flow matching": {"has_action": torch.zeros_like(batch.has_action)},
        "FAST": {"has_fast": torch.zeros_like(batch.has_fast)},
        "VQA": {"has_vqa": torch.zeros_like(batch.has_vqa), "answer_valid": torch.zeros_like(batch.answer_valid)},
        "object head": {"has_object": torch.zeros_like(batch.has_object)},
    }[term]
    return dataclasses.replace(batch, **off)


class Stepper:
    """One optimiser step as `TrainLoop.run` takes it, timed in process (CPU) seconds."""

    def __init__(self, policy: VLWAPolicy, grad_clip: float, lr: float, weight_decay: float) -> None:
        self.policy = policy
        self.params = policy.trainable_parameters()
        self.optimizer = torch.optim.AdamW(self.params, lr=lr, weight_decay=weight_decay)
        self.grad_clip = grad_clip
        self.generator = torch.Generator().manual_seed(0)

    def step(self, loss_fn: Callable[[PolicyBatch], torch.Tensor], batch: PolicyBatch) -> tuple[float, float]:
        """(whole step, clip + AdamW) in CPU seconds."""
        t0 = time.process_time()
        loss = loss_fn(batch)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        t1 = time.process_time()
        torch.nn.utils.clip_grad_norm_(self.params, self.grad_clip)
        self.optimizer.step()
        t2 = time.process_time()
        return t2 - t0, t2 - t1

    def policy_loss(self, batch: PolicyBatch) -> torch.Tensor:
        return self.policy.loss(batch, self.generator)[0]

    def vision_only(self, batch: PolicyBatch) -> torch.Tensor:
        tokens, valid = self.policy.model.vlm.vision(batch.obs.images, batch.obs.present)
        return (tokens.square().mean(-1) * valid).sum() / valid.sum()

    def vlm_only(self, batch: PolicyBatch) -> torch.Tensor:
        U, valid = self.policy.model.vlm(batch.obs)
        return (U.square().mean(-1) * valid).sum() / valid.sum()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--config", type=Path, default=Path("configs/fit.yaml"))
    p.add_argument("--stage", choices=("stage2", "stage3"), default="stage3")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--steps", type=int, default=20, help="timed steps per measurement (after 3 warm-up steps)")
    p.add_argument("--every", type=int, default=8, help="read every N-th episode of the stage's selection")
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    stage: Stage = a.stage
    recipe = load_recipe(a.config, a.overrides)
    cfg = getattr(recipe, stage)
    if cfg is None:
        raise SystemExit(f"{a.config}: the recipe has no {stage}")
    _, _, wm_config, config = model_configs(recipe)
    refs = select_episodes(recipe.data, cfg.data)[:: a.every]
    data = collect(
        refs,
        ActionSpace(config.action_space),
        horizon=config.expert.horizon,
        image_size=config.vlm.vision.image_size,
        stride=cfg.data.step_stride,
        vqa_per_episode=cfg.vqa_per_episode,
        seed=recipe.seed,
        progress=False,
    )
    wm = LACWM(wm_config) if wm_config is not None else None
    policy = fresh_policy(config, data, wm=wm, seed=recipe.seed, version="benchmark")
    batch = thin_fast(to_batch(policy, data.samples, progress=False), cfg.fast_fraction, recipe.seed)
    policy.model.train()
    stepper = Stepper(policy, cfg.optim.grad_clip, cfg.optim.lr, cfg.optim.weight_decay)
    print(
        f"torch {torch.__version__}, threads {torch.get_num_threads()}, cpus {os.cpu_count()}, "
        f"load average {os.getloadavg()[0]:.2f}, matmul {matmul_gflops(1024, 1024, 1024, 20):.1f} GFLOP/s (1024^3)"
    )
    kinds = {k: int(getattr(batch, k).sum()) for k in ("has_action", "has_fast", "has_vqa", "has_object")}
    print(
        f"{recipe.name} {stage}: batch {cfg.optim.batch_size}, {len(batch)} samples from {len(refs)} episodes "
        f"(every {a.every}th), " + ", ".join(f"{k} {v}" for k, v in kinds.items())
    )

    Edit = Callable[[PolicyBatch], PolicyBatch]

    def measure(loss_fn: Callable[[PolicyBatch], torch.Tensor], edit: Edit) -> dict[str, float]:
        rng = np.random.default_rng(0)  # every measurement draws the same mini-batches
        whole, optim = [], []
        for i in range(3 + a.steps):
            sub = draw(batch, cfg.optim.batch_size, cfg.shift_augment, rng, cfg.photometric)
            w, o = stepper.step(loss_fn, edit(sub))
            if i >= 3:
                whole.append(w)
                optim.append(o)
        return {"median": float(np.median(whole)), "p10": float(np.percentile(whole, 10)),
                "p90": float(np.percentile(whole, 90)), "optim": float(np.median(optim))}  # fmt: skip

    full = measure(stepper.policy_loss, lambda b: b)
    ms = 1e3
    print(
        f"whole step (loss, backward, clip, AdamW): median {full['median'] * ms:.1f} ms "
        f"(p10 {full['p10'] * ms:.1f}, p90 {full['p90'] * ms:.1f}); clip + AdamW {full['optim'] * ms:.1f} ms"
    )
    for term in ("flow matching", "FAST", "VQA", "object head"):
        rest = measure(stepper.policy_loss, lambda b, term=term: without(b, term))
        extra = (full["median"] - rest["median"]) * ms
        print(f"  {term}: {extra:+.1f} ms (the step without it: {rest['median'] * ms:.1f})")
    vlm = measure(stepper.vlm_only, lambda b: b)
    print(f"  the VLM's forward and backward alone (with clip + AdamW): {vlm['median'] * ms:.1f} ms")
    vision = measure(stepper.vision_only, lambda b: b)
    print(f"  of which the vision encoder (conv stem, tokens; with clip + AdamW): {vision['median'] * ms:.1f} ms")
    total = cfg.optim.steps * full["median"]
    print(
        f"{cfg.optim.steps} steps of {stage}: {total:.0f} CPU-s ({total / 60:.1f} min) at this median, "
        "plus the stage's sample preparation"
    )


if __name__ == "__main__":
    main()
