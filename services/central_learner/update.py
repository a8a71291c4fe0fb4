"""One VLWA update of the outer loop: the stage-3 objective on a drawn `TrainingSet`, data-parallel.

`VLWAPolicy.loss` is the stage-2/3 objective (flow matching + FAST + VQA, each on the samples that
carry it; the LAC-WM stays frozen). Each rank builds the samples of its shard of the set (with stage 3's
sample builder, `training.samples.chunk_sample`), precomputes
the frozen world-model features once, and runs `steps` AdamW steps on `batch_size / world_size` samples
per step. Under DistributedDataParallel the gradients are averaged across ranks before every step, so
every rank applies the same update to the same weights (rank 0's, broadcast when DDP wraps the model).

Guards against forgetting the post-training tasks while the new data is learnt, all off by default:
`FinetuneConfig.anchor` (the set's post-training samples train on `losses.distillation_loss` toward a
frozen copy of the base instead of on their demonstrations), `FinetuneConfig.merge` (the candidate is
interpolated between base and update, as in WiSE-FT), `FinetuneConfig.l2_base` (a penalty on the squared
distance to the base's weights, L2-SP) and `FinetuneConfig.trainable = "expert"` (the VLM, whose
representation tells the tasks apart, stays as it was; only the action expert moves).

This is the central learner's own update; the stage-3 trainer (`services.central_learner.train`) can
replace it through `OuterLoop(finetune=...)`.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from services.central_learner.dataset import SampleRef
from services.central_learner.settings import FinetuneConfig
from services.central_learner.training.loop import lr_at
from services.central_learner.training.recipe import OptimConfig
from services.central_learner.training.samples import chunk_sample
from shared.recording import Episode, read_episode
from shared.vlwa import PolicyBatch, TrainSample, VLWAPolicy
from shared.vlwa.losses import distillation_loss
from shared.vlwa.networks import PolicyModel
from shared.vlwa.observation import Observation


def build_samples(policy: VLWAPolicy, refs: Sequence[SampleRef]) -> list[TrainSample]:
    """Samples for `refs`, reading each episode file once."""
    H, S = policy.config.expert.horizon, policy.config.vlm.vision.image_size
    episodes: dict[str, Episode] = {}
    out = []
    for ref in refs:
        if ref.path not in episodes:
            episodes[ref.path] = read_episode(Path(ref.path), images=True, depth=False)
        out.append(chunk_sample(policy.action_space, episodes[ref.path], ref.step, H, S))
    return out


class _Objective(nn.Module):
    """The loss as a module's forward, so DDP's gradient hooks see every parameter it touches."""

    def __init__(
        self, policy: VLWAPolicy, teacher: PolicyModel | None, config: FinetuneConfig, params: list[nn.Parameter]
    ) -> None:
        super().__init__()
        self.model = policy.model
        self._policy = policy
        self._teacher = (teacher,)  # a tuple: not a submodule, so DDP neither syncs nor trains it
        self._anchor, self._l2 = config.anchor, config.l2_base
        self._params = params
        self._start = [p.detach().clone() for p in params] if config.l2_base > 0 else []

    def forward(self, batch: PolicyBatch, anchored: PolicyBatch | None, generator: torch.Generator) -> Tensor:
        loss = self._policy.loss(batch, generator)[0]
        teacher = self._teacher[0]
        if anchored is not None and teacher is not None:
            loss = loss + self._anchor * distillation_loss(
                self.model, teacher, self._policy.config, anchored, generator
            )
        if self._start:  # L2-SP (Li et al. 2018): stay near the base in weight space
            loss = loss + self._l2 * sum(((p - p0) ** 2).sum() for p, p0 in zip(self._params, self._start, strict=True))
        return loss


@dataclass(frozen=True)
class UpdateResult:
    losses: list[float]
    """this rank's loss at every step"""
    digest: str
    """sha256 of the trainable weights after the update (equal on every rank)"""


