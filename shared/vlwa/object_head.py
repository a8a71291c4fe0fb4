"""The object-offset head: where the current subtask's object is relative to the hand, read from U_t.

A learned query attends over the VLM's tokens and an MLP regresses the offset (the object to pick, or
after the pick-up its destination, minus the tool; head-camera frame; in units of `OFFSET_SCALE`).
Trained with simulator ground truth next to the flow-matching loss (`PolicyConfig.lambda_object`), it
gives the vision encoder a dense localisation signal: the flow-matching loss alone left the first
chunk of a stage-3 policy 7 cm off on its own training layouts after 2500 steps, while this
regression alone localised the object to 0.5 cm on them (1.75 cm held out) in 1000 steps of the same
encoder; with the head, a two-task stage-3 probe's seen PnP-Easy rose from 27.5 to 63.75.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

OFFSET_SCALE = 0.1
"""Metres per unit of the regression target: offsets of a pick are mostly within +-0.3 m."""


class ObjectHead(nn.Module):
    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.query = nn.Parameter(torch.randn(1, 1, dim) * 0.02)
        self.attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.mlp = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, dim), nn.GELU(), nn.Linear(dim, 3))

    def forward(self, U: Tensor, valid: Tensor) -> Tensor:
        """U_t (B, L, d), validity (B, L) -> offsets (B, 3) in metres."""
        pooled, _ = self.attn(self.query.expand(len(U), -1, -1), U, U, key_padding_mask=~valid, need_weights=False)
        return self.mlp(pooled[:, 0]) * OFFSET_SCALE

    def loss(self, U: Tensor, valid: Tensor, offset: Tensor) -> Tensor:
        """Mean squared error in units of OFFSET_SCALE."""
        return ((self(U, valid) - offset) / OFFSET_SCALE).pow(2).sum(-1).mean()
