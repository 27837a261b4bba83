"""Closed-loop tests of the Mahony attitude estimator on synthetic IMU/mag data."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot_shim import quat as Q
from autopilot_shim.attitude_estimator import (
    AttitudeEstimator,
    KinematicAcceleration,
    MahonyParams,
)

G = 9.80665
MAG_NED = (0.21, 0.0, 0.43)
DT = 0.001
BIAS = (0.01, -0.02, 0.015)


class Imu:
    """Noisy IMU and 100 Hz magnetometer for a vehicle rotating about its CG."""

    def __init__(self, seed=1, bias=BIAS, gyro_sigma=0.003, acc_sigma=0.05, mag_sigma=0.002,
                 mag_ned=MAG_NED):
        self.rng = np.random.default_rng(seed)
        self.bias = bias
        self.gs, self.acs, self.ms = gyro_sigma, acc_sigma, mag_sigma
        self.mag_ned = mag_ned
        self.k = 0

    def sample(self, q, rate, acc_ned=(0.0, 0.0, 0.0)):
        n = self.rng.standard_normal(9)
        gyro = tuple(rate[i] + self.bias[i] + self.gs * n[i] for i in range(3))
        f = Q.rotate_world_to_body(q, (acc_ned[0], acc_ned[1], acc_ned[2] - G))
        acc = tuple(f[i] + self.acs * n[3 + i] for i in range(3))
        mag = None
        if self.k % 10 == 0:
            m = Q.rotate_world_to_body(q, self.mag_ned)
            mag = tuple(m[i] + self.ms * n[6 + i] for i in range(3))
        self.k += 1
        return gyro, acc, mag


def run_static(est, imu, q_true, seconds, use_mag=True, aligning=False):
    for _ in range(int(seconds / DT)):
        g, a, m = imu.sample(q_true, (0.0, 0.0, 0.0))
        est.update(DT, g, a, m if use_mag else None, aligning=aligning)


def tilt_error(q_est, q_true):
    """Angle between the estimated and true world-down axis in the body [rad]."""
    a = Q.rotate_world_to_body(q_est, (0.0, 0.0, 1.0))
    b = Q.rotate_world_to_body(q_true, (0.0, 0.0, 1.0))
    return math.acos(max(-1.0, min(1.0, sum(x * y for x, y in zip(a, b, strict=True)))))


@pytest.mark.parametrize("euler", [(0.0, 0.0, 0.0), (0.4, -0.3, 2.0), (-0.6, 0.5, -2.8),
                                   (0.0, 0.0, math.pi - 0.01)])
def test_converges_from_level_and_tilted_start_with_gyro_bias(euler):
    q_true = Q.quat_from_euler(*euler)
    est = AttitudeEstimator()
    imu = Imu()
    run_static(est, imu, q_true, 80.0)
    assert est.converged
    assert Q.quat_angle_between(est.q_wxyz, q_true) < math.radians(0.5)
    assert np.linalg.norm(np.subtract(est.gyro_bias_frd_rad_s, BIAS)) < 0.002
    # rates are gyro minus bias: near zero at rest
    assert np.linalg.norm(est.rates_frd_rad_s) < 0.02


def test_initialisation_from_first_sample_gives_tilt_and_heading():
    q_true = Q.quat_from_euler(0.3, -0.2, 1.2)
    est = AttitudeEstimator()
    imu = Imu(gyro_sigma=0.0, acc_sigma=0.0, mag_sigma=0.0)
    assert not est.initialised
    g, a, m = imu.sample(q_true, (0.0, 0.0, 0.0))
    est.update(DT, g, a, m)
    assert est.initialised
    assert Q.quat_angle_between(est.q_wxyz, q_true) < 1e-9


def test_tracks_a_rotating_vehicle():
    est = AttitudeEstimator()
    imu = Imu(seed=3)
    q = Q.quat_from_euler(0.1, 0.2, 0.3)
    run_static(est, imu, q, 60.0)  # learn the bias first
    worst = 0.0
    for k in range(20000):
        t = k * DT
        rate = (0.3 * math.sin(t), 0.2 * math.cos(0.7 * t), 0.4 * math.sin(0.3 * t))
        q = Q.quat_integrate_body_rate(q, rate, DT)
        g, a, m = imu.sample(q, rate)
        est.update(DT, g, a, m)
        worst = max(worst, Q.quat_angle_between(est.q_wxyz, q))
    assert worst < math.radians(1.5)


def test_mag_fixes_heading_against_a_yaw_gyro_bias():
    q_true = Q.quat_from_euler(0.0, 0.0, 0.5)
    without = AttitudeEstimator()
    with_mag = AttitudeEstimator()
    imu_a, imu_b = Imu(seed=5), Imu(seed=5)
    # both start with a magnetometer heading, then one loses the magnetometer
    for est, imu in ((without, imu_a), (with_mag, imu_b)):
        g, a, m = imu.sample(q_true, (0.0, 0.0, 0.0))
        est.update(DT, g, a, m)
    run_static(without, imu_a, q_true, 30.0, use_mag=False)
    run_static(with_mag, imu_b, q_true, 30.0, use_mag=True)
    yaw_err_without = abs(Q.wrap_pi(Q.quat_yaw(without.q_wxyz) - 0.5))
    yaw_err_with = abs(Q.wrap_pi(Q.quat_yaw(with_mag.q_wxyz) - 0.5))
    assert yaw_err_without > 0.2  # ~0.015 rad/s z bias for 30 s, unobservable while level
    assert yaw_err_with < math.radians(1.0)
    assert abs(with_mag.gyro_bias_frd_rad_s[2] - BIAS[2]) < 0.003


def test_first_mag_sample_sets_heading_when_initialised_without_mag():
    q_true = Q.quat_from_euler(0.2, 0.1, -2.0)
    est = AttitudeEstimator()
    imu = Imu(seed=7, bias=(0.0, 0.0, 0.0))
    for _ in range(500):
        g, a, _m = imu.sample(q_true, (0.0, 0.0, 0.0))
        est.update(DT, g, a, None)
    assert abs(Q.quat_yaw(est.q_wxyz)) < 0.01  # no heading information yet: yaw 0
    g, a, m = Imu(seed=8, bias=(0.0, 0.0, 0.0)).sample(q_true, (0.0, 0.0, 0.0))
    est.update(DT, g, a, m)
    assert abs(Q.wrap_pi(Q.quat_yaw(est.q_wxyz) + 2.0)) < 0.03


def test_mag_cannot_tilt_the_attitude():
    # a magnetometer field 40 deg off the configured declination (and with a different dip)
    q_true = Q.quat_from_euler(0.3, -0.2, 0.7)
    bad_field = (0.21 * math.cos(0.7), 0.21 * math.sin(0.7), 0.2)
    est = AttitudeEstimator()
    imu = Imu(seed=9, bias=(0.0, 0.0, 0.0), mag_ned=bad_field)
    run_static(est, imu, q_true, 20.0)
    assert tilt_error(est.q_wxyz, q_true) < math.radians(0.3)
    # the heading follows the wrong field, by the declination error
    yaw_err = Q.wrap_pi(Q.quat_yaw(est.q_wxyz) - 0.7)
    assert abs(yaw_err + 0.7) < 0.05


def test_strong_acceleration_is_gated_out_of_the_tilt_correction():
    q_true = Q.quat_from_euler(0.0, 0.0, 0.0)
    est = AttitudeEstimator()
    imu = Imu(seed=11, bias=(0.0, 0.0, 0.0), gyro_sigma=0.0, acc_sigma=0.0, mag_sigma=0.0)
    run_static(est, imu, q_true, 1.0)
    # 1.5 g horizontal acceleration with a level body: |f| is far from g, no correction
    for _ in range(2000):
        g, a, m = imu.sample(q_true, (0.0, 0.0, 0.0), acc_ned=(15.0, 0.0, 0.0))
        est.update(DT, g, a, m)
    assert tilt_error(est.q_wxyz, q_true) < 1e-6


def test_converged_is_false_before_init_and_for_converge_time():
    p = MahonyParams(converge_time_s=1.0)
    est = AttitudeEstimator(p)
    imu = Imu(seed=2)
    q_true = Q.quat_from_euler(0.1, 0.0, 0.0)
    assert not est.converged
    run_static(est, imu, q_true, 0.9)
    assert not est.converged
    run_static(est, imu, q_true, 0.2)
    assert est.converged


def test_reset_reinitialises_on_next_sample():
    est = AttitudeEstimator()
    imu = Imu(seed=4)
    run_static(est, imu, Q.quat_from_euler(0.0, 0.0, 0.0), 5.0)
    est.reset()
    assert not est.initialised and not est.converged
    assert est.gyro_bias_frd_rad_s == (0.0, 0.0, 0.0)
    q2 = Q.quat_from_euler(-0.5, 0.3, 1.0)
    g, a, m = Imu(seed=4, gyro_sigma=0, acc_sigma=0, mag_sigma=0).sample(q2, (0, 0, 0))
    est.update(DT, g, a, m)
    assert Q.quat_angle_between(est.q_wxyz, q2) < 1e-9


def test_gyro_bias_estimate_is_clamped():
    p = MahonyParams(gyro_bias_max_rad_s=0.01)
    est = AttitudeEstimator(p)
    imu = Imu(seed=6, bias=(0.03, -0.03, 0.03))
    run_static(est, imu, Q.quat_from_euler(0.0, 0.0, 0.0), 30.0)
    assert all(abs(b) <= 0.01 + 1e-15 for b in est.gyro_bias_frd_rad_s)


def test_known_acceleration_compensation_keeps_the_tilt_during_sustained_acceleration():
    """Level at rest, then pitch 17 deg nose down and accelerate north at g tan(17 deg) for
    10 s with the thrust along body -z (a multirotor's accelerometer sees thrust only)."""
    theta = math.atan2(3.0, G)
    results = {}
    for comp in (False, True):
        est = AttitudeEstimator()
        imu = Imu(seed=12)
        q = Q.quat_from_euler(0.0, 0.0, 0.4)
        run_static(est, imu, q, 20.0)
        rate = (0.0, -theta / 0.5, 0.0)
        for k in range(10500):
            r = rate if k < 500 else (0.0, 0.0, 0.0)
            q = Q.quat_integrate_body_rate(q, r, DT)
            pitch = Q.quat_to_euler(q)[1]
            acc = (-G * math.tan(pitch) * math.cos(0.4), -G * math.tan(pitch) * math.sin(0.4), 0.0)
            g, a, m = imu.sample(q, r, acc_ned=acc)
            est.update(DT, g, a, m, acc_ned_mps2=acc if comp else None)
        results[comp] = tilt_error(est.q_wxyz, q)
    assert results[True] < math.radians(0.5)
    assert results[False] > math.radians(10.0)  # the uncompensated filter follows thrust


def test_aligning_on_the_ground_learns_the_gyro_bias_fast_with_low_flight_gains():
    # GIVEN flight gains too low to learn a gyro bias in a few seconds
    p = MahonyParams(kp=0.2, ki=0.01, mag_kp=0.3, kp_align=4.0, ki_align=4.0)
    q = Q.quat_from_euler(0.05, -0.03, 0.7)
    slow = AttitudeEstimator(MahonyParams(kp=0.2, ki=0.01, mag_kp=0.3, kp_align=0.0,
                                          ki_align=0.0))
    fast = AttitudeEstimator(p)
    # WHEN both sit still for 3 s, the fast one aligning (disarmed on the ground)
    run_static(slow, Imu(seed=4), q, 3.0)
    run_static(fast, Imu(seed=4), q, 3.0, aligning=True)
    # THEN only the aligning one has the bias, and it then keeps it with the flight gains
    def bias_err(e):
        return max(abs(e.gyro_bias_frd_rad_s[i] - BIAS[i]) for i in range(3))
    assert bias_err(fast) < 0.002
    assert bias_err(slow) > 0.005
    run_static(fast, Imu(seed=5), q, 2.0)
    assert bias_err(fast) < 0.003
    assert tilt_error(fast.q_wxyz, q) < 0.01


def test_without_the_accelerometer_the_gyros_carry_the_attitude_alone():
    # GIVEN a converged estimator and an accelerometer that reads a 0.1 rad tilt (drag)
    q = Q.quat_from_euler(0.0, 0.0, 0.0)
    runs = {}
    for use_accel in (True, False):
        est = AttitudeEstimator()
        run_static(est, Imu(seed=6, bias=(0.0, 0.0, 0.0)), q, 3.0)
        g_ms2 = 9.80665
        drag = (0.0, -g_ms2 * math.sin(0.1), -g_ms2 * math.cos(0.1))
        # WHEN it runs 2 s on that reading with the accelerometer on or off
        for _ in range(2000):
            est.update(DT, (0.0, 0.0, 0.0), drag, None, use_accel=use_accel)
        runs[use_accel] = tilt_error(est.q_wxyz, q)
    # THEN only the one that used it followed the false tilt
    assert runs[True] > 0.05
    assert runs[False] < 0.01


def test_kinematic_acceleration_is_the_high_passed_derivative_of_the_velocity():
    # GIVEN a velocity ramp of 0.5 m/s^2 north, fresh and armed
    ka = KinematicAcceleration(tau_s=0.2)
    acc = None
    for k in range(5000):
        acc = ka.update(0.001, (0.5 * k * 0.001, 0.0, 0.0), True)
    # THEN after a few time constants the output is the ramp's slope (the discrete filter's
    # steady state: slope * (1 - dt / tau))
    assert acc is not None and acc == pytest.approx((0.5 * (1 - 0.001 / 0.2), 0.0, 0.0),
                                                    abs=1e-9)
    assert ka.acc_ned_mps2 == acc
    # WHEN the velocity is not fresh, there is none, and the filter restarts on the velocity
    assert ka.update(0.001, (3.0, 0.0, 0.0), False) is None and ka.acc_ned_mps2 is None
    assert ka.update(0.001, (3.0, 0.0, 0.0), True) == (0.0, 0.0, 0.0)
    # AND tau <= 0 turns it off
    ka.set_params(0.0)
    assert ka.update(0.001, (3.0, 0.0, 0.0), True) is None
