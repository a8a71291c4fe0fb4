"""The hot-path pose conversions equal the foundation's (shared.geometry)."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from services.sim_env.poses import pose6, pose6_matrix
from shared.geometry import matrix_to_pose6, pose6_to_matrix

vec6 = arrays(np.float64, 6, elements=st.floats(-3.0, 3.0))


@given(vec6)
def test_pose6_matrix_equals_shared_geometry(v: np.ndarray) -> None:
    np.testing.assert_allclose(pose6_matrix(v), pose6_to_matrix(v), atol=1e-12)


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
