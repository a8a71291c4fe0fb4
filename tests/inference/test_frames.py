"""Chunks moved between camera and world frames, and rigid-transform checks (pure functions, property tests)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from services.inference.frames import rigid_transform_error
from shared.core.chunks import move_poses
from shared.core.embodiments import EMBODIMENTS, get_embodiment
from shared.core.geometry import axis_angle_to_matrix, make_pose, matrix_to_pose6, pose6_to_matrix, se3_inverse

finite = st.floats(-2.0, 2.0, allow_nan=False)
vec3 = arrays(np.float64, 3, elements=finite)


@st.composite
def poses(draw: st.DrawFn) -> np.ndarray:
    return make_pose(axis_angle_to_matrix(draw(vec3)), draw(vec3))


@st.composite
def chunks(draw: st.DrawFn) -> tuple[str, np.ndarray]:
    name = draw(st.sampled_from(sorted(EMBODIMENTS)))
    native = draw(arrays(np.float64, (4, get_embodiment(name).native_dim), elements=finite))
    return name, native


@settings(max_examples=60, deadline=None)
@given(chunks(), poses())
def test_only_pose_fields_move_and_the_inverse_camera_brings_them_back(chunk: tuple[str, np.ndarray], T: np.ndarray):
    name, native = chunk
    emb = get_embodiment(name)
    world = move_poses(emb, native, T)
    pose_cols = np.zeros(emb.native_dim, bool)
    for s in emb.pose_slots():
        pose_cols[emb.native_slices[s]] = True
    np.testing.assert_array_equal(world[:, ~pose_cols], native[:, ~pose_cols])
    back = move_poses(emb, world, se3_inverse(T))
    for s in emb.pose_slots():  # compare as matrices: axis-angle has two spellings near pi
        sl = emb.native_slices[s]
        np.testing.assert_allclose(pose6_to_matrix(back[:, sl]), pose6_to_matrix(native[:, sl]), atol=1e-8)


@settings(max_examples=30, deadline=None)
@given(chunks())
def test_the_identity_camera_changes_nothing(chunk: tuple[str, np.ndarray]) -> None:
    name, native = chunk
    emb = get_embodiment(name)
    world = move_poses(emb, native, np.eye(4))
    for s in emb.pose_slots():
        sl = emb.native_slices[s]
        np.testing.assert_allclose(pose6_to_matrix(world[:, sl]), pose6_to_matrix(native[:, sl]), atol=1e-9)


def test_a_known_pose_lands_where_it_should() -> None:
    emb = get_embodiment("arm7")
    native = np.zeros((1, 14))
    native[0, 7:13] = [0.1, 0.0, 0.5, 0.0, 0.0, 0.0]  # 0.5 m in front of the camera
    cam = make_pose(axis_angle_to_matrix([0.0, 0.0, np.pi / 2]), [1.0, 2.0, 3.0])
    world = move_poses(emb, native, cam)
    np.testing.assert_allclose(world[0, 7:10], [1.0, 2.1, 3.5], atol=1e-12)
    np.testing.assert_allclose(matrix_to_pose6(cam)[3:], world[0, 10:13], atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(poses())
def test_rigid_transforms_pass_and_broken_ones_are_named(T: np.ndarray) -> None:
    assert rigid_transform_error(T) is None
    scaled = T.copy()
    scaled[:3, :3] *= 1.5
    assert "orthonormal" in str(rigid_transform_error(scaled))
    mirrored = T.copy()
    mirrored[:3, 0] *= -1
    assert "determinant" in str(rigid_transform_error(mirrored))
    bad_row = T.copy()
    bad_row[3, 0] = 0.5
    assert "last row" in str(rigid_transform_error(bad_row))
    nan = T.copy()
    nan[0, 3] = np.nan
    assert "finite" in str(rigid_transform_error(nan))
