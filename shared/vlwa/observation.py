"""Multi-view observation input: the `shared.core.views.composite` image plus a per-view presence mask.

The composite (S, 3S, 3) uint8 holds head, left and right side by side (a missing view is a zero
image). `VisionEncoder` cuts it back into the three views, runs one shared conv stem on the views
that are present only, and returns a grid x grid token map per view. Tokens of absent views are zero
and flagged invalid, so every attention that consumes them masks them out: an absent view's pixels
cannot change any output.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as nnf
from numpy.typing import NDArray
from torch import Tensor, nn

from shared.core.views import VIEW_ORDER, composite, view_present
from shared.vlwa.config import VisionConfig
from shared.vlwa.layers import init_convs, sincos_2d

NUM_VIEWS = len(VIEW_ORDER)


def observation_arrays(views: Mapping[str, NDArray | None], size: int) -> tuple[NDArray[np.uint8], NDArray[np.bool_]]:
    """{view: image | None} -> composite (S, 3S, 3) uint8 and presence (3,) bool."""
    return composite(views, size), view_present(views)


def stack_observations(
    composites: Sequence[NDArray[np.uint8]], present: Sequence[NDArray[np.bool_]], size: int
) -> tuple[Tensor, Tensor]:
    """Lists of composites and presence masks -> (B, S, 3S, 3) uint8 and (B, 3) bool tensors."""
    images = np.stack([np.asarray(c) for c in composites])
    if images.dtype != np.uint8 or images.shape[1:] != (size, NUM_VIEWS * size, 3):
        raise ValueError(
            f"observation: composites must be uint8 ({size}, {NUM_VIEWS * size}, 3), "
            f"got {images.dtype} {images.shape[1:]}"
        )
    mask = np.stack([np.asarray(p, dtype=bool) for p in present])
    if mask.shape[1:] != (NUM_VIEWS,):
        raise ValueError(f"observation: presence masks must be ({NUM_VIEWS},), got {mask.shape[1:]}")
    return torch.from_numpy(images), torch.from_numpy(mask)


def split_views(images: Tensor) -> Tensor:
    """(B, S, 3S, 3) uint8 composite -> (B, 3, 3, S, S) float in [-1, 1] (view, channel, row, column)."""
    B, S = images.shape[:2]
    every = torch.ones(B, NUM_VIEWS, dtype=torch.bool)
    return present_views(images, every).reshape(B, NUM_VIEWS, 3, S, S)


def present_views(images: Tensor, present: Tensor) -> Tensor:
    """(B, S, 3S, 3) uint8 composite + (B, 3) presence -> (n, 3, S, S) float in [-1, 1], the present views
    only, in channels-last memory (the composite's own layout).

    Absent views are never converted, and the convolution stem runs 15% faster on channels-last input
    at batch 16 (its first 3-channel layer 4x; measured, benchmarks/act_latency.py), with no copy into
    planar layout first.
    """
    if images.ndim != 4 or images.shape[2] != NUM_VIEWS * images.shape[1] or images.shape[3] != 3:
        raise ValueError(f"observation: composite must be (B, S, {NUM_VIEWS}S, 3), got {tuple(images.shape)}")
    B, S, _, C = images.shape
    x = images.view(B, S, NUM_VIEWS, S, C).transpose(1, 2).reshape(B * NUM_VIEWS, S, S, C)[present.reshape(-1)]
    return x.permute(0, 3, 1, 2).float() / 127.5 - 1.0


class SpatialSoftmax(nn.Module):
    """(n, C, S, S) feature maps -> (n, 2K): the expected (x, y) in [-1, 1] of K learned maps, each a
    softmax over the S*S positions with a learned temperature."""

    def __init__(self, channels: int, keypoints: int, size: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(channels, keypoints, 1)
        self.log_temperature = nn.Parameter(torch.zeros(1))
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, size), torch.linspace(-1, 1, size), indexing="ij")
        self.register_buffer("coords", torch.stack([xs.flatten(), ys.flatten()], dim=1), persistent=False)

    def forward(self, maps: Tensor) -> Tensor:
        weights = (self.conv(maps).flatten(2) / self.log_temperature.exp()).softmax(dim=-1)  # (n, K, S*S)
        return (weights @ self.coords).flatten(1)


class VisionEncoder(nn.Module):
    """(B, S, 3S, 3) uint8 + (B, 3) presence -> tokens (B, 3*g*g, dim) and validity (B, 3*g*g)."""

    def __init__(self, config: VisionConfig) -> None:
        super().__init__()
        self.config = config
        layers: list[nn.Module] = []
        c_in = 3
        for c in config.channels:
            # GroupNorm over each view's feature maps: it removes what the whole view shares (table,
            # background), so the few pixels of a small object make an O(1) difference to the tokens
            # from the start instead of a 5% perturbation the expert first has to learn to amplify.
            layers += [nn.Conv2d(c_in, c, 3, stride=2, padding=1), nn.GroupNorm(min(8, c), c), nn.GELU()]
            c_in = c
        self.stem = nn.Sequential(*layers)
        init_convs(self.stem)
        self.proj = nn.Linear(c_in, config.dim)
        self.norm = nn.LayerNorm(config.dim)
        # The keypoint token: expected coordinates of K learned maps, projected to one token (or none).
        self.keypoint_token = (
            nn.Sequential(
                SpatialSoftmax(c_in, config.keypoints, config.image_size // 2 ** len(config.channels)),
                nn.Linear(2 * config.keypoints, config.dim),
            )
            if config.keypoints
            else None
        )
        # One learned embedding per (view, token), added after the LayerNorm and initialised at unit
        # scale: a 2-D sin-cos code of the cell (zero for the keypoint token) plus a random code of the
        # view. With the usual 0.02 init, a token's position is a tiny fraction of its content and
        # attention pooling cannot tell where an object is for a long time (measured: no progress in
        # 300 steps; with this, fast).
        cells = sincos_2d(config.grid, config.dim)
        extra = torch.zeros(config.tokens_per_view - len(cells), config.dim)
        table = torch.cat([cells, extra])[None] + torch.randn(NUM_VIEWS, 1, config.dim) * 0.5
        self.pos = nn.Parameter(table.reshape(NUM_VIEWS * config.tokens_per_view, config.dim))

    def forward(self, images: Tensor, present: Tensor) -> tuple[Tensor, Tensor]:
        cfg = self.config
        B = images.shape[0]
        if images.shape[1] != cfg.image_size:
            raise ValueError(f"vision: expected {cfg.image_size}px views, got {images.shape[1]}px")
        keep = present.reshape(-1)
        # Only present views go through the stem, so absent pixels never enter the computation.
        maps = self.stem(present_views(images, present))
        feats = self.proj(nnf.adaptive_avg_pool2d(maps, cfg.grid).flatten(2).transpose(1, 2))  # (n, g*g, d)
        if self.keypoint_token is not None:
            feats = torch.cat([feats, self.keypoint_token(maps)[:, None]], dim=1)
        pos = self.pos.view(NUM_VIEWS, cfg.tokens_per_view, cfg.dim)[keep.nonzero()[:, 0] % NUM_VIEWS]
        tokens = feats.new_zeros(B * NUM_VIEWS, cfg.tokens_per_view, cfg.dim)
        tokens[keep] = self.norm(feats) + pos
        valid = keep.view(B, NUM_VIEWS, 1).expand(B, NUM_VIEWS, cfg.tokens_per_view)
        return tokens.view(B, NUM_VIEWS * cfg.tokens_per_view, cfg.dim), valid.reshape(B, -1)


@dataclass(frozen=True)
class Observation:
    """What the model sees at time t: the composite, its view mask and the instruction tokens."""

    images: Tensor  # (B, S, 3S, 3) uint8
    present: Tensor  # (B, 3) bool
    text_ids: Tensor  # (B, L) long, [BOS] first, [PAD] after the text
    text_valid: Tensor  # (B, L) bool

    def __len__(self) -> int:
        return self.images.shape[0]

    def __getitem__(self, index: Tensor | slice) -> Observation:
        return Observation(self.images[index], self.present[index], self.text_ids[index], self.text_valid[index])

    def truncate_text(self, length: int) -> Observation:
        """At most `length` text positions (components may keep different text lengths)."""
        if self.text_ids.shape[1] <= length:
            return self
        return Observation(self.images, self.present, self.text_ids[:, :length], self.text_valid[:, :length])

    def trim_text(self) -> Observation:
        """Drop trailing text positions that are padding in every row (they change no output)."""
        n = int(self.text_valid.any(0).sum())
        return Observation(self.images, self.present, self.text_ids[:, :n], self.text_valid[:, :n])

    @staticmethod
    def concat(items: Sequence[Observation]) -> Observation:
        return Observation(*(torch.cat([getattr(o, f) for o in items]) for f in _OBS_FIELDS))


_OBS_FIELDS = ("images", "present", "text_ids", "text_valid")
