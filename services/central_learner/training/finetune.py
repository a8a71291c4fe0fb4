"""The outer loop's fine-tuning with the stage-3 trainer: ``finetune(base_dir, training_set, out_dir) -> out_dir``.

Plugs into `services.central_learner.outer_loop.OuterLoop(finetune=Stage3Finetune(...))` in place of
the default DDP update. The base policy keeps its tokenizers and normaliser; every drawn step becomes a
chunk sample (the same builder as stage 3, `samples.chunk_sample`), each drawn episode adds
`vqa_per_episode` VQA samples, and `train_policy` runs the stage-3 objective for `optim.steps` steps.
The loop's state lives beside the candidate (``<out_dir>.train``) and is removed once the candidate is
saved, so the candidate directory holds the policy only.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.central_learner.dataset import TrainingSet
from services.central_learner.training.policy_data import to_batch
from services.central_learner.training.policy_stage import train_policy
from services.central_learner.training.recipe import OptimConfig
from services.central_learner.training.samples import chunk_sample, vqa_samples
from shared.recording import read_episode
from shared.vlwa import PolicyInfo, TrainSample, VLWAPolicy


@dataclass(frozen=True)
class Stage3Finetune:
    optim: OptimConfig
    vqa_per_episode: int = 2
    seed: int = 0
    progress: bool = False

    def samples(self, policy: VLWAPolicy, training_set: TrainingSet) -> list[TrainSample]:
        H, S = policy.config.expert.horizon, policy.config.vlm.vision.image_size
        by_path: dict[str, list[int]] = {}
        for ref in training_set.samples:
            by_path.setdefault(ref.path, []).append(ref.step)
        rng = np.random.default_rng(self.seed)
        out: list[TrainSample] = []
        for path, steps in sorted(by_path.items()):
            ep = read_episode(Path(path), images=True, depth=False)
            out += [chunk_sample(policy.action_space, ep, t, H, S) for t in steps]
            usable = np.zeros(ep.num_steps, bool)
            usable[sorted(set(steps))] = True
            out += list(vqa_samples(ep, usable, self.vqa_per_episode, S, rng))
        return out

    def __call__(self, base_dir: Path, training_set: TrainingSet, out_dir: Path) -> Path:
        if not training_set.samples:
            raise ValueError("finetune: an empty training set")
        policy = VLWAPolicy.load(base_dir)
        batch = to_batch(policy, self.samples(policy, training_set), progress=self.progress)
        work = out_dir.with_name(f"{out_dir.name}.train")
        shutil.rmtree(work, ignore_errors=True)  # a crashed earlier round's state belongs to another base
        train_policy(
            policy, batch, self.optim, work, seed=self.seed, name="outer-loop finetune", progress=self.progress
        )
        base = policy.info.version
        policy.info = PolicyInfo(f"{base}+finetune", base, training_set.summary.model_dump(mode="json"))
        policy.save(out_dir)
        shutil.rmtree(work, ignore_errors=True)
        return out_dir
