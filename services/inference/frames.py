"""Camera-frame chunks to the world frame, and the check that a client's camera pose is a rigid transform."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shared.core.embodiments import Embodiment
from shared.core.geometry import matrix_to_pose6, pose6_to_matrix

RIGID_TOL = 1e-3


def rigid_transform_error(T: ArrayLike) -> str | None:
    """Why (4, 4) `T` is not a rigid transform (finite, orthonormal rotation with det +1, last row 0 0 0 1), or None."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        return f"must be 4x4, got {T.shape}"
    if not np.isfinite(T).all():
        return "must be finite"
    if np.abs(T[3] - [0.0, 0.0, 0.0, 1.0]).max() > RIGID_TOL:
        return "last row must be 0 0 0 1"
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > RIGID_TOL or np.linalg.det(R) < 0:
        return "rotation block must be orthonormal with determinant +1"
    return None


def native_to_world(embodiment: Embodiment, native: ArrayLike, camera_world: ArrayLike) -> NDArray[np.float64]:
    """(H, d_e) chunk with ee poses in the conditioning camera frame -> the same with ee poses in the world.

    Only pose fields move (``world_T_ee = world_T_cam @ cam_T_ee``); joints, grippers and fingertips (wrist
    frame) stay as they are.
    """
    out = np.array(native, dtype=np.float64)
    T = np.asarray(camera_world, dtype=np.float64)
    for slot in embodiment.pose_slots():
        sl = embodiment.native_slices[slot]
        out[:, sl] = matrix_to_pose6(T @ pose6_to_matrix(out[:, sl]))
    return out
