"""One resumable optimisation loop, used by every network of every stage.

`TrainLoop.run(step_fn)` runs AdamW with linear warm-up and cosine decay (`lr_at`), gradient clipping,
a tqdm bar, and a checkpoint every `checkpoint_every` steps and at the end. A checkpoint is a directory:

- ``state.safetensors``: the modules' state dicts (``module.<name>.<key>``), AdamW's per-parameter
  state (``optim.<index>.<key>``) and the torch generator's state (``rng.torch``);
- ``state.json``: step, AdamW's hyper-parameters, the numpy generator's state, the loss history and
  the accumulated wall and CPU seconds.

Batches are drawn from the numpy generator and noise from the torch generator handed to `step_fn`, both
saved, so a run stopped and resumed from a checkpoint ends in exactly the weights of a run that never
stopped (tested). Running a finished loop again does nothing.

With `OptimConfig.ema` > 0 the loop also keeps an exponential moving average of every module's
parameters (torch's `AveragedModel`, saved as ``ema.<name>.<key>``) and, when the run ends, leaves the
averaged parameters in the modules: flow-matching policies trained on small data swing from one
checkpoint to the next, and the average is the usual remedy (Diffusion Policy evaluates its EMA weights).
The decay warms up as min(ema, (1 + n) / (10 + n)) so the first, random weights fade quickly.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch import Tensor, nn
from torch.optim.swa_utils import AveragedModel
from tqdm import tqdm

from services.central_learner.training.recipe import OptimConfig

StepFn = Callable[[np.random.Generator, torch.Generator], tuple[Tensor, Mapping[str, float]]]
STATE_TENSORS = "state.safetensors"
STATE_JSON = "state.json"


def lr_at(step: int, cfg: OptimConfig) -> float:
    """Learning rate of optimiser step `step` (0-based): linear warm-up, then cosine to lr * min_lr_ratio."""
    if cfg.warmup and step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    span = max(1, cfg.steps - cfg.warmup)
    progress = min(1.0, (step - cfg.warmup) / span)
    return cfg.lr * (cfg.min_lr_ratio + (1 - cfg.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * progress)))


def ema_update(decay: float) -> Callable[[list[Tensor], list[Tensor], Tensor | int], None]:
    """`AveragedModel`'s multi_avg_fn for an exponential moving average whose decay warms up."""

    def update(averaged: list[Tensor], current: list[Tensor], num_averaged: Tensor | int) -> None:
        n = float(num_averaged)
        weight = 1.0 - min(decay, (1.0 + n) / (10.0 + n))
        for a, c in zip(averaged, current, strict=True):
            a.lerp_(c, weight)

    return update


@dataclass
class LoopResult:
    history: list[dict[str, float]]
    wall_s: float
    cpu_s: float
    resumed_from: int


