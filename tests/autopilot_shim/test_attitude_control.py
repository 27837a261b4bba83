"""Closed-loop tests of the attitude/rate controller on a rigid body with motor lag."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot_shim import quat as Q
from autopilot_shim.attitude_control import AttitudeController, AttitudeControlParams

DT = 0.001
J = (0.03, 0.03, 0.05)


def simulate(q_sp, seconds, params=None, dist_nm=(0.0, 0.0, 0.0), q0=Q.QUAT_IDENTITY,
             tau_motor_s=0.025, inertia=J, yaw_rate_ff=0.0):
    """Rigid body J w' = tau + dist - w x J w with a first-order torque lag; logs per tick."""
    ctl = AttitudeController(params)
    q, w = q0, (0.0, 0.0, 0.0)
    act = [0.0, 0.0, 0.0]
    alpha = 1.0 - math.exp(-DT / tau_motor_s)
    log = []
    for _ in range(int(round(seconds / DT))):
        tau = ctl.update(DT, q, q_sp, w, yaw_rate_ff)
        act = [act[i] + alpha * (tau[i] - act[i]) for i in range(3)]
        jw = [inertia[i] * w[i] for i in range(3)]
        gyro = (w[1] * jw[2] - w[2] * jw[1], w[2] * jw[0] - w[0] * jw[2],
                w[0] * jw[1] - w[1] * jw[0])
        w = tuple(w[i] + (act[i] + dist_nm[i] - gyro[i]) / inertia[i] * DT for i in range(3))
        q = Q.quat_integrate_body_rate(q, w, DT)
        log.append((Q.quat_angle_between(q, q_sp), *ctl.rates_sp_frd_rad_s, *w,
                    *_tilt_and_yaw_error(q, q_sp)))
    return np.array(log), q


def _tilt_and_yaw_error(q, q_sp):
    a = Q.rotate_body_to_world(q, (0.0, 0.0, 1.0))
    b = Q.rotate_body_to_world(q_sp, (0.0, 0.0, 1.0))
    tilt = math.acos(max(-1.0, min(1.0, sum(x * y for x, y in zip(a, b, strict=True)))))
    return tilt, abs(Q.wrap_pi(Q.quat_yaw(q) - Q.quat_yaw(q_sp)))


@pytest.mark.parametrize("euler", [(0.3, -0.2, 1.0), (-0.5, 0.4, -2.5), (0.0, 0.0, 3.0),
                                   (0.8, 0.0, 0.0)])
def test_converges_to_setpoint_without_steady_state_error_under_disturbance(euler):
    q_sp = Q.quat_from_euler(*euler)
    dist = (0.05, -0.03, 0.01)  # e.g. a CG offset and a rotor imbalance [N m]
    log, q = simulate(q_sp, 10.0, dist_nm=dist)
    assert Q.quat_angle_between(q, q_sp) < 5e-4
    assert np.abs(log[-1, 4:7]).max() < 1e-3  # at rest
    # the integrator is what removes the error: without it an offset remains
    no_i = AttitudeControlParams(rollrate_i=0.0, pitchrate_i=0.0, yawrate_i=0.0)
    _, q_p = simulate(q_sp, 10.0, params=no_i, dist_nm=dist)
    assert Q.quat_angle_between(q_p, q_sp) > 5e-3


def test_roll_step_is_fast_and_well_damped():
    log, _ = simulate(Q.quat_from_euler(0.5, 0.0, 0.0), 3.0)
    err = log[:, 0]
    assert np.argmax(err < 0.05) * DT < 0.4  # 90 % in less than 0.4 s
    roll = 0.5 - err  # the error is pure roll here
    assert roll.max() < 0.5 + 0.03  # overshoot < 6 %


@settings(max_examples=15, deadline=None)
@given(st.floats(-1.2, 1.2), st.floats(-1.2, 1.2), st.floats(-math.pi, math.pi))
def test_rate_setpoints_never_exceed_the_limits(roll, pitch, yaw):
    p = AttitudeControlParams()
    log, q = simulate(Q.quat_from_euler(roll, pitch, yaw), 1.0)
    lim = np.array(p.rate_max_rad_s)
    assert np.all(np.abs(log[:, 1:4]) <= lim + 1e-12)


@pytest.mark.parametrize("euler, axis", [((1.2, 0.0, 0.0), 0), ((0.0, -1.2, 0.0), 1),
                                         ((0.0, 0.0, 2.5), 2)])
def test_large_error_saturates_the_rate_setpoint_at_the_limit(euler, axis):
    p = AttitudeControlParams()
    ctl = AttitudeController(p)
    ctl.update(DT, Q.QUAT_IDENTITY, Q.quat_from_euler(*euler), (0.0, 0.0, 0.0))
    sp = ctl.rates_sp_frd_rad_s
    assert abs(sp[axis]) == pytest.approx(p.rate_max_rad_s[axis])
    assert math.copysign(1.0, sp[axis]) == math.copysign(1.0, sum(euler))


def test_roll_pitch_is_prioritised_over_yaw():
    q_sp = Q.quat_from_euler(0.4, 0.0, 1.5)
    log, _ = simulate(q_sp, 0.4)
    tilt, yaw = log[-1, 7], log[-1, 8]
    assert tilt < 0.06 * 0.4  # tilt nearly done
    assert yaw > 0.5 * 1.5  # yaw still far from done
    # equal weighting spends roll/pitch authority on the yaw error too: the tilt lags
    log_eq, _ = simulate(q_sp, 0.4, params=AttitudeControlParams(yaw_weight=1.0, yaw_p=2.8))
    assert log_eq[-1, 7] > 3 * tilt


