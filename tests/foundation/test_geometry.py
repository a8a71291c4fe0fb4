"""Geometry against an independent reference (scipy.spatial.transform.Rotation) and identities."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from shared.core import geometry as g

vec3 = arrays(np.float64, 3, elements=st.floats(-3, 3, allow_nan=False))
quat_raw = arrays(np.float64, 4, elements=st.floats(-1, 1, allow_nan=False))


@st.composite
def rotations(draw: st.DrawFn) -> Rotation:
    q = draw(quat_raw)
    assume(np.linalg.norm(q) > 1e-3)
    return Rotation.from_quat(q, scalar_first=True)


@st.composite
def angles_near_special(draw: st.DrawFn) -> np.ndarray:
    """Rotation vectors with angles within 1e-9..1e-3 of 0 or of pi."""
    axis = draw(vec3)
    assume(np.linalg.norm(axis) > 1e-3)
    axis = axis / np.linalg.norm(axis)
    eps = draw(st.floats(1e-9, 1e-3))
    angle = draw(st.sampled_from([eps, np.pi - eps, 0.0]))
    return axis * angle


@st.composite
def poses(draw: st.DrawFn) -> np.ndarray:
    return g.make_pose(draw(rotations()).as_matrix(), draw(vec3))


def _same_rotation(rv_a: np.ndarray, rv_b: np.ndarray) -> bool:
    return np.allclose(Rotation.from_rotvec(rv_a).as_matrix(), Rotation.from_rotvec(rv_b).as_matrix(), atol=1e-9)


@given(rotations())
def test_axis_angle_to_matrix_matches_scipy(r: Rotation) -> None:
    np.testing.assert_allclose(g.axis_angle_to_matrix(r.as_rotvec()), r.as_matrix(), atol=1e-12)


@given(rotations())
def test_matrix_to_axis_angle_matches_scipy(r: Rotation) -> None:
    rv = g.matrix_to_axis_angle(r.as_matrix())
    assert np.linalg.norm(rv) <= np.pi + 1e-12
    assert _same_rotation(rv, r.as_rotvec())


@given(rotations())
def test_quaternion_wxyz_matches_scipy(r: Rotation) -> None:
    q = g.matrix_to_quat(r.as_matrix())
    ref = r.as_quat(scalar_first=True)
    ref = ref if ref[0] >= 0 else -ref
    assert q[0] >= 0
    # At w == 0 both signs are valid; compare rotations then.
    if abs(ref[0]) > 1e-9:
        np.testing.assert_allclose(q, ref, atol=1e-12)
    np.testing.assert_allclose(g.quat_to_matrix(q), r.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(g.quat_to_matrix(g.axis_angle_to_quat(r.as_rotvec())), r.as_matrix(), atol=1e-12)


@given(angles_near_special())
def test_robust_near_zero_and_pi(rv: np.ndarray) -> None:
    R = g.axis_angle_to_matrix(rv)
    np.testing.assert_allclose(R, Rotation.from_rotvec(rv).as_matrix(), atol=1e-12)
    back = g.matrix_to_axis_angle(R)
    assert np.all(np.isfinite(back))
    assert _same_rotation(back, rv)
    np.testing.assert_allclose(g.quat_to_axis_angle(g.axis_angle_to_quat(rv)), g.matrix_to_axis_angle(R), atol=1e-7)


def test_exact_pi_and_identity() -> None:
    for axis in np.eye(3):
        rv = g.matrix_to_axis_angle(g.axis_angle_to_matrix(axis * np.pi))
        assert np.isclose(np.linalg.norm(rv), np.pi) and _same_rotation(rv, axis * np.pi)
    np.testing.assert_array_equal(g.matrix_to_axis_angle(np.eye(3)), np.zeros(3))


@given(poses(), poses())
def test_se3_inverse_and_compose(a: np.ndarray, b: np.ndarray) -> None:
    np.testing.assert_allclose(g.se3_compose(a, g.se3_inverse(a)), np.eye(4), atol=1e-9)
    np.testing.assert_allclose(g.se3_inverse(g.se3_compose(a, b)), g.se3_inverse(b) @ g.se3_inverse(a), atol=1e-9)
    np.testing.assert_allclose(g.pose6_to_matrix(g.matrix_to_pose6(a)), a, atol=1e-9)


@settings(max_examples=50)
@given(st.lists(rotations(), min_size=2, max_size=20), st.lists(st.integers(-2, 2), min_size=20, max_size=20))
def test_unwrap_removes_2pi_jumps(rots: list[Rotation], shifts: list[int]) -> None:
    # A smooth path: small steps around a random start.
    rv = [rots[0].as_rotvec()]
    for r in rots[1:]:
        step = r.as_rotvec() * 0.05
        rv.append((Rotation.from_rotvec(step) * Rotation.from_rotvec(rv[-1])).as_rotvec())
    smooth = g.unwrap_axis_angle(np.array(rv))
    # The same rotations with 2*pi*k added along each axis: same rotation, jumpy vectors.
    jumpy = []
    for v, k in zip(smooth, shifts, strict=False):
        n = np.linalg.norm(v)
        jumpy.append(v if n < 1e-9 else v / n * (n + 2 * np.pi * k))
    jumpy[0] = smooth[0]
    out = g.unwrap_axis_angle(np.array(jumpy))
    for a, b in zip(out, smooth, strict=True):
        assert _same_rotation(a, b)
    assert np.max(np.linalg.norm(np.diff(out, axis=0), axis=1)) < np.pi


@st.composite
def chunk_case(draw: st.DrawFn) -> tuple[np.ndarray, ...]:
    H = draw(st.integers(1, 8))
    return (
        draw(poses()),
        np.stack([draw(poses()) for _ in range(H)]),
        draw(poses()),
        np.stack([draw(poses()) for _ in range(H)]),
    )


@settings(max_examples=60)
@given(chunk_case())
def test_chunk_relative_round_trip(case: tuple[np.ndarray, ...]) -> None:
    ee_state_cam, ee_targets_cam, cam_t, cam_targets = case
    rel = g.to_chunk_relative(ee_state_cam, ee_targets_cam, cam_t, cam_targets)
    assert rel.shape == (len(ee_targets_cam), 6)
    back = g.from_chunk_relative(rel, ee_state_cam)  # targets in C_t
    expected = g.se3_inverse(cam_t) @ cam_targets @ ee_targets_cam
    np.testing.assert_allclose(back, expected, atol=1e-8)


@settings(max_examples=30)
@given(st.lists(chunk_case(), min_size=1, max_size=4))
def test_batched_from_chunk_relative_is_the_per_chunk_one(cases: list[tuple[np.ndarray, ...]]) -> None:
    H = min(len(c[1]) for c in cases)
    rels = np.stack([g.to_chunk_relative(c[0], c[1][:H], c[2], c[3][:H]) for c in cases])
    ees = np.stack([c[0] for c in cases])
    batched = g.from_chunk_relative(rels, ees)
    assert batched.shape == (len(cases), H, 4, 4)
    for i in range(len(cases)):
        np.testing.assert_allclose(batched[i], g.from_chunk_relative(rels[i], ees[i]), atol=1e-12)


@given(chunk_case())
def test_fixed_camera_makes_camera_term_identity(case: tuple[np.ndarray, ...]) -> None:
    ee_state_cam, ee_targets_cam, cam_t, _ = case
    fixed = np.repeat(cam_t[None], len(ee_targets_cam), axis=0)
    rel = g.to_chunk_relative(ee_state_cam, ee_targets_cam, cam_t, fixed)
    direct = g.se3_inverse(ee_state_cam) @ ee_targets_cam  # no camera term at all
    # The pose6 log map rounds rotations under _SMALL_ANGLE (1e-6 rad) to zero; hypothesis found a 2.4e-7 rad one.
    np.testing.assert_allclose(g.pose6_to_matrix(rel), direct, atol=2 * g._SMALL_ANGLE)


def test_a_near_identity_target_keeps_its_own_axis() -> None:
    # Found by hypothesis in CI: a 2.4e-7 rad turn about x after a 120 degree turn about (1, 1, 1) came
    # back about (1, 1, 1), 1.4e-7 off, when the unwrap borrowed its predecessor's axis for k = 0.
    turn = g.make_pose(Rotation.from_rotvec(np.full(3, 2 * np.pi / 3 / np.sqrt(3))).as_matrix(), np.zeros(3))
    tiny = g.make_pose(Rotation.from_rotvec([-2.384185791999966e-07, 0, 0]).as_matrix(), np.zeros(3))
    targets = np.stack([turn, tiny])
    rel = g.to_chunk_relative(np.eye(4), targets, np.eye(4), np.stack([np.eye(4)] * 2))
    np.testing.assert_allclose(g.pose6_to_matrix(rel), targets, atol=1e-12)


@given(chunk_case())
def test_targets_share_the_conditioning_reference(case: tuple[np.ndarray, ...]) -> None:
    ee_state_cam, ee_targets_cam, cam_t, cam_targets = case
    rel = g.to_chunk_relative(ee_state_cam, ee_targets_cam, cam_t, cam_targets)
    # Each element alone gives the same answer as inside the chunk: no frame-to-frame differencing.
    for i in range(len(rel)):
        alone = g.to_chunk_relative(ee_state_cam, ee_targets_cam[i : i + 1], cam_t, cam_targets[i : i + 1])
        np.testing.assert_allclose(g.pose6_to_matrix(alone[0]), g.pose6_to_matrix(rel[i]), atol=1e-8)


def test_target_equal_to_state_is_zero() -> None:
    ee = g.make_pose(Rotation.from_rotvec([0.3, -0.2, 0.1]).as_matrix(), [0.1, 0.2, 0.5])
    cam = g.make_pose(np.eye(3), [0, 0, 1])
    rel = g.to_chunk_relative(ee, ee[None], cam, cam[None])
    np.testing.assert_allclose(rel, np.zeros((1, 6)), atol=1e-12)


def test_moving_camera_is_compensated() -> None:
    """A target fixed in the world, seen from a camera that moved, is still where it was."""
    cam_t = g.make_pose(np.eye(3), [0, 0, 0])
    cam_moved = g.make_pose(Rotation.from_rotvec([0, 0, 0.5]).as_matrix(), [0.2, 0, 0])
    ee_world = g.make_pose(np.eye(3), [0.5, 0.1, 0.3])
    ee_state_cam = g.se3_inverse(cam_t) @ ee_world
    target_in_moved_cam = g.se3_inverse(cam_moved) @ ee_world
    rel = g.to_chunk_relative(ee_state_cam, target_in_moved_cam[None], cam_t, cam_moved[None])
    np.testing.assert_allclose(rel, np.zeros((1, 6)), atol=1e-12)


def test_shape_errors() -> None:
    with pytest.raises(ValueError, match="H, 4, 4"):
        g.to_chunk_relative(np.eye(4), np.eye(4), np.eye(4), np.eye(4))
    with pytest.raises(ValueError, match="H, 6"):
        g.from_chunk_relative(np.zeros(6), np.eye(4))
    with pytest.raises(ValueError, match="ee_state_cam must be"):
        g.from_chunk_relative(np.zeros((2, 3, 6)), np.eye(4))
