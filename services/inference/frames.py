"""Whether a client's camera pose is a rigid transform (chunks then move with `shared.core.chunks.move_poses`)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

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
