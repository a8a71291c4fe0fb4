"""Residual adapters: the inner loop's small network that refines the VLWA's chunk.

The VLWA stays frozen; an edge actor trains a `ResidualActor` and announces it (an inline blob on
`shared.wire.keys.adapter(name)`); the inference service applies it on top of the base chunk when a request
names it. Both sides call `apply_residual`, so "base plus residual" means the same thing everywhere.

The residual lives in a downsampled low-dimensional space: `knots` values for each of a few canonical
dimensions (default: right end-effector translation and gripper), each bounded (`dim_bounds`) and
linearly interpolated over the chunk (`interpolation_matrix`). The last layer starts at zero, so a fresh
adapter is exactly the base policy. Inputs: the reference chunk at those dimensions, the VLWA's visual
embedding and the (130,) canonical state, standardised by shift/scale buffers that travel with the
weights. On the wire an adapter is a bundle (`shared.weights.artifacts`) holding ``config.json`` and
``weights.safetensors`` (`to_blob` / `from_blob`); no pickle.

The executed part of a chunk is usually a prefix of K < H steps. `knot_fit` maps K executed low-dim
steps back to the knots (least squares, minimum norm), which is how the edge's critic sees an executed
action (also an operator's); `executed_projector` is the same map applied to a knot vector (what of a
residual the executed prefix actually expresses).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np
import safetensors.torch
import torch
from numpy.typing import NDArray
from torch import Tensor, nn

from shared.core.canonical import CANONICAL_DIM, slot
from shared.vlwa.config import from_dict, to_dict
from shared.weights.artifacts import bundle_files, read_bundle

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
    bounds: tuple[float, ...] = ()
    """per-dimension largest residuals in `dims` order (metres and gripper fractions differ in scale);
    empty: `bound` for every dimension"""
    explore_std: float = 0.0
    """std of the Gaussian noise added to the residual of an explore-mode request, as a fraction of
    each dimension's bound (clipped to it afterwards); eval-mode requests always get the deterministic residual"""

    def __post_init__(self) -> None:
        if not self.dims or len(set(self.dims)) != len(self.dims):
            raise ValueError(f"residual: dims must be distinct canonical indices, got {self.dims}")
        if any(not 0 <= d < CANONICAL_DIM for d in self.dims):
            raise ValueError(f"residual: dims must lie in [0, {CANONICAL_DIM}), got {self.dims}")
        if not 1 <= self.knots <= self.horizon:
            raise ValueError(f"residual: knots must be in [1, horizon={self.horizon}], got {self.knots}")
        if self.bound <= 0 or self.embedding_dim < 1 or any(h < 1 for h in self.hidden):
            raise ValueError("residual: bound, embedding_dim and hidden widths must be positive")
        if self.bounds and (len(self.bounds) != len(self.dims) or min(self.bounds) <= 0):
            raise ValueError(f"residual: bounds must be {len(self.dims)} positive values (one per dim): {self.bounds}")
        if not 0.0 <= self.explore_std <= 1.0:
            raise ValueError(f"residual: explore_std must be in [0, 1], got {self.explore_std}")

    @property
    def dim_bounds(self) -> tuple[float, ...]:
        """The largest residual of each dimension, in `dims` order."""
        return self.bounds or (self.bound,) * len(self.dims)

    @property
    def input_dim(self) -> int:
        """Width of the actor's (and the edge critic's) observation: embedding, state, low-dim reference."""
        return self.embedding_dim + CANONICAL_DIM + self.horizon * len(self.dims)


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


def knot_fit(horizon: int, knots: int, steps: int) -> NDArray[np.float64]:
    """(knots, steps): the least-squares (minimum-norm) knots whose interpolation best matches a low-dim
    sequence over the first `steps` chunk steps. Knots that no executed step depends on come out zero."""
    if not 1 <= steps <= horizon:
        raise ValueError(f"steps must be in [1, horizon={horizon}], got {steps}")
    W = interpolation_matrix(horizon, knots).double().numpy()[:steps]
    return np.linalg.pinv(W)


def executed_projector(horizon: int, knots: int, steps: int) -> NDArray[np.float64]:
    """(knots, knots): a knot vector -> the knots `knot_fit` recovers from its first `steps` steps
    (an orthogonal projection: idempotent, the identity when `steps` determines every knot)."""
    W = interpolation_matrix(horizon, knots).double().numpy()[:steps]
    return knot_fit(horizon, knots, steps) @ W


