"""The stage-2/3 training objective on a `PolicyBatch` (flow matching, FAST, VQA and the object offset),
and the outer loop's distillation toward a frozen base."""

from __future__ import annotations

import torch
from torch import Tensor

from shared.vlwa.config import PolicyConfig
from shared.vlwa.expert import ExpertContext
from shared.vlwa.flow import interpolate, masked_fm_loss, sample_tau
from shared.vlwa.inputs import wm_features
from shared.vlwa.networks import PolicyModel
from shared.vlwa.policy_io import PolicyBatch


def policy_loss(
    model: PolicyModel, config: PolicyConfig, batch: PolicyBatch, generator: torch.Generator | None = None
) -> tuple[Tensor, dict[str, float]]:
    """l_FM L_FM + l_FAST L_FAST + l_VQA L_VQA (+ l_object L_object with the object-offset head), each
    on the samples that have its supervision; returns the total and each term's value."""
    vlm = model.vlm
    total = torch.zeros(())
    terms: dict[str, float] = {}
    U, U_valid = vlm(batch.obs)
    if bool(batch.has_action.any()):
        rows = batch.has_action.nonzero()[:, 0]
        sub = batch[rows]
        drop = config.expert.wm_drop if model.training else 0.0
        ctx = expert_context(model, U[rows], U_valid[rows], sub, wm_drop=drop, generator=generator)
        fm = model.expert.loss(ctx, sub.action, sub.action_mask, generator)
        total = total + config.lambda_fm * fm
        terms["fm"] = fm.item()
    if bool(batch.has_fast.any()):
        rows = batch.has_fast.nonzero()[:, 0]
        memory, memory_valid = vlm.fast_memory(U[rows], U_valid[rows], batch.state[rows], batch.state_mask[rows])
        fast = vlm.fast.loss(memory, memory_valid, batch.fast_ids[rows], batch.fast_valid[rows])
        total = total + config.lambda_fast * fast
        terms["fast"] = fast.item()
    if bool(batch.has_vqa.any()):
        rows = batch.has_vqa.nonzero()[:, 0]
        vqa = vlm.vqa.loss(U[rows], U_valid[rows], batch.answer_ids[rows], batch.answer_valid[rows])
        total = total + config.lambda_vqa * vqa
        terms["vqa"] = vqa.item()
    head = model.object_head
    if head is not None and bool(batch.has_object.any()):
        rows = batch.has_object.nonzero()[:, 0]
        obj = head.loss(U[rows], U_valid[rows], batch.object_offset[rows])
        total = total + config.lambda_object * obj
        terms["object"] = obj.item()
    terms["total"] = total.item()
    return total, terms


def expert_context(
    model: PolicyModel,
    U: Tensor,
    U_valid: Tensor,
    sub: PolicyBatch,
    *,
    wm_drop: float = 0.0,
    generator: torch.Generator | None = None,
) -> ExpertContext:
    """C_t of `sub`'s samples (U, U_valid: their VLM tokens); D_t dropped per sample with probability `wm_drop`."""
    if sub.wm_features is not None:
        D, D_valid = sub.wm_features, sub.wm_valid
    else:
        D, D_valid = wm_features(model, sub.obs)
    if D_valid is not None and wm_drop > 0:
        D_valid = D_valid & (torch.rand(len(U), generator=generator) >= wm_drop)[:, None]
    return model.expert.context(
        U, U_valid, state=sub.state, state_mask=sub.state_mask, D=D, D_valid=D_valid,
        offset=model.object_token(U, U_valid),
    )  # fmt: skip


def distillation_loss(
    model: PolicyModel,
    teacher: PolicyModel,
    config: PolicyConfig,
    batch: PolicyBatch,
    generator: torch.Generator | None = None,
) -> Tensor:
    """The masked flow-matching distance between `model`'s and `teacher`'s velocities on `batch`'s action
    samples, at the same (x_tau, tau) on the same inputs (x_tau on the path to the recorded chunk).

    Why the teacher's velocity and not the recorded chunk: it holds the student to the base's behaviour
    where the batch is (the post-training tasks), noise-free, instead of refitting noisy demonstrations;
    replaying the demonstrations themselves still let the outer loop forget."""
    rows = batch.has_action.nonzero()[:, 0]
    if len(rows) == 0:
        return torch.zeros(())
    sub = batch[rows]
    eps = torch.randn(sub.action.shape, generator=generator, device=sub.action.device)
    tau = sample_tau(len(rows), generator, sub.action.device, config.expert.tau_schedule)
    x_tau = interpolate(eps, sub.action, tau)
    with torch.no_grad():
        U_t, valid_t = teacher.vlm(sub.obs)
        v_teacher = teacher.expert.velocity(expert_context(teacher, U_t, valid_t, sub), x_tau, tau)
    U, U_valid = model.vlm(sub.obs)
    v = model.expert.velocity(expert_context(model, U, U_valid, sub), x_tau, tau)
    return masked_fm_loss(v, v_teacher, sub.action_mask)
