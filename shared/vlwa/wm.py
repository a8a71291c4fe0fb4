"""LAC-WM: latent-action-conditioned world model (paper Sec. "Stage 1: LAC-WM Pretraining").

One transformer over the token sequence [text | frame 0 | future 1 | ... | future K]:
- text: the instruction (its [BOS] always stays valid, so no attention row is ever empty);
- frame 0: the current observation, `VisionEncoder` tokens (absent views masked out);
- future k: the noisy flow-matching state x_tau of the frame-AE latents of frame t+k, patchified,
  plus the flow-time embedding and the condition of that step: the latent action z_{t+k-1} projected,
  or a learned null condition.
Attention is block-causal: a block attends to itself and to earlier blocks only. Text and frame 0
therefore never see the future, the noise, tau or the latent actions, and the first-frame features
D_t (`features`) are computed from the current observation and instruction alone, with the future
branch not run at all. D_t is the frame-0 hidden state entering the last block: the deepest state
that future tokens read, so it is the one the training signal shapes.

Conditioning modes {language, latent, both} are sampled among those a sample has; when the mode
contains the latent chunk it is replaced by the null condition with probability p_drop
(`sample_conditions`). `WMConfig.latent_conditioning = False` is the "standard WM" ablation: the
same network with the null condition everywhere.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from shared.vlwa.config import WMConfig
from shared.vlwa.flow import (
    euler_integrate,
    interpolate,
    sample_tau,
    target_velocity,
    velocity_from_clean,
    video_fm_loss,
)
from shared.vlwa.layers import Block, TimeEmbedding, sincos_1d
from shared.vlwa.observation import NUM_VIEWS, Observation, VisionEncoder
from shared.vlwa.text import BOS_ID, TextEncoder

MODES = ("language", "latent", "both")


def sample_conditions(
    has_text: Tensor,
    has_latent: Tensor,
    p_drop: float,
    latent_conditioning: bool = True,
    generator: torch.Generator | None = None,
) -> tuple[Tensor, Tensor]:
    """Per-sample conditioning: a mode drawn uniformly among those available, then latent dropout.

    Args:
        has_text, has_latent: (B,) bool, which annotations each sample has.
    Returns:
        use_text, use_latent: (B,) bool. A sample with neither annotation is unconditional.
    """
    has_latent = has_latent & latent_conditioning
    avail = torch.stack([has_text, has_latent, has_text & has_latent], dim=1)  # order of MODES
    count = avail.sum(1)
    u = torch.rand(len(has_text), generator=generator)
    pick = (u * count).floor().long()  # index among the available modes
    rank = avail.long().cumsum(1) - 1
    chosen = avail & (rank == pick[:, None])
    use_text = chosen[:, 0] | chosen[:, 2]
    wants_latent = chosen[:, 1] | chosen[:, 2]
    keep = torch.rand(len(has_text), generator=generator) >= p_drop
    return use_text, wants_latent & keep


def patchify(latents: Tensor, patch: int) -> Tensor:
    """Frame-AE latents (B, K, 3, c, g, g) -> tokens (B, K, 3 * (g/p)^2, p*p*c)."""
    B, K, V, c, g, _ = latents.shape
    n = g // patch
    x = latents.view(B, K, V, c, n, patch, n, patch).permute(0, 1, 2, 4, 6, 5, 7, 3)
    return x.reshape(B, K, V * n * n, patch * patch * c)


def unpatchify(tokens: Tensor, patch: int, channels: int) -> Tensor:
    """Inverse of `patchify`."""
    B, K, N, _ = tokens.shape
    n = round((N // NUM_VIEWS) ** 0.5)
    x = tokens.view(B, K, NUM_VIEWS, n, n, patch, patch, channels).permute(0, 1, 2, 7, 3, 5, 4, 6)
    return x.reshape(B, K, NUM_VIEWS, channels, n * patch, n * patch)


class LACWM(nn.Module):
    def __init__(self, config: WMConfig) -> None:
        super().__init__()
        if config.vision.dim != config.dim or config.text.dim != config.dim:
            raise ValueError("wm: vision.dim and text.dim must equal dim")
        if config.layers < 2:
            raise ValueError("wm: at least 2 layers (D_t is the state entering the last one)")
        self.config = config
        d = config.dim
        self.vision = VisionEncoder(config.vision)
        self.text = TextEncoder(config.text)
        self.type_emb = nn.Parameter(torch.randn(3, d) * 0.02)  # text, frame 0, future
        self.future_in = nn.Linear(config.future_token_dim, d)
        self.future_pos = nn.Parameter(
            sincos_1d(config.horizon * config.future_tokens_per_frame, d).view(config.horizon, -1, d)
        )
        self.time = TimeEmbedding(d)
        self.latent_in = nn.Linear(config.z_dim, d) if config.latent_conditioning else None
        self.null_latent = nn.Parameter(torch.zeros(d))
        self.blocks = nn.ModuleList(Block(d, config.heads, config.mlp_ratio) for _ in range(config.layers))
        self.out_norm = nn.LayerNorm(d)
        self.future_out = nn.Linear(d, config.future_token_dim)
        if config.predict_change:
            # The clean-change estimate starts at 0: the mean prediction starts at "nothing moves"
            # (the baseline it has to beat) instead of a random offset from it.
            nn.init.zeros_(self.future_out.weight)
            nn.init.zeros_(self.future_out.bias)

    def _prefix(self, obs: Observation, use_text: Tensor) -> tuple[Tensor, Tensor]:
        """[text | frame 0] tokens (B, T + N0, d) and key validity."""
        text = self.text(obs.text_ids, obs.text_valid) + self.type_emb[0]
        # A sample without language keeps only [BOS], a constant that carries no information.
        text_keep = obs.text_valid & (use_text[:, None] | (obs.text_ids == BOS_ID))
        frame, frame_valid = self.vision(obs.images, obs.present)
        return torch.cat([text, frame + self.type_emb[1]], 1), torch.cat([text_keep, frame_valid], 1)

    @staticmethod
    def _block_mask(block_ids: Tensor, key_valid: Tensor) -> Tensor:
        allowed = block_ids[None, :] <= block_ids[:, None]  # (L, L): keys of this or earlier blocks
        return allowed[None, None] & key_valid[:, None, None, :]

    def features(self, obs: Observation) -> tuple[Tensor, Tensor]:
        """D_t: first-frame features (B, L_W, d) and validity (B, L_W), from o_t and the instruction only.

        Token positions invalid for the whole batch (absent views) are dropped, as in the VLM.
        """
        x, valid = self._prefix(obs, torch.ones_like(obs.present[:, 0]))
        T = obs.text_ids.shape[1]
        ids = torch.cat([torch.zeros(T, dtype=torch.long), torch.ones(x.shape[1] - T, dtype=torch.long)])
        keep = valid.any(0)  # as `layers.compact`, with the block ids kept in step
        x, valid, ids = x[:, keep], valid[:, keep], ids[keep]
        mask = self._block_mask(ids, valid)
        for block in self.blocks[:-1]:
            x = block(x, mask)
        frame = ids == 1
        return x[:, frame], valid[:, frame]

    def velocity(
        self,
        x_tau: Tensor,
        tau: Tensor,
        obs: Observation,
        *,
        use_text: Tensor,
        latents: Tensor | None,
        use_latent: Tensor,
    ) -> Tensor:
        """Predicted velocity (B, K, N_f, token_dim) of the future tokens x_tau (same shape).

        latents: (B, K, z_dim) latent-action chunk (None when no sample uses it); use_latent (B,)
        selects it, the others get the null condition. use_text (B,): whether the instruction counts.
        """
        cfg = self.config
        B, K, Nf, _ = x_tau.shape
        prefix, prefix_valid = self._prefix(obs, use_text)
        cond = self.null_latent.expand(B, K, -1)
        if latents is not None and self.latent_in is not None and bool(use_latent.any()):
            cond = torch.where(use_latent[:, None, None], self.latent_in(latents), cond)
        fut = self.future_in(x_tau) + self.future_pos[:K] + self.type_emb[2]
        fut = fut + (cond + self.time(tau)[:, None])[:, :, None]
        x = torch.cat([prefix, fut.flatten(1, 2)], 1)
        fut_valid = obs.present.repeat_interleave(Nf // NUM_VIEWS, dim=1).repeat(1, K)
        T = obs.text_ids.shape[1]
        ids = torch.cat(
            [
                torch.zeros(T, dtype=torch.long),
                torch.ones(prefix.shape[1] - T, dtype=torch.long),
                2 + torch.arange(K).repeat_interleave(Nf),
            ]
        )
        mask = self._block_mask(ids, torch.cat([prefix_valid, fut_valid], 1))
        for block in self.blocks:
            x = block(x, mask)
        # The network estimates the clean future latents; the velocity follows (`flow.velocity_from_clean`).
        y_hat = self.future_out(self.out_norm(x[:, prefix.shape[1] :])).view(B, K, Nf, cfg.future_token_dim)
        return velocity_from_clean(y_hat, x_tau, tau)

    def loss(
        self,
        obs: Observation,
        future: Tensor,
        *,
        latents: Tensor | None,
        has_text: Tensor,
        has_latent: Tensor,
        current: Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """Eq. implicit_lacwm_objective on a batch.

        Args:
            obs: the current observation o_t and the instruction.
            future: (B, K, 3, c, g, g) standardised frame-AE latents of frames t+1..t+K.
            latents: (B, K, z_dim) posterior-mean latent actions z_t..z_{t+K-1}, or None.
            has_text, has_latent: (B,) which conditions each sample has.
            current: (B, 3, c, g, g) latent of o_t (required with `WMConfig.predict_change`).
        """
        cfg = self.config
        if latents is None:
            has_latent = torch.zeros_like(has_latent)
        use_text, use_latent = sample_conditions(has_text, has_latent, cfg.p_drop, cfg.latent_conditioning, generator)
        y = patchify(future - self._base(current), cfg.future_patch)
        eps = torch.randn(y.shape, generator=generator)
        tau = sample_tau(y.shape[0], generator, schedule=cfg.tau_schedule)
        x_tau = interpolate(eps, y, tau)
        v_hat = self.velocity(x_tau, tau, obs, use_text=use_text, latents=latents, use_latent=use_latent)
        valid = obs.present.repeat_interleave(y.shape[2] // NUM_VIEWS, dim=1)
        fm, td = video_fm_loss(v_hat, target_velocity(eps, y), cfg.lambda_temporal, valid)
        terms = {"fm": fm, "temporal": td, "latent_rate": use_latent.float().mean()}
        return fm + cfg.lambda_temporal * td, terms

    def _base(self, current: Tensor | None) -> Tensor | float:
        """What the flow target is relative to: o_t's latent (B, 1, 3, c, g, g) or 0."""
        if not self.config.predict_change:
            return 0.0
        if current is None:
            raise ValueError("wm: config.predict_change needs the current frame's latent (`current`)")
        return current[:, None]

    @torch.no_grad()
    def predict(
        self,
        obs: Observation,
        *,
        latents: Tensor | None,
        use_text: Tensor,
        use_latent: Tensor,
        current: Tensor | None = None,
        steps: int = 10,
        generator: torch.Generator | None = None,
    ) -> Tensor:
        """Sample future latents (B, K, 3, c, g, g) by Euler integration from Gaussian noise.

        With ``steps=1`` this is the network's clean-future estimate at tau = 0, where x_0 is pure noise and
        tells it nothing about the future: its estimate of E[future | condition], the squared-error-optimal
        prediction (the one to score with MSE; a sample adds the model's spread on top)."""
        cfg = self.config
        x0 = torch.randn(len(obs), cfg.horizon, cfg.future_tokens_per_frame, cfg.future_token_dim, generator=generator)

        def v(x: Tensor, tau: Tensor) -> Tensor:
            return self.velocity(x, tau, obs, use_text=use_text, latents=latents, use_latent=use_latent)

        return unpatchify(euler_integrate(v, x0, steps), cfg.future_patch, cfg.latent_channels) + self._base(current)
