"""Transformer building blocks shared by the VLWA components.

One block type serves every transformer here. Its attention optionally takes a *prefix*: keys and
values of a fixed context (the action expert's C_t, a decoder's memory) computed once by a
`PrefixKV` projection and concatenated in front of the block's own keys. That is what lets the
expert cache the context across Euler steps.

Masks are boolean, True = may attend (or additive floats, see `additive_mask`), broadcastable to
(B, heads, L_query, L_key).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as nnf
from torch import Tensor, nn

KV = tuple[Tensor, Tensor]


@dataclass(frozen=True)
class KVBuffer:
    """Key and value buffers (B, heads, L_prefix + L, head_dim) whose first `prefix_len` positions hold a
    fixed context's keys and values. An attention call given one writes its own keys and values into
    the tail and attends over the whole buffer, so a context reused across many calls (the expert's
    Euler steps) is copied once instead of concatenated on every call (a sixth of a step at batch 16).
    Inference only: each call overwrites what the previous one wrote."""

    k: Tensor
    v: Tensor
    prefix_len: int

    @staticmethod
    def around(prefix: KV, length: int) -> KVBuffer:
        """Buffers for `prefix` (B, heads, L_prefix, head_dim) followed by `length` own positions."""
        pk, pv = prefix
        B, h, n, dh = pk.shape
        k, v = pk.new_empty(B, h, n + length, dh), pv.new_empty(B, h, n + length, dh)
        k[:, :, :n], v[:, :, :n] = pk, pv
        return KVBuffer(k, v, n)


def _split_heads(x: Tensor, heads: int) -> Tensor:
    B, L, D = x.shape
    return x.view(B, L, heads, D // heads).transpose(1, 2)


class Attention(nn.Module):
    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"attention: dim {dim} not divisible by heads {heads}")
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: Tensor, mask: Tensor | None = None, prefix: KV | KVBuffer | None = None) -> Tensor:
        B, L, D = x.shape
        q, k, v = self.qkv(x).view(B, L, 3, self.heads, D // self.heads).permute(2, 0, 3, 1, 4).unbind(0)
        if isinstance(prefix, KVBuffer):
            prefix.k[:, :, prefix.prefix_len :] = k
            prefix.v[:, :, prefix.prefix_len :] = v
            k, v = prefix.k, prefix.v
        elif prefix is not None:
            k = torch.cat([prefix[0], k], dim=2)
            v = torch.cat([prefix[1], v], dim=2)
        out = nnf.scaled_dot_product_attention(q, k, v, attn_mask=mask)
        return self.proj(out.transpose(1, 2).reshape(B, L, D))


class Block(nn.Module):
    """Pre-LayerNorm transformer block: x + Attn(LN x [; prefix]) then x + MLP(LN x)."""

    def __init__(self, dim: int, heads: int, mlp_ratio: int = 4) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = Attention(dim, heads)
        self.norm2 = nn.LayerNorm(dim)
        # SiLU rather than GELU: same quality at this size, and erf is slow on CPU for small tensors.
        self.mlp = nn.Sequential(nn.Linear(dim, mlp_ratio * dim), nn.SiLU(), nn.Linear(mlp_ratio * dim, dim))

    def forward(self, x: Tensor, mask: Tensor | None = None, prefix: KV | KVBuffer | None = None) -> Tensor:
        x = x + self.attn(self.norm1(x), mask, prefix)
        return x + self.mlp(self.norm2(x))


class PrefixKV(nn.Module):
    """Keys and values of a fixed context for one `Block` (LayerNorm + one projection, heads split)."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.norm = nn.LayerNorm(dim)
        self.kv = nn.Linear(dim, 2 * dim)

    def forward(self, context: Tensor) -> KV:
        k, v = self.kv(self.norm(context)).chunk(2, dim=-1)
        return _split_heads(k.contiguous(), self.heads), _split_heads(v.contiguous(), self.heads)


def compact(x: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
    """Drop the token positions (dim 1) that no row of the batch may attend to.

    Masked positions get exactly zero attention weight, so removing them changes no valid output; it
    only saves work (absent views, text padding). x: (B, L, ...), valid: (B, L) bool.
    """
    keep = valid.any(0)
    if bool(keep.all()):
        return x, valid
    return x[:, keep], valid[:, keep]


def init_convs(module: nn.Module) -> None:
    """He-normal weights and zero biases for every Conv2d in `module`.

    PyTorch's default conv init shrinks the signal by about 3x per layer, so after a 4-layer stem
    the features barely depend on the input and early gradients are tiny; He init keeps the variance.
    """
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
            if m.bias is not None:
                nn.init.zeros_(m.bias)


def key_mask(valid: Tensor) -> Tensor:
    """(B, L_key) bool -> (B, 1, 1, L_key) attention mask."""
    return valid[:, None, None, :]


def additive_mask(mask: Tensor, dtype: torch.dtype = torch.float32) -> Tensor:
    """Boolean attention mask -> additive float mask (0 where allowed, -inf elsewhere).

    Built once where a mask is reused many times (the expert's Euler steps): attention with a float
    mask skips the per-call boolean conversion.
    """
    return torch.zeros(mask.shape, dtype=dtype, device=mask.device).masked_fill(~mask, float("-inf"))


def causal_mask(length: int, device: torch.device | None = None) -> Tensor:
    """(L, L) lower-triangular: position i attends to 0..i."""
    return torch.ones(length, length, dtype=torch.bool, device=device).tril()


def sincos_1d(length: int, dim: int) -> Tensor:
    """(length, dim) sin-cos position code with unit RMS (initialises learned position embeddings).

    Position embeddings here start at the scale of the content they are added to: with the usual
    0.02 init the order of words, or where in a view a token sits, is nearly invisible at first and
    small models trained briefly never recover it.
    """
    half = dim // 2
    freqs = torch.exp(-math.log(1000.0) * torch.arange(half, dtype=torch.float32) / half)
    args = torch.arange(length, dtype=torch.float32)[:, None] * freqs[None]
    return torch.cat([args.sin(), args.cos()], dim=1) * math.sqrt(2.0)


def sincos_2d(grid: int, dim: int) -> Tensor:
    """(grid*grid, dim) 2-D sin-cos position code (half the channels for rows, half for columns), unit RMS."""
    quarter = dim // 4
    freqs = torch.exp(-math.log(100.0) * torch.arange(quarter, dtype=torch.float32) / quarter)
    coords = torch.arange(grid, dtype=torch.float32)
    rows, cols = torch.meshgrid(coords, coords, indexing="ij")

    def code(c: Tensor) -> Tensor:
        args = c.reshape(-1, 1) * freqs[None] * math.pi / 2
        return torch.cat([args.sin(), args.cos()], dim=1)

    table = torch.cat([code(rows), code(cols)], dim=1)
    return table / table.square().mean().sqrt()


def timestep_embedding(t: Tensor, dim: int, max_period: float = 10_000.0) -> Tensor:
    """(B,) flow times in [0, 1] -> (B, dim) sinusoidal features (t is scaled by 1000 first, as DiT)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    args = 1000.0 * t.float()[:, None] * freqs[None]
    return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)


class TimeEmbedding(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim
        self.mlp = nn.Sequential(nn.Linear(dim, dim), nn.SiLU(), nn.Linear(dim, dim))

    def forward(self, t: Tensor) -> Tensor:
        return self.mlp(timestep_embedding(t, self.dim))
