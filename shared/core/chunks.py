"""Action chunks in the canonical space: adaptor + camera-frame chunk-relative end-effector poses.

A canonical action chunk is what the policy predicts: `Phi_e` applied to the native chunk, with every
``*.ee_pose`` slot replaced by the pose of the target relative to the conditioning end-effector E_t
(`shared.core.geometry.to_chunk_relative`). Joint and gripper slots stay absolute.

`canonicalize_chunk` is used to build training targets; `decanonicalize_chunk` is its deployment
inverse, giving native targets whose ee poses are in the conditioning camera frame C_t.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shared.core.canonical import CANONICAL_DIM
from shared.core.embodiments import Embodiment
from shared.core.geometry import from_chunk_relative, matrix_to_pose6, pose6_to_matrix, to_chunk_relative


def canonicalize_state(embodiment: Embodiment, state: ArrayLike) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """(d_e,) native state -> canonical (130,) and mask (130,)."""
    canon, mask = embodiment.to_canonical(np.asarray(state, dtype=np.float64)[None])
    return canon[0], mask[0]


def canonicalize_chunk(
    embodiment: Embodiment,
    actions: ArrayLike,
    state: ArrayLike,
    cam_world_t: ArrayLike,
    cam_world_targets: ArrayLike,
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Native chunk -> canonical chunk with chunk-relative ee poses.

    Args:
        actions: (H, d_e) native targets; ee poses in the camera frame of each target's timestep.
        state: (d_e,) native conditioning state; ee poses in C_t.
        cam_world_t: (4, 4) pose of C_t in the reference frame W.
        cam_world_targets: (H, 4, 4) poses of C_{t_i} in W.

    Returns:
        canonical (H, 130) and mask (H, 130). A pose with any NaN (not measured) is masked out whole.
    """
    actions = np.array(actions, dtype=np.float64)
    state = np.asarray(state, dtype=np.float64)
    for slot in embodiment.pose_slots():
        sl = embodiment.native_slices[slot]
        ok = ~np.isnan(actions[:, sl]).any(axis=1)
        if np.isnan(state[sl]).any():
            ok[:] = False
        rel = np.full((len(actions), 6), np.nan)
        if ok.any():
            rel[ok] = to_chunk_relative(
                pose6_to_matrix(state[sl]),
                pose6_to_matrix(actions[ok, sl]),
                cam_world_t,
                np.asarray(cam_world_targets, dtype=np.float64)[ok],
            )
        actions[:, sl] = rel
    return embodiment.to_canonical(actions)


def decanonicalize_chunk(embodiment: Embodiment, canonical: ArrayLike, state: ArrayLike) -> NDArray[np.float64]:
    """Canonical chunk (H, 130) -> native (H, d_e) targets, ee poses in the conditioning camera frame C_t."""
    return decanonicalize_chunks(embodiment, np.asarray(canonical)[None], np.asarray(state)[None])[0]


def decanonicalize_chunks(embodiment: Embodiment, canonical: ArrayLike, states: ArrayLike) -> NDArray[np.float64]:
    """`decanonicalize_chunk` of N chunks (N, H, 130) with their states (N, d_e) at once -> (N, H, d_e).

    One batched pose conversion instead of N small ones: the per-call numpy overhead made the loop a
    tenth of a batch-16 policy call."""
    c = np.asarray(canonical, dtype=np.float64)
    states = np.asarray(states, dtype=np.float64)
    if c.ndim != 3 or states.shape != (len(c), embodiment.native_dim):
        raise ValueError(
            f"decanonicalize: need (N, H, {CANONICAL_DIM}) chunks and (N, {embodiment.native_dim}) states, "
            f"got {c.shape} and {states.shape}"
        )
    N, H = c.shape[:2]
    native = embodiment.from_canonical(c.reshape(N * H, -1)).reshape(N, H, -1)
    for slot in embodiment.pose_slots():
        sl = embodiment.native_slices[slot]
        native[:, :, sl] = matrix_to_pose6(from_chunk_relative(native[:, :, sl], pose6_to_matrix(states[:, sl])))
    return native


def move_poses(embodiment: Embodiment, native: ArrayLike, transform: ArrayLike) -> NDArray[np.float64]:
    """(H, d_e) native rows with every ee pose premultiplied by the rigid `transform`: world_T_cam takes poses in
    that camera's frame to the world, its inverse takes world poses into the camera's frame. Joints, grippers
    and fingertips (wrist frame) stay as they are."""
    out = np.array(native, dtype=np.float64)
    T = np.asarray(transform, dtype=np.float64)
    for slot in embodiment.pose_slots():
        sl = embodiment.native_slices[slot]
        out[:, sl] = matrix_to_pose6(T @ pose6_to_matrix(out[:, sl]))
    return out