@dataclass
class TrainLoop:
    name: str
    modules: Mapping[str, nn.Module]
    params: list[nn.Parameter]
    cfg: OptimConfig
    state_dir: Path
    seed: int
    progress: bool = True
    history: list[dict[str, float]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.optimizer = torch.optim.AdamW(self.params, lr=self.cfg.lr, weight_decay=self.cfg.weight_decay)
        self.rng = np.random.default_rng(self.seed)
        self.generator = torch.Generator().manual_seed(self.seed)
        self.step = 0
        self._wall = 0.0
        self._cpu = 0.0
        self.averages = (
            {
                name: AveragedModel(module, multi_avg_fn=ema_update(self.cfg.ema), use_buffers=False)
                for name, module in self.modules.items()
            }
            if self.cfg.ema
            else {}
        )

    # ----- checkpoints --------------------------------------------------------------------------

    def save(self) -> None:
        tensors: dict[str, Tensor] = {}
        for name, module in self.modules.items():
            for key, value in module.state_dict().items():
                tensors[f"module.{name}.{key}"] = value.detach().contiguous()
        for name, averaged in self.averages.items():
            for key, value in averaged.state_dict().items():
                tensors[f"ema.{name}.{key}"] = value.detach().contiguous()
        opt = self.optimizer.state_dict()
        for index, entry in opt["state"].items():
            for key, value in entry.items():
                tensors[f"optim.{index}.{key}"] = torch.as_tensor(value).contiguous()
        tensors["rng.torch"] = self.generator.get_state()
        meta = {
            "name": self.name,
            "step": self.step,
            "param_groups": opt["param_groups"],
            "numpy_rng": self.rng.bit_generator.state,
            "history": self.history,
            "wall_s": self._wall,
            "cpu_s": self._cpu,
            "config": self.cfg.model_dump(),
        }
        self.state_dir.mkdir(parents=True, exist_ok=True)
        # Write both files beside the old ones, then rename: a kill mid-save keeps the previous checkpoint.
        tmp_t, tmp_j = self.state_dir / f".{STATE_TENSORS}.tmp", self.state_dir / f".{STATE_JSON}.tmp"
        save_file(tensors, str(tmp_t))
        tmp_j.write_text(json.dumps(meta))
        tmp_t.replace(self.state_dir / STATE_TENSORS)
        tmp_j.replace(self.state_dir / STATE_JSON)

    def load(self) -> bool:
        """Restore the last checkpoint in `state_dir`; False when there is none."""
        path_j = self.state_dir / STATE_JSON
        if not path_j.is_file():
            return False
        meta = json.loads(path_j.read_text())
        if meta["config"] != self.cfg.model_dump():
            raise ValueError(
                f"{self.state_dir}: checkpoint of {meta['name']} was made with another optimiser config; "
                "remove it or restore the config to resume"
            )
        tensors = load_file(str(self.state_dir / STATE_TENSORS))
        for name, module in self.modules.items():
            prefix = f"module.{name}."
            module.load_state_dict({k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)})
        for name, averaged in self.averages.items():
            prefix = f"ema.{name}."
            averaged.load_state_dict({k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)})
        state: dict[int, dict[str, Tensor]] = {}
        for key, value in tensors.items():
            if key.startswith("optim."):
                _, index, name = key.split(".", 2)
                state.setdefault(int(index), {})[name] = value
        self.optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
        self.generator.set_state(tensors["rng.torch"])
        self.rng.bit_generator.state = meta["numpy_rng"]
        self.step = int(meta["step"])
        self.history = list(meta["history"])
        self._wall, self._cpu = float(meta["wall_s"]), float(meta["cpu_s"])
        return True

    # ----- training -----------------------------------------------------------------------------

    def run(self, step_fn: StepFn, on_checkpoint: Callable[[TrainLoop], None] | None = None) -> LoopResult:
        resumed = self.step if self.load() else 0
        for module in self.modules.values():
            module.train()
        bar = tqdm(
            total=self.cfg.steps, initial=self.step, desc=self.name, disable=not self.progress, dynamic_ncols=True
        )
        wall0, cpu0 = time.perf_counter(), time.process_time()
        try:
            while self.step < self.cfg.steps:
                lr = lr_at(self.step, self.cfg)
                for group in self.optimizer.param_groups:
                    group["lr"] = lr
                loss, terms = step_fn(self.rng, self.generator)
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                grad = float(torch.nn.utils.clip_grad_norm_(self.params, self.cfg.grad_clip))
                self.optimizer.step()
                for name, averaged in self.averages.items():
                    averaged.update_parameters(self.modules[name])
                self.step += 1
                value = float(loss.detach())
                self.history.append({"step": self.step, "loss": value, "lr": lr, "grad_norm": grad, **terms})
                bar.update(1)
                bar.set_postfix(loss=f"{value:.4f}")
                if self.step % self.cfg.checkpoint_every == 0 or self.step == self.cfg.steps:
                    self._wall += time.perf_counter() - wall0
                    self._cpu += time.process_time() - cpu0
                    wall0, cpu0 = time.perf_counter(), time.process_time()
                    self.save()
                    if on_checkpoint is not None:
                        on_checkpoint(self)
        finally:
            bar.close()
            for module in self.modules.values():
                module.eval()
        if self.cfg.steps == 0:
            self.save()
        self._use_averages()
        return LoopResult(self.history, self._wall, self._cpu, resumed)

    def _use_averages(self) -> None:
        """Put the moving average into the modules (the checkpoint keeps the raw weights to resume from)."""
        with torch.no_grad():
            for name, averaged in self.averages.items():
                if int(averaged.n_averaged) == 0:
                    continue
                for raw, mean in zip(self.modules[name].parameters(), averaged.module.parameters(), strict=True):
                    raw.copy_(mean)


def summary(history: list[dict[str, Any]], last: int = 50) -> dict[str, float]:
    """Mean of every logged term over the last `last` steps (what a stage manifest records)."""
    tail = history[-last:]
    if not tail:
        return {}
    keys = [k for k in tail[-1] if k != "step"]
    return {k: float(np.mean([h[k] for h in tail if k in h])) for k in keys}
