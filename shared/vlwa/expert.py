"""Flow-matching action expert (paper Eq. action_expert): v = F(X_tau, tau, s_t, C_t).

Tokens: one per chunk step, W_x x_tau_i + q_i (learnable action query of step i) + time embedding.
Context: C_t = [U_t W_u ; D_t W_d ; state token (; object token)]. The proprio state (normalised
canonical vector and its mask, which also tells the expert the embodiment) is one context token, and
with `object_token` the object-offset head's prediction another; the first three parts carry a source
embedding, the object token its own input layer. Every block's attention reads the keys and values
of the context in front of the action tokens' own. The context does not depend on x_tau or tau, so
`context` computes its keys and values once and `sample` reuses them for every Euler step: a step
costs the H action tokens only.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from shared.core.canonical import CANONICAL_DIM
from shared.vlwa.config import ExpertConfig
from shared.vlwa.flow import interpolate, masked_fm_loss, sample_tau, target_velocity, velocity_from_clean
from shared.vlwa.layers import KV, Block, KVBuffer, PrefixKV, TimeEmbedding, additive_mask, compact, key_mask, sincos_1d
from shared.vlwa.rtc import DEFAULT_CAP, guidance_weight


@dataclass(frozen=True)
class ExpertContext:
    """Per-block keys/values of C_t and the action tokens' additive attention mask (B, 1, H, L_C + H)."""

    kv: tuple[KV, ...]
    mask: Tensor

    def select(self, rows: Tensor) -> ExpertContext:
        """The context of the samples `rows` (an index tensor) only."""
        return ExpertContext(tuple((k[rows], v[rows]) for k, v in self.kv), self.mask[rows])


