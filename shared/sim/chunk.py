"""Playing a canonical action chunk (the policy's output) in a `TandemEnv`."""

from __future__ import annotations

from collections.abc import Iterator
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from shared.core.chunks import decanonicalize_chunk
from shared.core.geometry import matrix_to_pose6, pose6_to_matrix, se3_inverse

if TYPE_CHECKING:
    from shared.sim.env import TandemEnv


class StepResult(NamedTuple):
    obs: dict[str, Any]
    reward: float
    terminated: bool
    truncated: bool
    info: dict[str, Any]


def execute_chunk(env: TandemEnv, canonical_chunk: ArrayLike, steps: int | None = None) -> list[StepResult]:
    """Play a chunk to its end (see `iter_chunk`)."""
    return list(iter_chunk(env, canonical_chunk, steps))


def iter_chunk(env: TandemEnv, canonical_chunk: ArrayLike, steps: int | None = None) -> Iterator[StepResult]:
    """Decanonicalize `canonical_chunk` (H, 130) against the state at chunk start and step its first
    `steps` actions (all H by default), stopping early when the episode ends.

    `shared.core.chunks.decanonicalize_chunk` returns ee targets in the head-camera frame C_t of the chunk
    start; each is mapped to the world with C_t's pose and back into the head-camera frame of the step
    that executes it (identical for a fixed head camera, correct for a moving one). One step per
    iteration, so that a caller can stop between steps (an operator's stop or takeover).
    """
    if env.last_obs is None or env.last_info is None:
        raise RuntimeError("execute_chunk needs an env that has been reset")
    chunk = np.asarray(canonical_chunk, dtype=np.float64)
    if chunk.ndim != 2 or chunk.shape[1] != 130:
        raise ValueError(f"canonical_chunk must be (H, 130), got {chunk.shape}")
    n = len(chunk) if steps is None else steps
    if not 0 <= n <= len(chunk):
        raise ValueError(f"steps must be in [0, {len(chunk)}], got {steps}")
    emb = env.embodiment
    native = decanonicalize_chunk(emb, chunk, env.last_obs["state"])
    cam_t = env.last_info["cam_world"]["head"]
    targets_world = {slot: cam_t @ pose6_to_matrix(native[:, emb.native_slices[slot]]) for slot in emb.pose_slots()}
    for i in range(n):
        action = native[i].copy()
        cam_inv = se3_inverse(env.last_info["cam_world"]["head"])
        for slot, T in targets_world.items():
            action[emb.native_slices[slot]] = matrix_to_pose6(cam_inv @ T[i])
        obs, reward, terminated, truncated, info = env.step(action.astype(np.float32))
        yield StepResult(obs, float(reward), terminated, truncated, info)
        if terminated or truncated:
            return
