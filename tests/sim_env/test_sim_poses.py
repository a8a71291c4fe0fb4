"""The hot-path pose conversions equal the foundation's (shared.core.geometry)."""

from __future__ import annotations

import mujoco
import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from shared.core.geometry import axis_angle_to_matrix, make_pose, matrix_to_pose6, pose6_to_matrix, se3_inverse
from shared.sim.physics import Sim
from shared.sim.poses import pose6, rotvec_quat

vec6 = arrays(np.float64, 6, elements=st.floats(-3.0, 3.0))


@given(arrays(np.float64, 3, elements=st.floats(-3.0, 3.0)))
def test_rotvec_quat_is_the_rotation_of_shared_geometry(r: np.ndarray) -> None:
    q = rotvec_quat(r)
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, q)
    assert abs(np.linalg.norm(q) - 1.0) < 1e-12
    np.testing.assert_allclose(R.reshape(3, 3), axis_angle_to_matrix(r), atol=1e-12)


@given(vec6, st.floats(0.0, 1.0))
def test_pose6_equals_shared_geometry(v: np.ndarray, shrink: float) -> None:
    v = v.copy()
    v[3:] *= shrink  # small angles down to the identity
    T = pose6_to_matrix(v)
    ours, ref = pose6(T), matrix_to_pose6(T)
    np.testing.assert_allclose(ours[:3], ref[:3], atol=1e-12)
    if np.linalg.norm(ref[3:]) > np.pi - 1e-6:
        # At an angle of pi, r and -r are the same rotation; either is a valid answer.
        assert np.allclose(ours[3:], ref[3:], atol=1e-6) or np.allclose(ours[3:], -ref[3:], atol=1e-6)
    else:
        np.testing.assert_allclose(ours[3:], ref[3:], atol=1e-9)


@given(arrays(np.float64, 3, elements=st.floats(-1.0, 1.0)), arrays(np.float64, 3, elements=st.floats(-3.0, 3.0)))
def test_in_body_frame_is_the_inverse_body_pose(point: np.ndarray, rotvec: np.ndarray) -> None:
    quat = rotvec_quat(rotvec)
    model = mujoco.MjModel.from_xml_string(
        f'<mujoco><worldbody><body name="b" pos="0.3 -0.2 0.1" quat="{" ".join(map(str, quat))}">'
        '<geom size="0.01"/></body></worldbody></mujoco>'
    )
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    T = make_pose(data.xmat[1].reshape(3, 3), data.xpos[1])
    expected = (se3_inverse(T) @ np.append(point, 1.0))[:3]
    np.testing.assert_allclose(Sim(model, data).in_body_frame("b", point), expected, atol=1e-12)
