"""Residual adapters: the inner loop's small network that refines the VLWA's chunk (the interface).

The VLWA stays frozen; an edge actor trains a `ResidualActor` and announces it (an inline blob on
`shared.keys.adapter(name)`); the inference service applies it on top of the base chunk when a request
names it. Both sides call `apply_residual`, so "base plus residual" means the same thing everywhere.

The residual lives in a downsampled low-dimensional space: `knots` values for each of a few canonical
dimensions (default: right end-effector translation and gripper), bounded to [-bound, bound] and
linearly interpolated over the chunk. The last layer starts at zero, so a fresh adapter is exactly
the base policy. Inputs: the reference chunk at those dimensions, the VLWA's visual embedding and the
(130,) canonical state. On the wire an adapter is a bundle (`shared.artifacts`) holding
``config.json`` and ``weights.safetensors`` (`to_blob` / `from_blob`); no pickle.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np
import safetensors.torch
import torch
from torch import Tensor, nn

from shared.artifacts import bundle_files, read_bundle
from shared.canonical import CANONICAL_DIM, slot
from shared.vlwa.config import from_dict, to_dict

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "weights.safetensors"


def _default_dims() -> tuple[int, ...]:
    pose, grip = slot("right.ee_pose"), slot("right.gripper")
    return (*range(pose.start, pose.start + 3), grip.start)


@dataclass(frozen=True)
class ResidualConfig:
    embedding_dim: int = 128
    """size of the VLWA embedding (`ActResult.embedding`)"""
    horizon: int = 16
    """H of the chunks it refines"""
    dims: tuple[int, ...] = field(default_factory=_default_dims)
    """canonical indices the residual acts on (others are left as the VLWA chose them)"""
    knots: int = 4
    """residual values per dimension, spread evenly over the chunk and interpolated linearly"""
    hidden: tuple[int, ...] = (256, 256)
    bound: float = 0.05
    """largest residual, in canonical units (m for positions, fraction for the gripper)"""

    def __post_init__(self) -> None:
        if not self.dims or len(set(self.dims)) != len(self.dims):
            raise ValueError(f"residual: dims must be distinct canonical indices, got {self.dims}")
        if any(not 0 <= d < CANONICAL_DIM for d in self.dims):
            raise ValueError(f"residual: dims must lie in [0, {CANONICAL_DIM}), got {self.dims}")
        if not 1 <= self.knots <= self.horizon:
            raise ValueError(f"residual: knots must be in [1, horizon={self.horizon}], got {self.knots}")
        if self.bound <= 0 or self.embedding_dim < 1 or any(h < 1 for h in self.hidden):
            raise ValueError("residual: bound, embedding_dim and hidden widths must be positive")


def interpolation_matrix(horizon: int, knots: int) -> Tensor:
    """(H, knots) weights: chunk step i is the linear interpolation of the knots around it."""
    if knots == 1:
        return torch.ones(horizon, 1)
    t = torch.linspace(0, knots - 1, horizon)
    left = t.floor().clamp(max=knots - 2).long()
    frac = t - left
    W = torch.zeros(horizon, knots)
    W[torch.arange(horizon), left] = 1 - frac
    W[torch.arange(horizon), left + 1] = frac
    return W


class ResidualActor(nn.Module):
    """(reference (B, H, 130), embedding (B, E), state (B, 130)) -> low-dim residual (B, knots, len(dims))."""

    def __init__(self, config: ResidualConfig) -> None:
        super().__init__()
        self.config = config
        D = len(config.dims)
        layers: list[nn.Module] = []
        width = config.embedding_dim + CANONICAL_DIM + config.horizon * D
        for h in config.hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        self.body = nn.Sequential(*layers)
        self.head = nn.Linear(width, config.knots * D)
        nn.init.zeros_(self.head.weight)  # start exactly at the base policy
        nn.init.zeros_(self.head.bias)
        self.register_buffer("dims", torch.tensor(config.dims), persistent=False)
        self.register_buffer("interp", interpolation_matrix(config.horizon, config.knots), persistent=False)

    def forward(self, reference: Tensor, embedding: Tensor, state: Tensor) -> Tensor:
        cfg = self.config
        x = torch.cat([embedding, state, reference[:, :, self.dims].flatten(1)], dim=1)
        out = self.head(self.body(x)).view(-1, cfg.knots, len(cfg.dims))
        return cfg.bound * torch.tanh(out)

    def expand(self, low: Tensor) -> Tensor:
        """(B, knots, D) -> (B, H, 130) residual chunk, zero outside `dims`."""
        delta = low.new_zeros(low.shape[0], self.config.horizon, CANONICAL_DIM)
        delta[:, :, self.dims] = self.interp @ low
        return delta


@torch.inference_mode()
def apply_residual(
    actor: ResidualActor, reference: np.ndarray, embedding: np.ndarray, state: np.ndarray, mask: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Base plus residual: (B, H, 130) reference chunks, (B, E) embeddings, (B, 130) canonical states and
    (B, 130) embodiment masks -> the refined chunks (B, H, 130) and the low-dim residuals (B, knots, D)."""
    ref = torch.as_tensor(reference, dtype=torch.float32)
    low = actor(ref, torch.as_tensor(embedding, dtype=torch.float32), torch.as_tensor(state, dtype=torch.float32))
    refined = (ref + actor.expand(low)) * torch.as_tensor(mask, dtype=torch.float32)[:, None, :]
    return refined.numpy(), low.numpy()


def to_blob(actor: ResidualActor) -> bytes:
    """An adapter as one bundle (what an edge actor announces)."""
    weights = {k: v.detach().contiguous() for k, v in actor.state_dict().items()}
    return bundle_files(
        {
            CONFIG_FILE: json.dumps(to_dict(actor.config)).encode(),
            WEIGHTS_FILE: safetensors.torch.save(weights),
        }
    )


def from_blob(blob: bytes) -> ResidualActor:
    """Inverse of `to_blob`; a bundle with the wrong files, config or tensors raises ValueError."""
    files = read_bundle(blob)
    missing = {CONFIG_FILE, WEIGHTS_FILE} - set(files)
    if missing:
        raise ValueError(f"residual adapter bundle lacks {sorted(missing)}")
    actor = ResidualActor(from_dict(ResidualConfig, json.loads(files[CONFIG_FILE])))
    try:
        actor.load_state_dict(safetensors.torch.load(files[WEIGHTS_FILE]))
    except (RuntimeError, safetensors.SafetensorError) as exc:
        raise ValueError(f"residual adapter weights do not fit its config: {exc}") from None
    return actor.eval()
