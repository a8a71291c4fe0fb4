"""Latent action model (paper Sec. "Implicit Alignment via Latent Actions", Eq. implicit_lam_objective).

- Inverse-dynamics encoder q(z | o_t, o_t+1): a conv net over the composite pair (channels o_t,
  o_t+1 and their difference) -> mean and log-variance of a continuous z (Gaussian bottleneck, KL to
  N(0, I) weighted by beta).
- Forward decoder T(o_t, z) -> o_t+1 and next depth: a U-Net over o_t with skip connections; z enters
  as a learned spatial map at the bottleneck and as FiLM at every level. With ``decoder="warp"``
  (default) it predicts a per-view flow field that moves o_t's pixels (grid sampling, at most
  `LAMConfig.max_flow_px` pixels) plus a small colour residual, starting exactly at the copy of o_t;
  with ``"residual"`` it predicts only the change (o_t+1 = o_t + delta). Why warp: moving the arm's
  pixels is one flow vector per region, rendering it anew is a whole image, and the residual decoder
  never left the "copy o_t" solution on the moving pixels (arm7, 600 steps: inferred / shuffled latent
  error 1.00, probe R^2 0.14); the warping decoder on the same budget reached 0.69 and R^2 0.77.
- Both work at `LAMConfig.resolution` (32 px per view by default, average-pooled from the 64 px
  composite): a quarter of the work of full resolution, and the moving gripper is still visible.

Loss = sum_r lambda_r l_r + beta KL; each term is averaged over a transition's present views, then over
the transitions (`transition_mean`: every transition weighs the same, whatever its number of views;
weighing every view the same gave a one-view human pair a seventh of the batch's weight against
three-view arm7 pairs, and the human latents learnt least). The KL has free bits
(`LAMConfig.free_bits` nats per dimension are not charged; the logged "kl" is the plain KL). Default weights
(`LAMConfig`): L1 1.0 (pixels), SSIM 0.5 (1 - SSIM, the structural stand-in for LPIPS), motion 6.0
(L1 on the pixels that moved, the stand-in for optical flow: without it the loss is dominated by
the static background), depth 0.5 (L1 on next depth / depth_scale, the geometric term), beta 1e-4.
Measured on the medium corpus (2500 steps, held-out inferred / shuffled error on moving pixels, all
sources): motion 2.0 and beta 1e-3 0.61; beta 1e-4 0.59; and motion 6.0 0.58 (with beta 1e-3 the KL sat
at the free bits, 16 nats: the bottleneck was binding; more free bits instead did not help).

After training the encoder is frozen and `encode_mean` labels transitions; the decoder is not used
again. Observations are composites (B, S, 3S, 3) uint8 as `shared.core.views.composite` builds them.
"""

from __future__ import annotations

import itertools

import torch
import torch.nn.functional as nnf
from torch import Tensor, nn

from shared.vlwa.config import LAMConfig
from shared.vlwa.image_losses import (
    composite_to_views,
    depth_l1,
    free_bits_kl,
    gaussian_kl,
    l1,
    masked_view_mean,
    motion_l1,
    ssim,
    to_unit,
    transition_mean,
)
from shared.vlwa.layers import init_convs
from shared.vlwa.observation import NUM_VIEWS


def _conv(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1), nn.GELU())


class LAMEncoder(nn.Module):
    def __init__(self, config: LAMConfig) -> None:
        super().__init__()
        chans = (9, *config.enc_channels)
        self.convs = nn.Sequential(*(_conv(a, b, 2) for a, b in itertools.pairwise(chans)))
        flat = 2 * config.enc_channels[-1]
        # Batch-normalised features give the posterior means unit-scale variation between transitions
        # from the start. Without it they begin near-constant (a transition changes few pixels) and the
        # decoder learns to ignore z before the encoder has learnt anything (posterior collapse).
        self.norm = nn.BatchNorm1d(flat)
        self.head = nn.Linear(flat, 2 * config.z_dim)
        # Start with a small posterior variance: with unit noise on z at initialisation the decoder
        # learns to ignore z before the encoder has learnt anything (posterior collapse).
        with torch.no_grad():
            self.head.bias[config.z_dim :] = -4.0

    def forward(self, x_t: Tensor, x_t1: Tensor) -> tuple[Tensor, Tensor]:
        h = self.convs(torch.cat([x_t, x_t1, x_t1 - x_t], dim=1))
        feats = torch.cat([h.mean(dim=(2, 3)), h.amax(dim=(2, 3))], dim=1)
        mu, logvar = self.head(self.norm(feats)).chunk(2, dim=-1)
        # Bounded log-variance keeps exp() finite early in training.
        return mu, logvar.clamp(-10.0, 5.0)


