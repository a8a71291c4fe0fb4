"""VLM: vision encoder over the multi-view observation + text encoder -> semantic tokens U_t.

U_t (B, L_V, d) = a transformer over [visual tokens of the 3 views | instruction tokens], with
absent views and text padding masked out. Two autoregressive heads read U_t:
- VQA: answers generated token by token over the text vocabulary (the question is the VLM's text
  input). Autoregressive rather than a classifier so any answer the question generator produces
  (object names, colours, "left of", "yes", subtask names) is expressible without a fixed answer set.
- FAST: the FAST tokens of the normalised canonical action chunk (see `fast.py`), with the
  normalised proprio state as one extra memory token (absolute joint targets are not predictable
  from pixels alone). Its gradient shapes U_t with action-aware supervision.
Both are `TokenDecoder`s: causal self-attention with U_t as an attention prefix.
"""

from __future__ import annotations

import torch
import torch.nn.functional as nnf
from torch import Tensor, nn

from shared.core.canonical import CANONICAL_DIM
from shared.vlwa.config import DecoderConfig, VLMConfig
from shared.vlwa.layers import Block, PrefixKV, causal_mask, compact, key_mask, sincos_1d
from shared.vlwa.observation import Observation, VisionEncoder
from shared.vlwa.text import BOS_ID, EOS_ID, PAD_ID, TextEncoder


class TokenDecoder(nn.Module):
    """Causal decoder over a vocabulary whose every block also attends to a memory (prefix keys/values)."""

    def __init__(self, config: DecoderConfig, memory_dim: int) -> None:
        super().__init__()
        self.config = config
        d = config.dim
        self.embed = nn.Embedding(config.vocab_size, d)
        self.pos = nn.Parameter(sincos_1d(config.max_len, d))
        self.memory_proj = nn.Linear(memory_dim, d) if memory_dim != d else nn.Identity()
        self.memory_kv = nn.ModuleList(PrefixKV(d, config.heads) for _ in range(config.layers))
        self.blocks = nn.ModuleList(Block(d, config.heads) for _ in range(config.layers))
        self.norm = nn.LayerNorm(d)
        self.head = nn.Linear(d, config.vocab_size)

    def logits(self, memory: Tensor, memory_valid: Tensor, inputs: Tensor) -> Tensor:
        """memory (B, M, memory_dim), inputs (B, L) ids -> next-token logits (B, L, vocab)."""
        B, L = inputs.shape
        if self.config.max_len < L:
            raise ValueError(f"decoder: {L} tokens > max_len {self.config.max_len}")
        mem = self.memory_proj(memory)
        x = self.embed(inputs) + self.pos[:L]
        mask = torch.cat(
            [key_mask(memory_valid).expand(B, 1, L, -1), causal_mask(L, inputs.device).expand(B, 1, L, L)], dim=-1
        )
        for kv, block in zip(self.memory_kv, self.blocks, strict=True):
            x = block(x, mask, kv(mem))
        return self.head(self.norm(x))

    def loss(self, memory: Tensor, memory_valid: Tensor, targets: Tensor, target_valid: Tensor) -> Tensor:
        """Teacher-forced cross-entropy over valid target tokens; targets (B, L) end with [EOS]."""
        inputs = torch.cat([torch.full_like(targets[:, :1], BOS_ID), targets[:, :-1]], dim=1)
        logits = self.logits(memory, memory_valid, inputs)
        ce = nnf.cross_entropy(logits.transpose(1, 2), targets, reduction="none")
        w = target_valid.float()
        return (ce * w).sum() / w.sum().clamp_min(1.0)

    @torch.no_grad()
    def generate(self, memory: Tensor, memory_valid: Tensor, max_len: int | None = None) -> Tensor:
        """Greedy decoding -> (B, n) ids; positions after a sample's [EOS] are [PAD]."""
        n = max_len or self.config.max_len
        B = memory.shape[0]
        inputs = torch.full((B, 1), BOS_ID, dtype=torch.long, device=memory.device)
        done = torch.zeros(B, dtype=torch.bool, device=memory.device)
        out: list[Tensor] = []
        for _ in range(n):
            nxt = self.logits(memory, memory_valid, inputs)[:, -1].argmax(-1)
            nxt = torch.where(done, torch.full_like(nxt, PAD_ID), nxt)
            out.append(nxt)
            done = done | (nxt == EOS_ID)
            if bool(done.all()):
                break
            inputs = torch.cat([inputs, nxt[:, None]], dim=1)
        return torch.stack(out, dim=1)


class VLM(nn.Module):
    def __init__(self, config: VLMConfig) -> None:
        super().__init__()
        if config.vision.dim != config.dim or config.text.dim != config.dim:
            raise ValueError("vlm: vision.dim and text.dim must equal dim")
        self.config = config
        d = config.dim
        self.vision = VisionEncoder(config.vision)
        self.text = TextEncoder(config.text)
        self.type_emb = nn.Parameter(torch.randn(2, d) * 0.02)  # visual, text
        self.blocks = nn.ModuleList(Block(d, config.heads, config.mlp_ratio) for _ in range(config.layers))
        self.norm = nn.LayerNorm(d)
        self.vqa = TokenDecoder(config.vqa, d)
        self.fast = TokenDecoder(config.fast, d)
        self.fast_state = nn.Linear(2 * CANONICAL_DIM, d)

    def forward(self, obs: Observation) -> tuple[Tensor, Tensor]:
        """U_t (B, L_V, d) and validity (B, L_V).

        L_V <= 3*g*g + T: positions that are invalid for the whole batch (absent views, text padding)
        are dropped (`compact`); consumers use the validity mask, never fixed positions.
        """
        vis, vis_valid = self.vision(obs.images, obs.present)
        txt = self.text(obs.text_ids, obs.text_valid)
        x = torch.cat([vis + self.type_emb[0], txt + self.type_emb[1]], dim=1)
        x, valid = compact(x, torch.cat([vis_valid, obs.text_valid], dim=1))
        mask = key_mask(valid)
        for block in self.blocks:
            x = block(x, mask)
        return self.norm(x), valid

    def fast_memory(self, U: Tensor, valid: Tensor, state: Tensor, state_mask: Tensor) -> tuple[Tensor, Tensor]:
        """[U_t ; state token] for the FAST head; state is the normalised canonical state (B, 130)."""
        s = self.fast_state(torch.cat([state * state_mask, state_mask], dim=-1))[:, None]
        return torch.cat([U, s], 1), torch.cat([valid, torch.ones_like(valid[:, :1])], 1)
