"""Rigid-body geometry: rotation conversions, SE(3), and the camera-frame chunk-relative action.

Conventions:
- Quaternions are MuJoCo's (w, x, y, z), unit norm, returned with w >= 0.
- Axis-angle ("rotation vector") is axis * angle with angle in [0, pi] unless unwrapped over time.
- Poses are 4x4 homogeneous matrices; ``T_ab`` is the pose of frame b in frame a (maps b-coordinates
  to a-coordinates), so ``T_ac = T_ab @ T_bc``.
- A "pose6" is position (3) followed by axis-angle (3), the layout of the canonical ``ee_pose`` slots.

All functions are pure and accept leading batch dimensions.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

F64 = NDArray[np.float64]

_SMALL_ANGLE = 1e-6


def _as_f64(x: ArrayLike) -> F64:
    return np.asarray(x, dtype=np.float64)


def skew(v: ArrayLike) -> F64:
    """(..., 3) -> (..., 3, 3) cross-product matrix, ``skew(a) @ b == cross(a, b)``."""
    v = _as_f64(v)
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], axis=-2)


def axis_angle_to_matrix(rotvec: ArrayLike) -> F64:
    """(..., 3) rotation vectors -> (..., 3, 3) rotation matrices (Rodrigues, Taylor series near 0)."""
    rotvec = _as_f64(rotvec)
    theta = np.linalg.norm(rotvec, axis=-1)[..., None, None]
    K = skew(rotvec)
    small = theta < _SMALL_ANGLE
    safe = np.where(small, 1.0, theta)
    # sin(t)/t and (1 - cos(t))/t^2, with their series where t is tiny (no 0/0).
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    eye = np.broadcast_to(np.eye(3), K.shape)
    return eye + a * K + b * (K @ K)


def matrix_to_quat(R: ArrayLike) -> F64:
    """(..., 3, 3) -> (..., 4) wxyz with w >= 0 (Shepperd's method: stable for every angle, pi included)."""
    R = _as_f64(R)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    trace = m00 + m11 + m22
    # Four candidate formulas; each is well conditioned when its pivot is the largest.
    pivots = np.stack([trace, m00, m11, m22], axis=-1)
    choice = np.argmax(pivots, axis=-1)
    q = np.empty((*R.shape[:-2], 4))
    r = R
    cands = [
        np.stack(
            [
                1 + trace,
                r[..., 2, 1] - r[..., 1, 2],
                r[..., 0, 2] - r[..., 2, 0],
                r[..., 1, 0] - r[..., 0, 1],
            ],
            -1,
        ),
        np.stack(
            [
                r[..., 2, 1] - r[..., 1, 2],
                1 + m00 - m11 - m22,
                r[..., 0, 1] + r[..., 1, 0],
                r[..., 0, 2] + r[..., 2, 0],
            ],
            -1,
        ),
        np.stack(
            [
                r[..., 0, 2] - r[..., 2, 0],
                r[..., 0, 1] + r[..., 1, 0],
                1 - m00 + m11 - m22,
                r[..., 1, 2] + r[..., 2, 1],
            ],
            -1,
        ),
        np.stack(
            [
                r[..., 1, 0] - r[..., 0, 1],
                r[..., 0, 2] + r[..., 2, 0],
                r[..., 1, 2] + r[..., 2, 1],
                1 - m00 - m11 + m22,
            ],
            -1,
        ),
    ]
    for i, cand in enumerate(cands):
        sel = choice == i
        q[sel] = cand[sel]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quat_to_matrix(quat: ArrayLike) -> F64:
    """(..., 4) wxyz (any norm > 0) -> (..., 3, 3)."""
    q = _as_f64(quat)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def quat_to_axis_angle(quat: ArrayLike) -> F64:
    """(..., 4) wxyz -> (..., 3) with angle in [0, pi] (atan2 form: accurate near 0 and near pi)."""
    q = _as_f64(quat)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    q = np.where(q[..., :1] < 0, -q, q)
    w, v = q[..., 0], q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, w)
    small = s < _SMALL_ANGLE
    # angle / s -> 2 / w as s -> 0 (w -> 1).
    scale = np.where(small, 2.0 / np.maximum(w, _SMALL_ANGLE), angle / np.where(small, 1.0, s))
    return v * scale[..., None]


def axis_angle_to_quat(rotvec: ArrayLike) -> F64:
    """(..., 3) -> (..., 4) wxyz with w >= 0."""
    rotvec = _as_f64(rotvec)
    theta = np.linalg.norm(rotvec, axis=-1)
    small = theta < _SMALL_ANGLE
    half_sinc = np.where(small, 0.5 - theta**2 / 48.0, np.sin(theta / 2) / np.where(small, 1.0, theta))
    q = np.concatenate([np.cos(theta / 2)[..., None], rotvec * half_sinc[..., None]], axis=-1)
    return np.where(q[..., :1] < 0, -q, q)


def matrix_to_axis_angle(R: ArrayLike) -> F64:
    """(..., 3, 3) -> (..., 3), angle in [0, pi]."""
    return quat_to_axis_angle(matrix_to_quat(R))