class LAMDecoder(nn.Module):
    def __init__(self, config: LAMConfig) -> None:
        super().__init__()
        c0, c1, c2 = config.dec_channels
        self.down = nn.ModuleList([_conv(3, c0, 2), _conv(c0, c1, 2), _conv(c1, c2, 2)])
        self.h, self.w = config.resolution // 8, 3 * config.resolution // 8
        self.zc = config.z_map_channels
        self.z_map = nn.Linear(config.z_dim, self.zc * self.h * self.w)
        self.mid = _conv(c2 + self.zc, c2)
        self.up = nn.ModuleList([_conv(c2 + c1, c1), _conv(c1 + c0, c0), _conv(c0 + 3, c0)])
        # FiLM of every decoder level by z: the transition reaches each scale directly instead of only
        # through the bottleneck, which the skip connections otherwise let the decoder bypass.
        self.film = nn.ModuleList(nn.Linear(config.z_dim, 2 * c) for c in (c2, c1, c0, c0))
        self.warp = config.decoder == "warp"
        self.max_flow = config.max_flow_px
        # warp: flow (2), colour residual (3), depth (1); residual: colour change (3), depth (1).
        self.out = nn.Conv2d(c0, 6 if self.warp else 4, 1)
        # z's pathways start at zero: at initialisation z carries appearance noise, and a decoder that
        # already reacts to it first learns to suppress z (and the encoder to flatten it). From zero,
        # the pathways grow only along the directions in which z helps the reconstruction.
        for layer in (self.z_map, *self.film):
            nn.init.zeros_(layer.weight)

    def forward(self, x_t: Tensor, z: Tensor) -> tuple[Tensor, Tensor]:
        e1 = self.down[0](x_t)
        e2 = self.down[1](e1)
        e3 = self.down[2](e2)
        h = self.mid(torch.cat([e3, self.z_map(z).view(-1, self.zc, self.h, self.w)], dim=1))
        h = _film(h, self.film[0](z))
        for skip, conv, film in zip((e2, e1, x_t), self.up, self.film[1:], strict=True):
            h = conv(torch.cat([nnf.interpolate(h, size=skip.shape[-2:], mode="nearest"), skip], dim=1))
            h = _film(h, film(z))
        out = self.out(h)
        if not self.warp:
            return x_t + out[:, :3], torch.sigmoid(out[:, 3:])
        flow = self.max_flow * torch.tanh(out[:, :2])
        return warp_views(x_t, flow) + out[:, 2:5], torch.sigmoid(out[:, 5:])


def warp_views(x: Tensor, flow: Tensor) -> Tensor:
    """Each view of composite `x` (B, C, r, 3r) resampled at pixel + flow (B, 2, r, 3r; x then y, in
    pixels), bilinearly, within its own view (a view's border pixels repeat; no pixel crosses views)."""
    B, C, r, W = x.shape
    views = x.view(B, C, r, NUM_VIEWS, r).permute(0, 3, 1, 2, 4).reshape(B * NUM_VIEWS, C, r, r)
    f = flow.view(B, 2, r, NUM_VIEWS, r).permute(0, 3, 2, 4, 1).reshape(B * NUM_VIEWS, r, r, 2)
    ys, xs = torch.meshgrid(torch.arange(r, dtype=x.dtype), torch.arange(r, dtype=x.dtype), indexing="ij")
    grid = (torch.stack([xs, ys], dim=-1) + f) * (2.0 / (r - 1)) - 1.0
    out = nnf.grid_sample(views, grid, mode="bilinear", padding_mode="border", align_corners=True)
    return out.view(B, NUM_VIEWS, C, r, r).permute(0, 2, 3, 1, 4).reshape(B, C, r, W)


def _film(h: Tensor, params: Tensor) -> Tensor:
    gamma, beta = params[:, :, None, None].chunk(2, dim=1)
    return h * (1.0 + gamma) + beta


