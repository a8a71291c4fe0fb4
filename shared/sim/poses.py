"""Single-pose conversions on the per-step hot path, computed with MuJoCo's C functions.

They return exactly what `shared.core.geometry.matrix_to_pose6` / `axis_angle_to_matrix` give (the tests check
it), but a numpy batch function costs 30-80 us for one pose; these cost a few microseconds, which is a
visible share of the env's per-step budget (`benchmarks/sim_throughput.py`).
"""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]


def pose_matrix(R: NDArray[np.floating], p: NDArray[np.floating]) -> F64:
    """(4, 4) pose from a rotation (3, 3) or (9,) and a position (3,)."""
    T = np.empty((4, 4))
    T[:3, :3] = np.reshape(R, (3, 3))
    T[:3, 3] = p
    T[3] = (0.0, 0.0, 0.0, 1.0)
    return T


def pose6(T: F64) -> F64:
    """(4, 4) -> (6,) position + axis-angle with angle in [0, pi]."""
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(T[:3, :3]).ravel())
    out = np.empty(6)
    out[:3] = T[:3, 3]
    # quat2Vel over unit time is the rotation vector; it wraps angles past pi (the w < 0 half).
    mujoco.mju_quat2Vel(out[3:], q, 1.0)
    return out


def rotvec_quat(rotvec: NDArray[np.floating]) -> F64:
    """(3,) axis-angle -> unit quaternion (4,), w first."""
    q = np.array([1.0, 0.0, 0.0, 0.0])
    mujoco.mju_quatIntegrate(q, np.asarray(rotvec, dtype=np.float64), 1.0)
    return q