def test_upside_down_setpoint_is_handled():
    q_sp = Q.quat_from_euler(math.pi, 0.0, 0.0)
    log, q = simulate(q_sp, 6.0)
    assert Q.quat_angle_between(q, q_sp) < 1e-3


def test_rate_setpoint_is_p_times_error_for_small_errors():
    p = AttitudeControlParams()
    ctl = AttitudeController(p)
    d = 1e-4
    for axis, gain in ((0, p.roll_p), (1, p.pitch_p), (2, p.yaw_p)):
        e = [0.0, 0.0, 0.0]
        e[axis] = d
        sp = ctl.rate_setpoint(Q.QUAT_IDENTITY, Q.quat_from_euler(*e))
        assert sp[axis] == pytest.approx(gain * d, rel=1e-3)
        assert abs(sp[(axis + 1) % 3]) < 1e-9 and abs(sp[(axis + 2) % 3]) < 1e-9


def test_yaw_rate_feed_forward_is_about_the_world_down_axis():
    ctl = AttitudeController()
    q = Q.quat_from_euler(0.3, -0.2, 0.5)
    sp = ctl.rate_setpoint(q, q, 0.7)
    assert np.allclose(sp, Q.rotate_world_to_body(q, (0.0, 0.0, 0.7)), atol=1e-12)


def test_nan_yaw_rate_feed_forward_means_none():
    ctl = AttitudeController()
    q = Q.quat_from_euler(0.3, -0.2, 0.5)
    q_sp = Q.quat_from_euler(0.1, 0.0, 0.2)
    assert ctl.rate_setpoint(q, q_sp, math.nan) == ctl.rate_setpoint(q, q_sp, 0.0)


def test_torque_includes_inertia_and_gyroscopic_term():
    zero = AttitudeControlParams(roll_p=0.0, pitch_p=0.0, yaw_p=0.0, rollrate_p=0.0,
                                 rollrate_i=0.0, rollrate_d=0.0, pitchrate_p=0.0,
                                 pitchrate_i=0.0, pitchrate_d=0.0, yawrate_p=0.0,
                                 yawrate_i=0.0, yawrate_d=0.0, ixx_kgm2=0.03, iyy_kgm2=0.04,
                                 izz_kgm2=0.05)
    w = (1.0, -2.0, 3.0)
    tau = AttitudeController(zero).update(DT, Q.QUAT_IDENTITY, Q.QUAT_IDENTITY, w)
    jw = np.array([0.03, 0.04, 0.05]) * np.array(w)
    assert np.allclose(tau, np.cross(w, jw), atol=1e-15)
    # and the P term is scaled by the inertia: tau = J P (w_sp - w)
    p_only = AttitudeControlParams(roll_p=0.0, pitch_p=0.0, yaw_p=0.0, rollrate_i=0.0,
                                   rollrate_d=0.0, pitchrate_i=0.0, pitchrate_d=0.0,
                                   yawrate_i=0.0)
    tau = AttitudeController(p_only).update(DT, Q.QUAT_IDENTITY, Q.QUAT_IDENTITY,
                                            (0.1, 0.0, 0.0))
    assert tau[0] == pytest.approx(-p_only.ixx_kgm2 * p_only.rollrate_p * 0.1)


def test_integrator_is_limited_and_can_be_frozen_and_reset():
    p = AttitudeControlParams(int_lim=0.5)
    ctl = AttitudeController(p)
    for _ in range(5000):
        ctl.update(DT, Q.QUAT_IDENTITY, Q.QUAT_IDENTITY, (-0.5, 0.5, -0.5))
    assert ctl.integrator_frd_rad_s2 == pytest.approx((0.5, -0.5, 0.5))
    ctl.reset_integrators()
    for _ in range(100):
        ctl.update(DT, Q.QUAT_IDENTITY, Q.QUAT_IDENTITY, (-0.5, 0.5, -0.5), integrate=False)
    assert ctl.integrator_frd_rad_s2 == (0.0, 0.0, 0.0)


def test_d_term_acts_on_the_measured_rate_change_only():
    p = AttitudeControlParams(rollrate_p=0.0, rollrate_i=0.0, rollrate_d=0.5,
                              dterm_cutoff_hz=0.0, roll_p=0.0)
    ctl = AttitudeController(p)
    ctl.update(DT, Q.QUAT_IDENTITY, Q.QUAT_IDENTITY, (0.0, 0.0, 0.0))
    tau = ctl.update(DT, Q.QUAT_IDENTITY, Q.QUAT_IDENTITY, (0.001, 0.0, 0.0))
    # measured angular acceleration 1 rad/s^2 -> -D * 1 rad/s^2 * Ixx
    assert tau[0] == pytest.approx(-0.5 * p.ixx_kgm2)
    # a setpoint change (with the rate constant) gives no D kick
    ctl2 = AttitudeController(p)
    ctl2.update(DT, Q.QUAT_IDENTITY, Q.QUAT_IDENTITY, (0.0, 0.0, 0.0))
    tau2 = ctl2.update(DT, Q.QUAT_IDENTITY, Q.quat_from_euler(0.5, 0, 0), (0.0, 0.0, 0.0))
    assert tau2[0] == 0.0


@pytest.mark.parametrize("kw", [{"yaw_weight": 0.0}, {"ixx_kgm2": 0.0},
                                {"rate_max_rad_s": (1.0, 0.0, 1.0)}])
def test_invalid_params_are_rejected(kw):
    with pytest.raises(ValueError):
        AttitudeControlParams(**kw)