class ActionExpert(nn.Module):
    def __init__(self, config: ExpertConfig, vlm_dim: int, wm_dim: int | None) -> None:
        super().__init__()
        self.config = config
        d = config.dim
        self.u_proj = nn.Linear(vlm_dim, d)
        self.d_proj: nn.Module | None = None
        if wm_dim is not None:
            linear = nn.Linear(wm_dim, d)
            self.d_proj = nn.Sequential(nn.LayerNorm(wm_dim), linear) if config.wm_norm else linear
        self.source_emb = nn.Parameter(torch.randn(3, d) * 0.02)  # U_t, D_t, state
        self.state_in = nn.Linear(2 * CANONICAL_DIM, d)
        self.object_in = nn.Linear(3, d) if config.object_token else None
        self.action_in = nn.Linear(config.action_dim, d)
        self.queries = nn.Parameter(sincos_1d(config.horizon, d))  # which step of the chunk
        self.time = TimeEmbedding(d)
        self.context_kv = nn.ModuleList(PrefixKV(d, config.heads) for _ in range(config.layers))
        self.blocks = nn.ModuleList(Block(d, config.heads, config.mlp_ratio) for _ in range(config.layers))
        self.out_norm = nn.LayerNorm(d)
        self.out = nn.Linear(d, config.action_dim)

    def context(
        self,
        U: Tensor,
        U_valid: Tensor,
        *,
        state: Tensor,
        state_mask: Tensor,
        D: Tensor | None = None,
        D_valid: Tensor | None = None,
        offset: Tensor | None = None,
    ) -> ExpertContext:
        """Keys/values of C_t = [U_t ; D_t ; state (; object)] for every block (computed once per chunk).

        U (B, L_V, d_V) and D (B, L_W, d_W) with their validity; state (B, 130) normalised, its mask;
        offset (B, 3) the object-offset head's prediction in units of `OFFSET_SCALE` (object_token only).
        """
        parts = [self.u_proj(U) + self.source_emb[0]]
        valid = [U_valid]
        if self.d_proj is not None:
            if D is None or D_valid is None:
                raise ValueError("expert: this expert was built with a world model; D_t is required")
            parts.append(self.d_proj(D) + self.source_emb[1])
            valid.append(D_valid)
        parts.append((self.state_in(torch.cat([state * state_mask, state_mask], -1)) + self.source_emb[2])[:, None])
        valid.append(torch.ones_like(U_valid[:, :1]))
        if self.object_in is not None:
            if offset is None:
                raise ValueError("expert: this expert was built with an object token; the head's offset is required")
            parts.append(self.object_in(offset)[:, None])  # its own input layer tells it apart: no source embedding
            valid.append(torch.ones_like(U_valid[:, :1]))
        ctx, ctx_valid = compact(torch.cat(parts, 1), torch.cat(valid, 1))
        B, H = ctx.shape[0], self.config.horizon
        mask = torch.cat([key_mask(ctx_valid).expand(B, 1, H, -1), ctx_valid.new_ones(B, 1, H, H)], dim=-1)
        return ExpertContext(tuple(kv(ctx) for kv in self.context_kv), additive_mask(mask, ctx.dtype))

    def _velocity(
        self, ctx: ExpertContext, x: Tensor, tau: Tensor, token_bias: Tensor, kv: Sequence[KV | KVBuffer]
    ) -> Tensor:
        """token_bias: action queries + time embedding, (B or 1, H, d). The network estimates the clean
        chunk; the velocity follows from it (`flow.velocity_from_clean`)."""
        h = self.action_in(x) + token_bias
        for block_kv, block in zip(kv, self.blocks, strict=True):
            h = block(h, ctx.mask, block_kv)
        return velocity_from_clean(self.out(self.out_norm(h)), x, tau)

    def velocity(self, ctx: ExpertContext, x_tau: Tensor, tau: Tensor) -> Tensor:
        """x_tau (B, H, 130), tau (B,) -> predicted velocity (B, H, 130)."""
        return self._velocity(ctx, x_tau, tau, self.queries + self.time(tau)[:, None], ctx.kv)

    def _token_velocity(self, ctx: ExpertContext, x_tau: Tensor, tau: Tensor) -> Tensor:
        """`velocity` with a flow time per token, tau (B, H) (1 where a step is given clean)."""
        B, H = tau.shape
        token_bias = self.queries + self.time(tau.reshape(-1)).view(B, H, -1)
        return self._velocity(ctx, x_tau, tau, token_bias, ctx.kv)

    def sample_prefixed(
        self, ctx: ExpertContext, noise: Tensor, target: Tensor, frozen: Tensor, steps: int | None = None
    ) -> Tensor:
        """`sample` with the steps `frozen` (B, H) held at `target` (B, H, 130) at flow time 1: training-time
        real-time chunking, for an expert trained to continue such a prefix (`ExpertConfig.train_prefix_delay`)."""
        n = steps or self.config.flow_steps
        keep = frozen[..., None]
        x = torch.where(keep, target, noise)
        for k in range(n):
            tau = torch.where(frozen, 1.0, k / n)
            x = torch.where(keep, target, x + self._token_velocity(ctx, x, tau) / n)
        return x

    def train_prefix(self, batch: int, generator: torch.Generator | None, device: torch.device) -> Tensor | None:
        """(B, H) the training chunks' clean prefix steps under training-time real-time chunking, else None."""
        top, H = self.config.train_prefix_delay, self.config.horizon
        if not top or not self.training:
            return None
        on = torch.rand(batch, generator=generator, device=device) < self.config.train_prefix_prob
        delay = torch.randint(1, top + 1, (batch,), generator=generator, device=device) * on
        return torch.arange(H, device=device)[None] < delay[:, None]

    def sample(self, ctx: ExpertContext, noise: Tensor, steps: int | None = None) -> Tensor:
        """Euler integration from `noise` (B, H, 130) at tau = 0 to the chunk at tau = 1, reusing ctx."""
        n = steps or self.config.flow_steps
        taus = torch.arange(n, dtype=noise.dtype, device=noise.device) / n
        # Every step's queries + time embedding in one call: the steps then cost the blocks only.
        token_bias = self.queries + self.time(taus)[:, None]  # (n, H, d)
        # Without autograd, each block's context keys/values are copied once into buffers the steps
        # write their own into (with autograd a step must not overwrite what an earlier one saved).
        H = noise.shape[1]
        kv = ctx.kv if torch.is_grad_enabled() else tuple(KVBuffer.around(p, H) for p in ctx.kv)
        x = noise
        for k in range(n):
            x = torch.add(x, self._velocity(ctx, x, taus[k], token_bias[k : k + 1], kv), alpha=1.0 / n)
        return x

    def sample_inpainted(
        self,
        ctx: ExpertContext,
        noise: Tensor,
        target: Tensor,
        weights: Tensor,
        *,
        steps: int | None = None,
        cap: float = DEFAULT_CAP,
    ) -> Tensor:
        """`sample` guided towards `target` (B, H, 130) where `weights` (B, H, 130) > 0: real-time
        chunking's inpainting (`shared.vlwa.rtc`). Needs autograd (a vector-Jacobian product through the
        network per step), so it runs with gradients on for x only and returns a detached chunk."""
        n = steps or self.config.flow_steps
        taus = torch.arange(n, dtype=noise.dtype, device=noise.device) / n
        token_bias = self.queries + self.time(taus)[:, None]
        x = noise
        for k in range(n):
            tau = taus[k]
            with torch.enable_grad():
                xg = x.detach().requires_grad_(True)
                v = self._velocity(ctx, xg, tau, token_bias[k : k + 1], ctx.kv)
                y_hat = xg + (1.0 - tau) * v
                (vjp,) = torch.autograd.grad(y_hat, xg, grad_outputs=weights * (target - y_hat))
            x = x + (v.detach() + guidance_weight(tau, cap) * vjp) / n
        return x.detach()

    def loss(
        self, ctx: ExpertContext, actions: Tensor, mask: Tensor, generator: torch.Generator | None = None
    ) -> Tensor:
        """Masked flow matching (paper Eq. masked_flow_matching) on normalised chunks (B, H, 130)."""
        eps = torch.randn(actions.shape, generator=generator, device=actions.device)
        tau = sample_tau(actions.shape[0], generator, actions.device, self.config.tau_schedule)
        frozen = self.train_prefix(actions.shape[0], generator, actions.device)
        if frozen is None:
            v_hat = self.velocity(ctx, interpolate(eps, actions, tau), tau)
            return masked_fm_loss(v_hat, target_velocity(eps, actions), mask)
        tau_tokens = torch.where(frozen, 1.0, tau[:, None])  # a clean prefix is at the flow's end
        v_hat = self._token_velocity(ctx, interpolate(eps, actions, tau_tokens), tau_tokens)
        return masked_fm_loss(v_hat, target_velocity(eps, actions), mask * (~frozen)[..., None])