class LatentActionModel(nn.Module):
    def __init__(self, config: LAMConfig) -> None:
        super().__init__()
        self.config = config
        self.encoder = LAMEncoder(config)
        self.decoder = LAMDecoder(config)
        init_convs(self)
        if self.decoder.warp:
            # Zero flow and residual: training starts at the copy of o_t instead of spending its first
            # steps reaching it.
            nn.init.zeros_(self.decoder.out.weight)
            nn.init.zeros_(self.decoder.out.bias)

    def frames(self, images: Tensor) -> Tensor:
        """uint8 composites (B, S, 3S, 3) -> (B, 3, r, 3r) in [0, 1] at the LAM's resolution r."""
        factor = self.config.image_size // self.config.resolution
        x = to_unit(images)
        return nnf.avg_pool2d(x, factor) if factor > 1 else x

    def depth_target(self, depth: Tensor) -> Tensor:
        """(B, S, 3S) depth in metres (0 = none) -> (B, 1, r, 3r) depth / depth_scale (0 = none)."""
        cfg = self.config
        factor = cfg.image_size // cfg.resolution
        d = (depth / cfg.depth_scale).clamp(0.0, 1.0)[:, None]
        valid = (depth > 0).to(d.dtype)[:, None]
        # Average over the valid pixels of each window only, so missing depth does not pull it to 0.
        num, den = nnf.avg_pool2d(d * valid, factor), nnf.avg_pool2d(valid, factor)
        return torch.where(den > 0, num / den.clamp_min(1e-6), torch.zeros_like(num))

    def posterior(self, o_t: Tensor, o_t1: Tensor) -> tuple[Tensor, Tensor]:
        """uint8 composites (B, S, 3S, 3) -> posterior mean and log-variance, each (B, z_dim)."""
        return self.encoder(self.frames(o_t), self.frames(o_t1))

    @torch.no_grad()
    def encode_mean(self, o_t: Tensor, o_t1: Tensor) -> Tensor:
        """The deterministic offline label z_bar = E_q[z | o_t, o_t+1] (B, z_dim)."""
        return self.posterior(o_t, o_t1)[0]

    def decode(self, o_t: Tensor, z: Tensor) -> tuple[Tensor, Tensor]:
        """o_t uint8 composite + z -> predicted o_t+1 (B, 3, r, 3r) in ~[0, 1] and depth / depth_scale."""
        return self.decoder(self.frames(o_t), z)

    def loss(
        self,
        o_t: Tensor,
        o_t1: Tensor,
        present: Tensor,
        depth_t1: Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """Eq. implicit_lam_objective on a batch.

        Args:
            o_t, o_t1: (B, S, 3S, 3) uint8 composites.
            present: (B, 3) views present in both frames (absent views do not count).
            depth_t1: optional (B, S, 3S) depth of o_t+1 in metres (0 = no depth); None skips the term.
        """
        cfg = self.config
        x_t, x_t1 = self.frames(o_t), self.frames(o_t1)
        mu, logvar = self.encoder(x_t, x_t1)
        eps = torch.randn(mu.shape, generator=generator, device=mu.device)
        z = mu + eps * (0.5 * logvar).exp()
        rgb, depth = self.decoder(x_t, z)
        pred, target, prev = composite_to_views(rgb), composite_to_views(x_t1), composite_to_views(x_t)
        terms = {
            "l1": transition_mean(l1(pred, target), present),
            "ssim": transition_mean(1.0 - ssim(pred, target), present),
            "motion": transition_mean(motion_l1(pred, target, prev, cfg.motion_threshold), present),
            "kl": gaussian_kl(mu, logvar).mean(),
        }
        total = (
            cfg.l1_weight * terms["l1"]
            + cfg.ssim_weight * terms["ssim"]
            + cfg.motion_weight * terms["motion"]
            + cfg.beta * free_bits_kl(mu, logvar, cfg.free_bits)
        )
        if depth_t1 is not None:
            d_pred, d_target = composite_to_views(depth), composite_to_views(self.depth_target(depth_t1))
            terms["depth"] = transition_mean(depth_l1(d_pred, d_target), present)
            total = total + cfg.depth_weight * terms["depth"]
        return total, terms

    @torch.no_grad()
    def reconstruction_gap(self, o_t: Tensor, o_t1: Tensor, present: Tensor) -> dict[str, float]:
        """Next-frame errors with the inferred latent (posterior mean) versus a zeroed and a shuffled one.

        Shuffled = the latent of another transition in the batch (rolled by one), so B must be >= 2.
        A latent that carries the action gives inferred << shuffled. Both plain L1 and the motion-
        region L1 are reported (the second is where the difference lives).
        """
        if o_t.shape[0] < 2:
            raise ValueError("reconstruction_gap needs a batch of at least 2 transitions")
        x_t, x_t1 = self.frames(o_t), self.frames(o_t1)
        mu, _ = self.encoder(x_t, x_t1)
        target, prev = composite_to_views(x_t1), composite_to_views(x_t)
        out: dict[str, float] = {}
        for name, z in (("inferred", mu), ("zeroed", torch.zeros_like(mu)), ("shuffled", mu.roll(1, 0))):
            pred = composite_to_views(self.decoder(x_t, z)[0].clamp(0.0, 1.0))
            out[f"{name}_l1"] = float(masked_view_mean(l1(pred, target), present))
            motion = motion_l1(pred, target, prev, self.config.motion_threshold)
            out[f"{name}_motion_l1"] = float(masked_view_mean(motion, present))
        return out
