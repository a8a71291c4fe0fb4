"""The outer loop's update and its guards against forgetting: interpolation, distillation, L2-SP, a frozen VLM."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from services.central_learner.dataset import SampleRef
from services.central_learner.settings import FinetuneConfig
from services.central_learner.update import build_samples, run_update
from shared.vlwa import VLWAPolicy
from shared.vlwa.losses import distillation_loss

STEPS = (0, 6, 12, 18, 24, 30)


def refs(demos: list[Path]) -> list[SampleRef]:
    """The first demonstration as new data (rollouts), the others as post-training data."""
    new = [SampleRef(source="rollouts", path=str(demos[0]), step=t) for t in STEPS]
    old = [SampleRef(source="post_training", path=str(p), step=t) for p in demos[1:] for t in STEPS]
    return new + old


def trainable(policy: VLWAPolicy) -> list[torch.Tensor]:
    return [p.detach().clone() for p in policy.trainable_parameters()]


def updated(base: Path, demos: list[Path], **config: object) -> VLWAPolicy:
    policy = VLWAPolicy.load(base)
    run_update(policy, refs(demos), FinetuneConfig(**{"steps": 6, "batch_size": 4, "lr": 1e-3, **config}))
    return policy


def test_merge_puts_the_candidate_on_the_line_between_base_and_update(base_policy: Path, demos: list[Path]) -> None:
    theta0 = trainable(VLWAPolicy.load(base_policy))
    theta1 = trainable(updated(base_policy, demos))
    half = trainable(updated(base_policy, demos, merge=0.25))
    moved = [not torch.equal(a, b) for a, b in zip(theta0, theta1, strict=True)]
    assert sum(moved) > len(moved) // 2  # the update changed most tensors
    for a, b, m in zip(theta0, theta1, half, strict=True):
        torch.testing.assert_close(m, a + 0.25 * (b - a), rtol=1e-5, atol=1e-6)


def test_distillation_is_zero_against_itself_and_positive_against_another_policy(
    base_policy: Path, demos: list[Path]
) -> None:
    policy = VLWAPolicy.load(base_policy)
    batch = policy.precompute_wm_features(policy.prepare(build_samples(policy, refs(demos)[6:])))
    same = distillation_loss(policy.model, VLWAPolicy.load(base_policy).model, policy.config, batch)
    other = distillation_loss(policy.model, updated(base_policy, demos).model, policy.config, batch)
    assert float(same) == 0.0 and float(other) > 0.0


def test_the_anchor_keeps_the_post_training_behaviour_closer_to_the_base(base_policy: Path, demos: list[Path]) -> None:
    base = VLWAPolicy.load(base_policy)
    old = base.precompute_wm_features(base.prepare(build_samples(base, refs(demos)[6:])))

    def drift(policy: VLWAPolicy) -> float:
        g = torch.Generator().manual_seed(3)
        return float(distillation_loss(policy.model, base.model, base.config, old, g))

    plain, anchored = updated(base_policy, demos, steps=12), updated(base_policy, demos, steps=12, anchor=10.0)
    print(f"post-training drift from the base: plain {drift(plain):.4f}, anchored {drift(anchored):.4f}")
    assert drift(anchored) < 0.5 * drift(plain)


def test_an_anchored_update_needs_new_data(base_policy: Path, demos: list[Path]) -> None:
    only_old = [r for r in refs(demos) if r.source == "post_training"]
    with pytest.raises(ValueError, match="nothing to learn"):
        run_update(VLWAPolicy.load(base_policy), only_old, FinetuneConfig(steps=1, anchor=1.0))


def test_an_expert_only_update_keeps_the_vlm_exactly_and_moves_the_expert(base_policy: Path, demos: list[Path]) -> None:
    base, policy = VLWAPolicy.load(base_policy), updated(base_policy, demos, trainable="expert")
    for (name, p), p0 in zip(policy.model.vlm.named_parameters(), base.model.vlm.parameters(), strict=True):
        assert torch.equal(p, p0), name
    pairs = zip(policy.model.expert.parameters(), base.model.expert.parameters(), strict=True)
    moved = [not torch.equal(p, p0) for p, p0 in pairs]
    assert sum(moved) > len(moved) // 2
    assert all(p.requires_grad for p in policy.trainable_parameters())  # handed back trainable


def test_l2_to_the_base_keeps_the_weights_closer(base_policy: Path, demos: list[Path]) -> None:
    theta0 = trainable(VLWAPolicy.load(base_policy))

    def distance(policy: VLWAPolicy) -> float:
        return float(sum(((p - p0) ** 2).sum() for p, p0 in zip(trainable(policy), theta0, strict=True)))

    plain, held = updated(base_policy, demos, steps=12), updated(base_policy, demos, steps=12, l2_base=100.0)
    print(f"squared weight distance to the base: plain {distance(plain):.4g}, L2-SP {distance(held):.4g}")
    assert 0 < distance(held) < 0.5 * distance(plain)
