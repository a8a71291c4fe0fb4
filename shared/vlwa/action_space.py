"""The policy's action representation: explicit alignment, or the "no explicit alignment" ablation.

- `canonical` (the paper's): the 130-D canonical slots with camera-frame chunk-relative ee poses
  (`shared.core.chunks`); deployment gives native targets with ee poses in the conditioning camera frame.
- `padded` (ablation): native dimensions at [0, d_e), zero-padded to 130 (`Embodiment.to_padded`), no
  canonical slots and absolute (camera-frame) ee poses, so the same dimension means different things
  on different embodiments.

Trainers build targets with `chunk` and the policy decodes with `native`: one code path each way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shared.core.canonical import CANONICAL_DIM
from shared.core.chunks import canonicalize_chunk, canonicalize_state, decanonicalize_chunks
from shared.core.embodiments import Embodiment
from shared.vlwa.config import ActionSpaceName

F32 = NDArray[np.float32]


@dataclass(frozen=True)
class ActionSpace:
    name: ActionSpaceName

    def __post_init__(self) -> None:
        if self.name not in ("canonical", "padded"):
            raise ValueError(f"unknown action space {self.name!r}; known: canonical, padded")

    def state(self, embodiment: Embodiment, state: ArrayLike) -> tuple[F32, F32]:
        """Native (d_e,) state -> (130,) vector and mask."""
        x = _native_vector(embodiment, state, "state")
        if self.name == "canonical":
            return canonicalize_state(embodiment, x)
        vec, mask = embodiment.to_padded(x[None])
        return vec[0], mask[0]

    def chunk(
        self,
        embodiment: Embodiment,
        actions: ArrayLike,
        state: ArrayLike,
        cam_world_t: ArrayLike,
        cam_world_targets: ArrayLike,
    ) -> tuple[F32, F32]:
        """Native (H, d_e) targets -> (H, 130) training target and mask (camera poses: see `shared.core.chunks`)."""
        if self.name == "canonical":
            return canonicalize_chunk(embodiment, actions, state, cam_world_t, cam_world_targets)
        return embodiment.to_padded(actions)

    def native(self, embodiment: Embodiment, chunk: ArrayLike, state: ArrayLike) -> NDArray[np.float64]:
        """(H, 130) predicted chunk -> native (H, d_e) targets."""
        return self.native_batch(embodiment, np.asarray(chunk)[None], np.asarray(state)[None])[0]

    def native_batch(self, embodiment: Embodiment, chunks: ArrayLike, states: ArrayLike) -> NDArray[np.float64]:
        """(N, H, 130) predicted chunks of one embodiment with their states (N, d_e) -> (N, H, d_e)."""
        if self.name == "canonical":
            return decanonicalize_chunks(embodiment, chunks, states)
        c = np.asarray(chunks)
        return embodiment.from_padded(c.reshape(-1, c.shape[-1])).reshape(*c.shape[:2], -1)

    def mask(self, embodiment: Embodiment) -> F32:
        """(130,) dimensions this embodiment has in this representation."""
        if self.name == "canonical":
            return embodiment.mask
        m = np.zeros(CANONICAL_DIM, np.float32)
        m[: embodiment.native_dim] = 1.0
        return m


def _native_vector(embodiment: Embodiment, state: ArrayLike, what: str) -> NDArray[np.float64]:
    x = np.asarray(state, dtype=np.float64)
    if x.shape != (embodiment.native_dim,):
        raise ValueError(f"{what}: {embodiment.name} expects ({embodiment.native_dim},), got {x.shape}")
    return x