def make_pose(R: ArrayLike, p: ArrayLike) -> F64:
    """Rotation (..., 3, 3) and translation (..., 3) -> (..., 4, 4)."""
    R, p = _as_f64(R), _as_f64(p)
    batch = np.broadcast_shapes(R.shape[:-2], p.shape[:-1])
    T = np.zeros((*batch, 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = p
    T[..., 3, 3] = 1.0
    return T


def se3_inverse(T: ArrayLike) -> F64:
    """(..., 4, 4) -> inverse pose, using R^T (exact for rigid transforms)."""
    T = _as_f64(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return make_pose(Rt, -(Rt @ T[..., :3, 3:4])[..., 0])


def se3_compose(*poses: ArrayLike) -> F64:
    """Left-to-right product ``T_0 @ T_1 @ ...`` of (..., 4, 4) poses."""
    if not poses:
        raise ValueError("se3_compose needs at least one pose")
    out = _as_f64(poses[0])
    for T in poses[1:]:
        out = out @ _as_f64(T)
    return out


def pose6_to_matrix(pose6: ArrayLike) -> F64:
    """(..., 6) position + axis-angle -> (..., 4, 4)."""
    pose6 = _as_f64(pose6)
    return make_pose(axis_angle_to_matrix(pose6[..., 3:6]), pose6[..., :3])


def matrix_to_pose6(T: ArrayLike) -> F64:
    """(..., 4, 4) -> (..., 6) position + axis-angle (angle in [0, pi])."""
    T = _as_f64(T)
    return np.concatenate([T[..., :3, 3], matrix_to_axis_angle(T[..., :3, :3])], axis=-1)


def unwrap_axis_angle(rotvecs: ArrayLike) -> F64:
    """Remove 2*pi jumps from an (N, 3) rotation-vector sequence along axis 0.

    Every rotation has the equivalent vectors ``u * (theta + 2*pi*k)``; each element is replaced by the
    equivalent closest to its (already unwrapped) predecessor. The first element is kept as is.
    """
    r = _as_f64(rotvecs).copy()
    if r.ndim != 2 or r.shape[-1] != 3:
        raise ValueError(f"unwrap_axis_angle expects (N, 3), got {r.shape}")
    for i in range(1, len(r)):
        prev, cur = r[i - 1], r[i]
        theta = np.linalg.norm(cur)
        small = theta < _SMALL_ANGLE
        if small:
            # A near-identity rotation's axis is noise: its 2*pi shells are taken along the predecessor's
            # axis (off by at most theta), but the vector itself (k = 0) is kept exactly.
            prev_norm = np.linalg.norm(prev)
            if prev_norm < _SMALL_ANGLE:
                continue
            u = prev / prev_norm
        else:
            u = cur / theta
        k0 = np.round((u @ prev - theta) / (2 * np.pi))
        cands = [cur if small and k == 0 else u * (theta + 2 * np.pi * k) for k in (k0 - 1, k0, k0 + 1)]
        r[i] = min(cands, key=lambda c: float(np.linalg.norm(c - prev)))
    return r


def to_chunk_relative(
    ee_state_cam: ArrayLike,
    ee_targets_cam: ArrayLike,
    cam_world_t: ArrayLike,
    cam_world_targets: ArrayLike,
) -> F64:
    """The paper's camera-frame chunk-relative end-effector action, Eq. (camera_frame_relative_action).

    Args:
        ee_state_cam: (4, 4) pose of the conditioning end-effector E_t in its camera frame C_t.
        ee_targets_cam: (H, 4, 4) pose of each target E_{t_i} in its own camera frame C_{t_i}.
        cam_world_t: (4, 4) pose of C_t in the trajectory reference frame W.
        cam_world_targets: (H, 4, 4) poses of C_{t_i} in W.

    Returns:
        (H, 6): translation and temporally unwrapped axis-angle of E_{t_i} relative to E_t. Every target
        shares the E_t reference (these are not frame-to-frame differences).
    """
    ee_targets_cam = _as_f64(ee_targets_cam)
    cam_world_targets = _as_f64(cam_world_targets)
    if ee_targets_cam.ndim != 3 or ee_targets_cam.shape[1:] != (4, 4):
        raise ValueError(f"ee_targets_cam must be (H, 4, 4), got {ee_targets_cam.shape}")
    if cam_world_targets.shape != ee_targets_cam.shape:
        raise ValueError(
            f"cam_world_targets {cam_world_targets.shape} must match ee_targets_cam {ee_targets_cam.shape}"
        )
    # Camera motion compensation: C_{t_i} -> W -> C_t. The identity when the camera is fixed.
    targets_in_ct = se3_inverse(cam_world_t) @ cam_world_targets @ ee_targets_cam
    rel = se3_inverse(ee_state_cam) @ targets_in_ct
    return np.concatenate([rel[:, :3, 3], unwrap_axis_angle(matrix_to_axis_angle(rel[:, :3, :3]))], axis=-1)


def from_chunk_relative(rel: ArrayLike, ee_state_cam: ArrayLike) -> F64:
    """Inverse used at deployment: (H, 6) chunk-relative actions -> (H, 4, 4) targets in C_t.

    Batched too: rel (N, H, 6) with ee_state_cam (N, 4, 4), one E_t per chunk -> (N, H, 4, 4)."""
    rel = _as_f64(rel)
    ee = _as_f64(ee_state_cam)
    if rel.ndim not in (2, 3) or rel.shape[-1] != 6:
        raise ValueError(f"rel must be (H, 6) or (N, H, 6), got {rel.shape}")
    if ee.shape != (*rel.shape[:-2], 4, 4):
        raise ValueError(f"ee_state_cam must be {(*rel.shape[:-2], 4, 4)} for rel {rel.shape}, got {ee.shape}")
    return ee[..., None, :, :] @ pose6_to_matrix(rel)
