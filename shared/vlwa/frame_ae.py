"""Frame autoencoder: the latent space in which the LAC-WM predicts future frames.

Why latents and not low-resolution pixels: a 64x64 view holds the gripper and the objects in a few
pixels, so pixels downsampled far enough to be cheap (16x16) lose exactly what matters, while a
conv autoencoder at full resolution keeps it in 4x4x8 = 128 numbers per view (6x fewer than 16x16
RGB). Flow matching also behaves better on a compact, standardised target; the AE trains in a few
CPU-minutes and its decoder turns WM predictions back into images for inspection.

Per view, (S, S, 3) uint8 -> (latent_channels, S/16, S/16). `encode` returns latents standardised
with per-channel statistics (`fit_latent_stats`, stored as buffers so they travel with the weights).
"""

from __future__ import annotations

import itertools

import torch
import torch.nn.functional as nnf
from torch import Tensor, nn

from shared.vlwa.config import FrameAEConfig
from shared.vlwa.image_losses import l1, masked_view_mean, ssim
from shared.vlwa.layers import init_convs
from shared.vlwa.observation import NUM_VIEWS, split_views


class FrameAutoencoder(nn.Module):
    def __init__(self, config: FrameAEConfig) -> None:
        super().__init__()
        self.config = config
        enc: list[nn.Module] = []
        c_in = 3
        for c in config.channels:
            enc += [nn.Conv2d(c_in, c, 3, stride=2, padding=1), nn.GELU()]
            c_in = c
        enc.append(nn.Conv2d(c_in, config.latent_channels, 1))
        self.encoder = nn.Sequential(*enc)
        rev = config.channels[::-1]  # decoder widths mirror the encoder's: narrow at full resolution
        self.dec_in = nn.Conv2d(config.latent_channels, rev[0], 1)
        self.dec = nn.ModuleList(nn.Conv2d(a, b, 3, padding=1) for a, b in itertools.pairwise((*rev, rev[-1])))
        self.dec_out = nn.Conv2d(rev[-1], 3, 3, padding=1)
        init_convs(self)
        self.register_buffer("latent_mean", torch.zeros(config.latent_channels))
        self.register_buffer("latent_std", torch.ones(config.latent_channels))

    def _views(self, images: Tensor) -> Tensor:
        """(B, S, 3S, 3) uint8 -> (B*3, 3, S, S) in [-1, 1]."""
        S = self.config.image_size
        return split_views(images).reshape(-1, 3, S, S)

    def encode_raw(self, images: Tensor) -> Tensor:
        """Composites (B, S, 3S, 3) uint8 -> unstandardised latents (B, 3, c, g, g)."""
        z = self.encoder(self._views(images))
        return z.view(images.shape[0], NUM_VIEWS, *z.shape[1:])

    def encode(self, images: Tensor) -> Tensor:
        """Composites -> standardised latents (B, 3, c, g, g)."""
        return (self.encode_raw(images) - self.latent_mean[:, None, None]) / self.latent_std[:, None, None]

    def decode(self, latents: Tensor) -> Tensor:
        """Standardised latents (B, 3, c, g, g) -> views (B, 3, 3, S, S) in [0, 1]."""
        x = self._decode_views(latents.flatten(0, 1))
        return x.view(latents.shape[0], NUM_VIEWS, *x.shape[1:])

    def _decode_views(self, z: Tensor) -> Tensor:
        """Standardised latents of n views (n, c, g, g) -> (n, 3, S, S) in [0, 1]."""
        z = z * self.latent_std[:, None, None] + self.latent_mean[:, None, None]
        h = nnf.gelu(self.dec_in(z))
        for conv in self.dec:
            h = nnf.gelu(conv(nnf.interpolate(h, scale_factor=2, mode="nearest")))
        return torch.sigmoid(self.dec_out(h))

    def loss(self, images: Tensor, present: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        """Reconstruction loss over present views: l1_weight * L1 + ssim_weight * (1 - SSIM)."""
        views = self._views(images)[present.reshape(-1)]  # absent views are not even encoded
        raw = self.encoder(views)
        z = (raw - self.latent_mean[:, None, None]) / self.latent_std[:, None, None]
        pred = self._decode_views(z)[:, None]
        target = ((views + 1.0) / 2.0)[:, None]
        ones = torch.ones(len(views), 1, dtype=torch.bool)
        terms = {
            "l1": masked_view_mean(l1(pred, target), ones),
            "ssim": masked_view_mean(1.0 - ssim(pred, target), ones),
        }
        total = self.config.l1_weight * terms["l1"] + self.config.ssim_weight * terms["ssim"]
        return total, terms

    @torch.no_grad()
    def fit_latent_stats(self, images: Tensor, present: Tensor) -> None:
        """Set the per-channel standardisation from a sample of composites (present views only)."""
        z = self.encode_raw(images)[present]  # (n, c, g, g)
        if len(z) == 0:
            raise ValueError("fit_latent_stats: no present views in the sample")
        flat = z.transpose(0, 1).flatten(1)
        self.latent_mean.copy_(flat.mean(1))
        self.latent_std.copy_(flat.std(1).clamp_min(1e-4))
