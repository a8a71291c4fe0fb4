"""The stage-2/3 training objective on a `PolicyBatch`: flow matching, FAST, VQA and the object offset."""

from __future__ import annotations

import torch
from torch import Tensor

from shared.vlwa.config import PolicyConfig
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
        if sub.wm_features is not None:
            D, D_valid = sub.wm_features, sub.wm_valid
        else:
            D, D_valid = wm_features(model, sub.obs)
        drop = config.expert.wm_drop
        if D_valid is not None and drop > 0 and model.training:
            D_valid = D_valid & (torch.rand(len(rows), generator=generator) >= drop)[:, None]
        ctx = model.expert.context(
            U[rows], U_valid[rows], state=sub.state, state_mask=sub.state_mask, D=D, D_valid=D_valid,
            offset=model.object_token(U[rows], U_valid[rows]),
        )  # fmt: skip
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
