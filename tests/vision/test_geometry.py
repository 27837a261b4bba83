"""Rotations, quaternions and poses."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from vision.geometry import (
    Pose,
    matrix_to_quat,
    matrix_to_rotvec,
    quat_to_matrix,
    rotvec_to_matrix,
)

vec = st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3).map(np.array)


@settings(max_examples=100, deadline=None)
@given(rv=vec)
def test_rotvec_matrix_quaternion_round_trips(rv):
    r = rotvec_to_matrix(rv)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) > 0
    np.testing.assert_allclose(rotvec_to_matrix(matrix_to_rotvec(r)), r, atol=1e-8)
    q = matrix_to_quat(r)
    assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
    np.testing.assert_allclose(quat_to_matrix(q), r, atol=1e-12)


def test_quaternion_convention_is_hamilton_body_to_world():
    # +90 degrees about z maps x to y
    q = np.array([np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)])
    np.testing.assert_allclose(quat_to_matrix(q) @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_near_pi_rotation_vector():
    rv = np.array([0.0, np.pi - 1e-7, 0.0])
    np.testing.assert_allclose(rotvec_to_matrix(matrix_to_rotvec(rotvec_to_matrix(rv))),
                               rotvec_to_matrix(rv), atol=1e-6)


@settings(max_examples=50, deadline=None)
@given(rv=vec, t=vec, xi=st.lists(st.floats(-0.1, 0.1), min_size=6, max_size=6).map(np.array))
def test_pose_algebra(rv, t, xi):
    a = Pose.from_rotvec(rv, t)
    pts = np.array([[1.0, 2.0, 3.0], [-1.0, 0.5, 2.0]])
    np.testing.assert_allclose(a.inverse().apply(a.apply(pts)), pts, atol=1e-9)
    np.testing.assert_allclose(a.compose(a.inverse()).rotation, np.eye(3), atol=1e-9)
    # the centre of T_cam_map maps to the camera origin
    np.testing.assert_allclose(a.apply(a.centre[None])[0], 0.0, atol=1e-9)
    # left retraction: exp(xi) * a
    d = Pose.from_rotvec(xi[3:], xi[:3])
    r = a.retract(xi)
    np.testing.assert_allclose(r.apply(pts), d.apply(a.apply(pts)), atol=1e-9)
