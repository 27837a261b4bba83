"""Tests of the scalar quaternion helpers against scipy and first principles."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from autopilot_shim import quat as Q

angle = st.floats(-math.pi, math.pi, allow_nan=False)
pitch_ok = st.floats(-1.5, 1.5, allow_nan=False)
comp = st.floats(-10.0, 10.0, allow_nan=False)
vec = st.tuples(comp, comp, comp)


@st.composite
def unit_quats(draw):
    v = np.array(draw(st.tuples(comp, comp, comp, comp)))
    if np.linalg.norm(v) < 1e-3:
        v = np.array([1.0, 0.0, 0.0, 0.0])
    return tuple(float(c) for c in v / np.linalg.norm(v))


def scipy_rot(q):
    w, x, y, z = q
    return Rotation.from_quat([x, y, z, w])


@given(angle, pitch_ok, angle)
def test_from_euler_matches_scipy_intrinsic_zyx(roll, pitch, yaw):
    q = Q.quat_from_euler(roll, pitch, yaw)
    r_ref = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
    assert np.allclose(np.array(Q.rotation_matrix_rows(q)), r_ref, atol=1e-12)


@given(angle, pitch_ok, angle)
def test_to_euler_inverts_from_euler(roll, pitch, yaw):
    r2, p2, y2 = Q.quat_to_euler(Q.quat_from_euler(roll, pitch, yaw))
    assert abs(Q.wrap_pi(r2 - roll)) < 1e-9
    assert abs(p2 - pitch) < 1e-9
    assert abs(Q.wrap_pi(y2 - yaw)) < 1e-9


@pytest.mark.parametrize("roll, pitch, yaw", [(0.0, math.pi / 2, 0.7), (0.3, math.pi / 2, 0.7),
                                              (0.3, -math.pi / 2, 0.7), (-2.0, -math.pi / 2, 3.0)])
def test_to_euler_at_gimbal_lock_returns_an_equivalent_rotation(roll, pitch, yaw):
    q = Q.quat_from_euler(roll, pitch, yaw)
    e = Q.quat_to_euler(q)
    assert e[0] == 0.0
    assert Q.quat_angle_between(q, Q.quat_from_euler(*e)) < 1e-6


@given(unit_quats(), vec)
def test_rotate_body_to_world_matches_matrix_and_scipy(q, v):
    r = np.array(Q.rotation_matrix_rows(q))
    out = np.array(Q.rotate_body_to_world(q, v))
    assert np.allclose(out, r @ np.array(v), atol=1e-9)
    assert np.allclose(out, scipy_rot(q).apply(v), atol=1e-9)


@given(unit_quats(), vec)
def test_world_to_body_inverts_body_to_world(q, v):
    back = Q.rotate_world_to_body(q, Q.rotate_body_to_world(q, v))
    assert np.allclose(back, v, atol=1e-9)


@given(unit_quats(), unit_quats(), vec)
def test_quat_mul_composes_rotations(a, b, v):
    lhs = Q.rotate_body_to_world(Q.quat_mul(a, b), v)
    rhs = Q.rotate_body_to_world(a, Q.rotate_body_to_world(b, v))
    assert np.allclose(lhs, rhs, atol=1e-9)


@given(unit_quats())
def test_conj_times_q_is_identity(q):
    assert np.allclose(Q.quat_mul(Q.quat_conj(q), q), Q.QUAT_IDENTITY, atol=1e-12)


@given(st.tuples(comp, comp, comp, comp))
def test_normalize_gives_unit_norm_or_identity(q):
    n = Q.quat_normalize(q)
    assert math.isclose(math.sqrt(sum(c * c for c in n)), 1.0, rel_tol=1e-12)


def test_normalize_of_zero_is_identity():
    assert Q.quat_normalize((0.0, 0.0, 0.0, 0.0)) == Q.QUAT_IDENTITY


@given(unit_quats())
def test_canonical_has_nonnegative_w_and_same_rotation(q):
    c = Q.quat_canonical(q)
    assert c[0] >= 0.0
    assert Q.quat_angle_between(q, c) < 1e-7


@given(st.tuples(comp, comp, comp), st.floats(1e-4, 0.1))
def test_integrating_a_constant_rate_matches_axis_angle(rate, dt):
    q = Q.QUAT_IDENTITY
    for _ in range(10):
        q = Q.quat_integrate_body_rate(q, rate, dt)
    n = math.sqrt(sum(c * c for c in rate))
    expected = Q.quat_from_axis_angle(rate, n * 10 * dt) if n > 0 else Q.QUAT_IDENTITY
    assert Q.quat_angle_between(q, expected) < 1e-9


def test_rotvec_small_angle_branch_is_continuous():
    a = Q.quat_from_rotvec(1e-9, -2e-9, 3e-9)
    b = Q.quat_from_rotvec(1e-7, -2e-7, 3e-7)
    assert np.allclose(a[1:], np.array(b[1:]) / 100.0, atol=1e-18)
    assert math.isclose(a[0], 1.0)


def test_yaw_of_level_quaternion_and_ned_convention():
    # yaw +90 deg: body x (forward) points east (world +y)
    q = Q.quat_from_euler(0.0, 0.0, math.pi / 2)
    assert np.allclose(Q.rotate_body_to_world(q, (1.0, 0.0, 0.0)), (0.0, 1.0, 0.0), atol=1e-12)
    assert math.isclose(Q.quat_yaw(q), math.pi / 2)
    # positive pitch: nose up, body x has negative world z (NED: up is -z)
    q = Q.quat_from_euler(0.0, 0.2, 0.0)
    assert Q.rotate_body_to_world(q, (1.0, 0.0, 0.0))[2] < 0.0
    # positive roll: right wing down, body y gets positive world z
    q = Q.quat_from_euler(0.2, 0.0, 0.0)
    assert Q.rotate_body_to_world(q, (0.0, 1.0, 0.0))[2] > 0.0


@given(angle, angle)
def test_angle_between_two_yaws(a, b):
    got = Q.quat_angle_between(Q.quat_from_euler(0, 0, a), Q.quat_from_euler(0, 0, b))
    assert math.isclose(got, abs(Q.wrap_pi(a - b)), abs_tol=1e-9)


@pytest.mark.parametrize("x, expected", [(0.0, 0.0), (math.pi, -math.pi), (-math.pi, -math.pi),
                                         (3 * math.pi / 2, -math.pi / 2), (7.0, 7.0 - 2 * math.pi)])
def test_wrap_pi_table(x, expected):
    assert math.isclose(Q.wrap_pi(x), expected, abs_tol=1e-12)
