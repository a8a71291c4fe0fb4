"""Reconstruction criteria that need no downloaded network (LAM and frame autoencoder).

Images are float in [0, 1], laid out per view: (B, V, C, S, S). Every function returns a (B, V)
per-view value so that callers average over the views that are present only (`masked_view_mean`).
"""

from __future__ import annotations

import torch
import torch.nn.functional as nnf
from torch import Tensor

_SSIM_C1 = 0.01**2
_SSIM_C2 = 0.03**2


def composite_to_views(x: Tensor, views: int = 3) -> Tensor:
    """(B, C, S, V*S) -> (B, V, C, S, S)."""
    B, C, S, W = x.shape
    if views * S != W:
        raise ValueError(f"composite_to_views: width {W} != {views} x height {S}")
    return x.view(B, C, S, views, S).permute(0, 3, 1, 2, 4)


def masked_view_mean(per_view: Tensor, present: Tensor) -> Tensor:
    """(B, V) values averaged over present views (0 if none are present)."""
    w = present.to(per_view.dtype)
    return (per_view * w).sum() / w.sum().clamp_min(1.0)


def transition_mean(per_view: Tensor, present: Tensor) -> Tensor:
    """(B, V) values averaged over each sample's present views, then over the samples that have any.

    Every sample weighs the same whatever its number of views; `masked_view_mean` weighs every view
    the same, so a three-view arm7 pair counts three times a one-view human pair.
    """
    w = present.to(per_view.dtype)
    views = w.sum(1)
    per_sample = (per_view * w).sum(1) / views.clamp_min(1.0)
    has = (views > 0).to(per_view.dtype)
    return (per_sample * has).sum() / has.sum().clamp_min(1.0)


def l1(pred: Tensor, target: Tensor) -> Tensor:
    return (pred - target).abs().mean(dim=(2, 3, 4))


def box_mean(t: Tensor, window: int) -> Tensor:
    """Mean over every `window` x `window` square of (N, C, H, W) at valid positions: (N, C, H-w+1, W-w+1).

    Two depthwise 1-D convolutions: on this CPU, forward and backward, much faster than `avg_pool2d`
    with the square kernel (which is what SSIM used before).
    """
    c = t.shape[1]
    k = torch.full((c, 1, window, 1), 1.0 / window, dtype=t.dtype, device=t.device)
    return nnf.conv2d(nnf.conv2d(t, k, groups=c), k.transpose(2, 3), groups=c)


def ssim(pred: Tensor, target: Tensor, window: int = 7) -> Tensor:
    """Mean structural similarity per view (uniform window, valid positions only): (B, V) in [-1, 1]."""
    B, V, C, S, _ = pred.shape
    x = pred.reshape(B * V, C, S, S)
    y = target.reshape(B * V, C, S, S)
    # The five local means in one filtering pass.
    mx, my, sxx, syy, sxy = box_mean(torch.cat([x, y, x * x, y * y, x * y], dim=1), window).chunk(5, dim=1)
    vx = sxx - mx * mx
    vy = syy - my * my
    cxy = sxy - mx * my
    num = (2 * mx * my + _SSIM_C1) * (2 * cxy + _SSIM_C2)
    den = (mx * mx + my * my + _SSIM_C1) * (vx + vy + _SSIM_C2)
    return (num / den).mean(dim=(1, 2, 3)).view(B, V)


def moving_mask(target: Tensor, previous: Tensor, threshold: float, dilate: int = 3) -> Tensor:
    """(B, V, 1, S, S) 1 where any channel changed by more than `threshold`, dilated by `dilate` px."""
    B, V, _, S, _ = target.shape
    moved = ((target - previous).abs().amax(dim=2, keepdim=True) > threshold).to(target.dtype)
    moved = nnf.max_pool2d(moved.view(B * V, 1, S, S), dilate, stride=1, padding=dilate // 2)
    return moved.view(B, V, 1, S, S)


def motion_l1(pred: Tensor, target: Tensor, previous: Tensor, threshold: float) -> Tensor:
    """L1 restricted to the pixels that moved between `previous` and `target`: (B, V), 0 where none moved.

    In tabletop scenes almost every pixel is static, so plain L1 is dominated by the background the
    decoder can copy from o_t; this term puts the weight where the transition is.
    """
    m = moving_mask(target, previous, threshold)
    err = (m * (pred - target).abs()).sum(dim=(2, 3, 4))
    return err / (m.sum(dim=(2, 3, 4)) * pred.shape[2]).clamp_min(1.0)


def depth_l1(pred: Tensor, target: Tensor) -> Tensor:
    """L1 over pixels with a valid (positive) target depth: (B, V)."""
    valid = (target > 0).to(pred.dtype)
    return (valid * (pred - target).abs()).sum(dim=(2, 3, 4)) / valid.sum(dim=(2, 3, 4)).clamp_min(1.0)


def gaussian_kl_per_dim(mu: Tensor, logvar: Tensor) -> Tensor:
    """KL(N(mu, exp(logvar)) || N(0, 1)) of every dimension, closed form: (B, d)."""
    return 0.5 * (mu.square() + logvar.exp() - 1.0 - logvar)


def gaussian_kl(mu: Tensor, logvar: Tensor) -> Tensor:
    """KL(N(mu, diag exp(logvar)) || N(0, I)) per sample: (B,)."""
    return gaussian_kl_per_dim(mu, logvar).sum(dim=-1)


def free_bits_kl(mu: Tensor, logvar: Tensor, free_bits: float) -> Tensor:
    """The KL term with free bits: sum over dimensions of max(batch-mean KL of the dimension, free_bits).

    A dimension costs nothing until it carries more than `free_bits` nats on average, so the encoder can
    put information in z before the decoder has learnt to use it. With free_bits = 0 this is the mean
    over the batch of `gaussian_kl`."""
    return gaussian_kl_per_dim(mu, logvar).mean(dim=0).clamp_min(free_bits).sum()


def to_unit(images: Tensor) -> Tensor:
    """(B, S, W, 3) uint8 -> (B, 3, S, W) float in [0, 1]."""
    return images.permute(0, 3, 1, 2).float() / 255.0