def weights_digest(policy: VLWAPolicy) -> str:
    h = hashlib.sha256()
    for name, tensor in sorted(policy.model.state_dict().items()):
        h.update(name.encode())
        h.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def run_update(
    policy: VLWAPolicy,
    refs: Sequence[SampleRef],
    config: FinetuneConfig,
    *,
    rank: int = 0,
    world_size: int = 1,
    device: torch.device | None = None,
) -> UpdateResult:
    """Train `policy` in place on this rank's shard of `refs` (DDP when `world_size` > 1)."""
    if not refs:
        raise ValueError("update: an empty training set")
    anchoring = config.anchor > 0
    learnt = [r for r in refs if not (anchoring and r.source == "post_training")]
    kept = [r for r in refs if anchoring and r.source == "post_training"]
    if not learnt:
        raise ValueError("update: with anchor > 0, a set of post-training samples only has nothing to learn")
    device = device or torch.device("cpu")

    def batch_of(part: list[SampleRef]) -> PolicyBatch:
        shard = part[rank::world_size] or part[:1]
        return policy.precompute_wm_features(policy.prepare(build_samples(policy, shard)))

    batch = batch_of(learnt)
    anchored = batch_of(kept) if kept else None
    base = copy.deepcopy(policy.model).eval().requires_grad_(False) if anchoring or config.merge < 1 else None
    params = trained_parameters(policy, config)
    objective: nn.Module = _Objective(policy, base, config, params).to(device)
    if world_size > 1:
        objective = nn.parallel.DistributedDataParallel(
            objective,
            device_ids=None if device.type == "cpu" else [device],
            find_unused_parameters=True,  # heads without samples this step (FAST, VQA) get no gradient
        )
    optimiser = torch.optim.AdamW(params, lr=config.lr, weight_decay=config.weight_decay)
    schedule = OptimConfig(
        steps=config.steps, batch_size=config.batch_size, lr=config.lr, warmup=config.warmup,
        min_lr_ratio=config.min_lr_ratio,
    )  # fmt: skip
    per_rank = max(1, config.batch_size // world_size)
    rng = np.random.default_rng(config.seed + 7919 * rank)
    generator = torch.Generator().manual_seed(config.seed + rank)
    losses = []
    policy.model.train()
    for step in range(config.steps):
        for group in optimiser.param_groups:
            group["lr"] = lr_at(step, schedule)
        idx = torch.from_numpy(rng.integers(len(batch), size=per_rank))
        kept_batch = None
        if anchored is not None:
            kept_batch = _to(anchored[torch.from_numpy(rng.integers(len(anchored), size=per_rank))], device)
        loss = objective(_to(batch[idx], device), kept_batch, generator)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, config.grad_clip)
        optimiser.step()
        losses.append(float(loss.detach()))
    policy.model.eval()
    for p in policy.trainable_parameters():
        p.requires_grad_(True)  # as it came: a frozen VLM is this update's choice only
    if base is not None and config.merge < 1:
        interpolate_weights(policy.model, base, config.merge)
    return UpdateResult(losses, weights_digest(policy))


def trained_parameters(policy: VLWAPolicy, config: FinetuneConfig) -> list[nn.Parameter]:
    """What the update moves; with ``trainable: expert`` the VLM and its heads keep their weights exactly."""
    if config.trainable == "expert":
        for p in policy.trainable_parameters():
            p.requires_grad_(False)
        return [p.requires_grad_(True) for p in policy.model.expert.parameters()]
    return policy.trainable_parameters()


@torch.no_grad()
def interpolate_weights(model: PolicyModel, base: PolicyModel, alpha: float) -> None:
    """model <- base + alpha (model - base), on every floating-point parameter (the frozen LAC-WM is equal in both)."""
    for p, p0 in zip(model.parameters(), base.parameters(), strict=True):
        if p.is_floating_point():
            p.copy_(p0 + alpha * (p - p0))


def _to(batch: PolicyBatch, device: torch.device) -> PolicyBatch:
    if device.type == "cpu":
        return batch
    moved = {f.name: getattr(batch, f.name) for f in dataclasses.fields(batch)}
    obs = batch.obs
    moved["obs"] = Observation(*(getattr(obs, f.name).to(device) for f in dataclasses.fields(obs)))
    return PolicyBatch(**{k: v.to(device) if isinstance(v, Tensor) else v for k, v in moved.items()})