def executed_knots(
    executed: NDArray[np.floating], reference: NDArray[np.floating], horizon: int, knots: int
) -> NDArray[np.float64]:
    """Low-dim executed steps (K, D) minus the reference's first K steps (K or more, D) -> knots (knots, D):
    the residual that, added to the reference, best reproduces what was executed."""
    executed = np.asarray(executed, dtype=np.float64)
    steps = len(executed)
    delta = executed - np.asarray(reference, dtype=np.float64)[:steps]
    return knot_fit(horizon, knots, steps) @ delta


class ResidualActor(nn.Module):
    """(reference (B, H, 130), embedding (B, E), state (B, 130)) -> low-dim residual (B, knots, len(dims))."""

    def __init__(self, config: ResidualConfig) -> None:
        super().__init__()
        self.config = config
        D = len(config.dims)
        layers: list[nn.Module] = []
        width = config.input_dim
        # Standardisation of the inputs (set once by the trainer from its data; saved with the weights).
        self.register_buffer("input_shift", torch.zeros(width))
        self.register_buffer("input_scale", torch.ones(width))
        for h in config.hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        self.body = nn.Sequential(*layers)
        self.head = nn.Linear(width, config.knots * D)
        nn.init.zeros_(self.head.weight)  # start exactly at the base policy
        nn.init.zeros_(self.head.bias)
        self.register_buffer("dims", torch.tensor(config.dims), persistent=False)
        self.register_buffer("bounds", torch.tensor(config.dim_bounds), persistent=False)
        self.register_buffer("interp", interpolation_matrix(config.horizon, config.knots), persistent=False)

    def inputs(self, reference_low: Tensor, embedding: Tensor, state: Tensor) -> Tensor:
        """(B, H, D) low-dim reference, (B, E), (B, 130) -> standardised (B, input_dim) observation."""
        x = torch.cat([embedding, state, reference_low.flatten(1)], dim=1)
        return (x - self.input_shift) / self.input_scale

    def act_low(self, reference_low: Tensor, embedding: Tensor, state: Tensor) -> Tensor:
        """The residual from the low-dim reference (B, H, D): (B, knots, D) within each dimension's bound."""
        cfg = self.config
        out = self.head(self.body(self.inputs(reference_low, embedding, state))).view(-1, cfg.knots, len(cfg.dims))
        return self.bounds * torch.tanh(out)

    def forward(self, reference: Tensor, embedding: Tensor, state: Tensor) -> Tensor:
        return self.act_low(reference[:, :, self.dims], embedding, state)

    def expand(self, low: Tensor) -> Tensor:
        """(B, knots, D) -> (B, H, 130) residual chunk, zero outside `dims`."""
        delta = low.new_zeros(low.shape[0], self.config.horizon, CANONICAL_DIM)
        delta[:, :, self.dims] = self.interp @ low
        return delta

    @torch.no_grad()
    def set_input_stats(self, shift: Tensor, scale: Tensor, min_scale: float = 1e-3) -> None:
        """Standardise inputs by (x - shift) / scale; scales below `min_scale` (constant inputs) become 1."""
        scale = torch.where(scale < min_scale, torch.ones_like(scale), scale)
        self.input_shift.copy_(shift)
        self.input_scale.copy_(scale)


@torch.inference_mode()
def apply_residual(
    actor: ResidualActor,
    reference: np.ndarray,
    embedding: np.ndarray,
    state: np.ndarray,
    mask: np.ndarray,
    *,
    explore: np.ndarray | None = None,
    generator: torch.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Base plus residual: (B, H, 130) reference chunks, (B, E) embeddings, (B, 130) canonical states and
    (B, 130) embodiment masks -> the refined chunks (B, H, 130) and the low-dim residuals (B, knots, D).

    `explore` (B,) bool marks explore-mode rows: they get the config's exploration noise (if any)."""
    ref = torch.as_tensor(reference, dtype=torch.float32)
    low = actor(ref, torch.as_tensor(embedding, dtype=torch.float32), torch.as_tensor(state, dtype=torch.float32))
    cfg = actor.config
    if explore is not None and cfg.explore_std > 0 and bool(np.any(explore)):
        noise = torch.randn(low.shape, generator=generator) * (cfg.explore_std * actor.bounds)
        rows = torch.as_tensor(np.asarray(explore, dtype=bool))
        low = torch.where(rows[:, None, None], (low + noise).clamp(-actor.bounds, actor.bounds), low)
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
