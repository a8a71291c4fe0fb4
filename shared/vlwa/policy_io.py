"""What goes into and comes out of `VLWAPolicy`: requests, results, training samples and batches, and
the provenance (`PolicyInfo`) a checkpoint records."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from shared.vlwa.observation import Observation


@dataclass(frozen=True)
class PolicyInfo:
    """Where a policy comes from: its version, its parent's, and a summary of its training data."""

    version: str = "unversioned"
    parent_version: str | None = None
    data_summary: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class PolicyRequest:
    """One observation for the model to act on (what the inference service makes of a wire `ActRequest`).

    `state` is the embodiment's native (d_e,) state (NaN = not measured). `prefix` asks for real-time
    chunking (`shared.vlwa.rtc`): the previous chunk's (P, d_e) native targets that had not run when this
    observation was taken (P <= H; ee poses in this request's conditioning camera frame), of which `delay`
    run before the new chunk can; the new chunk then begins with exactly those `delay` targets and leaves
    the rest of the previous plan smoothly."""

    views: Mapping[str, NDArray | None]
    instruction: str
    state: NDArray
    embodiment: str
    prefix: NDArray | None = None
    delay: int = 0


@dataclass(frozen=True)
class ActResult:
    native: NDArray[np.float64]
    """(H, d_e) native targets; ee poses in the conditioning camera frame (canonical action space)."""
    canonical: NDArray[np.float32]
    """(H, 130) the chunk in the policy's action representation, unnormalised, zero outside `mask`."""
    mask: NDArray[np.float32]
    """(130,) the dimensions this embodiment has."""
    embedding: NDArray[np.float32]
    """(d,) the visual/semantic embedding (same as `VLWAPolicy.embedding`)."""
    version: str


@dataclass(frozen=True)
class TrainSample:
    """One training example; the supervision it carries decides which loss terms it enters.

    action/action_mask: (H, 130) target in the policy's action representation, unnormalised, built
    with `policy.action_space.chunk(...)`; None for samples without actions (e.g. VQA).
    answer: the VQA answer to `text` (then `text` is the question); None otherwise.
    object_offset: (3,) the current subtask's object (the one to pick, then its destination) minus the
    tool position in the head-camera frame (metres),
    the target of the object-offset head; None where the simulator does not define it.
    """

    composite: NDArray[np.uint8]
    present: NDArray[np.bool_]
    text: str
    embodiment: str
    state: NDArray
    action: NDArray | None = None
    action_mask: NDArray | None = None
    answer: str | None = None
    object_offset: NDArray | None = None


@dataclass(frozen=True)
class PolicyBatch:
    """Model-ready tensors (normalised). Index with a tensor/slice to take a sub-batch."""

    obs: Observation  # composite, view mask, text (the instruction, or the question of a VQA sample)
    state: Tensor  # (B, 130) normalised
    state_mask: Tensor  # (B, 130)
    action: Tensor  # (B, H, 130) normalised (zeros where has_action is False)
    action_mask: Tensor  # (B, H, 130)
    has_action: Tensor  # (B,) bool
    fast_ids: Tensor  # (B, L_fast) long, FAST tokens ending in [EOS] (truncated to the decoder length)
    fast_valid: Tensor  # (B, L_fast) bool
    has_fast: Tensor  # (B,) bool
    answer_ids: Tensor  # (B, L_answer) long
    answer_valid: Tensor  # (B, L_answer) bool
    has_vqa: Tensor  # (B,) bool
    object_offset: Tensor  # (B, 3) metres (zeros where has_object is False)
    has_object: Tensor  # (B,) bool
    wm_features: Tensor | None = None  # (B, L_W, d_W) frozen D_t, see `VLWAPolicy.precompute_wm_features`
    wm_valid: Tensor | None = None  # (B, L_W) bool

    def __len__(self) -> int:
        return len(self.obs)

    def __getitem__(self, index: Tensor | slice) -> PolicyBatch:
        return PolicyBatch(
            **{f.name: (None if (v := getattr(self, f.name)) is None else v[index]) for f in dataclasses.fields(self)}
        )

    @staticmethod
    def concat(batches: list[PolicyBatch]) -> PolicyBatch:
        def cat(name: str) -> Tensor | Observation | None:
            values = [getattr(b, name) for b in batches]
            if any(v is None for v in values):
                return None
            if name == "obs":
                return Observation.concat(values)
            return torch.cat(values)

        return PolicyBatch(**{f.name: cat(f.name) for f in dataclasses.fields(PolicyBatch)})
