"""Tests of the per-axis Luenberger position observer (paper eq. 7-10) with delay compensation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from autopilot_shim.observer import (
    ObserverParams,
    PositionObserver,
    error_dynamics_matrix,
    gains_from_poles,
    sampled_error_transition,
    system_matrices,
)

DT = 0.001
US = 1000  # one 1 kHz tick in microseconds


@pytest.mark.parametrize(
    "poles, expected",
    [((-4.0, -5.0, -6.0), (15.0, 74.0, -120.0)),
     ((-5.0, -6.0, -7.0), (18.0, 107.0, -210.0)),
     ((-1.0, -1.0, -1.0), (3.0, 3.0, -1.0))],
)
def test_gains_from_poles_table(poles, expected):
    assert gains_from_poles(poles) == pytest.approx(expected)


pole = st.floats(-40.0, -0.1)


@given(st.tuples(pole, pole, pole))
def test_eigenvalues_of_a_minus_lh_equal_the_poles(poles):
    gains = gains_from_poles(poles)
    ev = np.sort_complex(np.linalg.eigvals(error_dynamics_matrix(gains)))
    # repeated poles are ill-conditioned (error ~ eps^(1/m)); compare polynomials instead
    assert np.allclose(np.poly(error_dynamics_matrix(gains)), np.poly(poles), rtol=1e-9)
    if min(abs(a - b) for a, b in ((poles[0], poles[1]), (poles[1], poles[2]),
                                   (poles[0], poles[2]))) > 0.5:
        assert np.allclose(ev, np.sort_complex(np.array(poles, dtype=complex)), rtol=1e-6)


def test_error_dynamics_matrix_is_a_minus_lh():
    a, _b, h = system_matrices()
    gains = (3.0, 5.0, -7.0)
    assert np.array_equal(error_dynamics_matrix(gains), a - np.array(gains).reshape(3, 1) @ h)


@pytest.mark.parametrize("poles", [(0.0, -1.0, -2.0), (1.0, -1.0, -2.0), (math.nan, -1.0, -2.0)])
def test_gains_from_poles_rejects_non_negative_or_nan_poles(poles):
    with pytest.raises(ValueError):
        gains_from_poles(poles)


def make(**kw) -> PositionObserver:
    return PositionObserver(ObserverParams(**kw))


def start(obs, pos, vel, bias):
    """Observer at t = 0 with the given estimate and a measurement of the origin."""
    obs.predict(DT, 0, (0.0, 0.0, 0.0))
    obs.reset(pos, vel, bias)
    assert obs.add_position(0, (0.0, 0.0, 0.0))


def test_simulated_error_decays_with_the_configured_poles():
    """Measurement every tick: the estimation error follows expm((A - LH) t) e0."""
    obs = make()
    truth_bias = (0.03, -0.02, 0.025)
    start(obs, (0.05, -0.04, 0.03), (0.02, 0.01, -0.03), (0.0, 0.0, 0.0))
    e0 = {0: np.array([-0.05, -0.02, truth_bias[0]]), 2: np.array([-0.03, 0.03, truth_bias[2]])}
    errs = {0: [], 2: []}
    for k in range(1, 4001):
        obs.predict(DT, k * US, truth_bias)  # vehicle at rest at the origin: a_meas = bias
        obs.add_position(k * US, (0.0, 0.0, 0.0))
        for ax in (0, 2):
            errs[ax].append((0.0 - obs.pos_ned_m[ax], 0.0 - obs.vel_ned_mps[ax],
                             truth_bias[ax] - obs.bias_ned_mps2[ax]))
    for ax, gains, slowest in ((0, obs.gains_xy, -4.0), (2, obs.gains_z, -5.0)):
        m = error_dynamics_matrix(gains)
        e = np.array(errs[ax])
        scale = np.abs(e).max(axis=0)
        for t in (0.1, 0.3, 1.0, 2.0):
            expected = expm(m * t) @ e0[ax]
            got = e[int(round(t / DT)) - 1]
            assert np.all(np.abs(got - expected) < 0.01 * scale)
        # asymptotic decay rate = slowest pole
        i1, i2 = int(2.5 / DT), int(3.5 / DT)
        rate = math.log(abs(e[i2, 0]) / abs(e[i1, 0])) / ((i2 - i1) * DT)
        assert rate == pytest.approx(slowest, rel=0.08)


def test_sampled_error_transition_predicts_the_10hz_simulation():
    obs = make()
    start(obs, (0.04, 0.0, 0.0), (-0.03, 0.0, 0.0), (0.02, 0.0, 0.0))
    m = sampled_error_transition(obs.gains_xy, 0.1)
    e = np.array([-0.04, 0.03, -0.02])
    traj = []
    for k in range(1, 2001):
        obs.predict(DT, k * US, (0.0, 0.0, 0.0))
        if k % 100 == 0:
            obs.add_position(k * US, (0.0, 0.0, 0.0))
            e = m @ e
            got = np.array([-obs.pos_ned_m[0], -obs.vel_ned_mps[0], -obs.bias_ned_mps2[0]])
            traj.append((got, e))
    scale = np.abs(np.array([g for g, _ in traj])).max(axis=0)
    for got, expected in traj:
        assert np.all(np.abs(got - expected) < 0.01 * scale)
    # and the effective 10 Hz poles are stable with the documented rates
    rates = np.log(np.linalg.eigvals(m).astype(complex)).real / 0.1
    assert rates.max() < -2.5


def test_bias_estimate_converges_to_a_constant_accelerometer_bias():
    bias = (0.25, -0.15, 0.3)
    # noise free: converges to the bias itself
    obs = make()
    for k in range(1, 15001):
        obs.predict(DT, k * US, bias)
        if k % 100 == 0:
            assert obs.add_position(k * US, (0.0, 0.0, 0.0))
    assert np.allclose(obs.bias_ned_mps2, bias, atol=1e-3)
    assert np.allclose(obs.vel_ned_mps, (0, 0, 0), atol=1e-3)
    # noisy IMU (0.12 m/s^2 per sample) and vision (1 cm): converges in the mean
    rng = np.random.default_rng(0)
    obs = make()
    est = []
    for k in range(1, 40001):
        a = tuple(bias[i] + 0.12 * rng.standard_normal() for i in range(3))
        obs.predict(DT, k * US, a)
        if k % 100 == 0:
            y = tuple(0.01 * rng.standard_normal() for _ in range(3))
            assert obs.add_position(k * US, y)
        if k > 10000:
            est.append(obs.bias_ned_mps2)
    assert np.allclose(np.mean(est, axis=0), bias, atol=0.03)
    assert np.allclose(obs.vel_ned_mps, (0, 0, 0), atol=0.2)


def moving_run(delay_compensation: bool, seed: int = 3, delay_ms: int = 50):
    """60 s of a 1 m / 1.2 rad/s sinusoid in x and y; 10 Hz noisy, delayed positions."""
    rng = np.random.default_rng(seed)
    obs = make(delay_compensation=delay_compensation)
    pending = []
    sq_err = []
    w = 1.2
    for k in range(60000):
        t = k * DT
        p = (math.sin(w * t), 0.5 * math.cos(w * t), -1.0)
        a = (-w * w * math.sin(w * t), -0.5 * w * w * math.cos(w * t), 0.0)
        u = tuple(a[i] + 0.1 + 0.12 * rng.standard_normal() for i in range(3))
        obs.predict(DT, k * US, u)
        if k % 100 == 0:
            y = tuple(p[i] + 0.01 * rng.standard_normal() for i in range(3))
            pending.append(((k + delay_ms) * US, k * US, y))
        while pending and pending[0][0] <= k * US:
            _, t_c, y = pending.pop(0)
            assert obs.add_position(t_c, y)
        if t > 10.0:
            sq_err.append(sum((obs.pos_ned_m[i] - p[i]) ** 2 for i in range(2)))
    return math.sqrt(np.mean(sq_err))


def test_delay_compensation_gives_lower_rms_than_on_arrival_on_a_moving_trajectory():
    rms_comp = moving_run(True)
    rms_arrival = moving_run(False)
    assert rms_comp < 0.03
    assert rms_comp < 0.5 * rms_arrival


def test_delayed_measurement_gives_the_same_state_as_an_on_time_one():
    """Replay from the capture time reproduces exactly what an undelayed measurement gives."""
    rng = np.random.default_rng(5)
    on_time, delayed = make(), make()
    for o in (on_time, delayed):
        o.add_position(0, (0.0, 0.0, 0.0))
    inputs = [tuple(rng.standard_normal(3)) for _ in range(3000)]
    meas = {}
    for k in range(1, 3001):
        for o in (on_time, delayed):
            o.predict(DT, k * US, inputs[k - 1])
        if k % 100 == 0:
            meas[k] = tuple(rng.standard_normal(3) * 0.1)
            on_time.add_position(k * US, meas[k])
        if k % 100 == 70 and k > 100:
            kc = k - 70
            delayed.add_position(kc * US, meas[kc])
            assert np.allclose(delayed.pos_ned_m, on_time.pos_ned_m, atol=1e-12)
            assert np.allclose(delayed.vel_ned_mps, on_time.vel_ned_mps, atol=1e-12)
            assert np.allclose(delayed.bias_ned_mps2, on_time.bias_ned_mps2, atol=1e-12)


def test_not_valid_before_first_measurement():
    obs = make()
    for k in range(1, 100):
        obs.predict(DT, k * US, (1.0, 1.0, 1.0))
    assert not obs.valid
    assert not obs.coasting
    assert obs.last_measurement_usec is None
    assert obs.pos_ned_m == (0.0, 0.0, 0.0)
    assert obs.add_position(50 * US, (1.0, 2.0, 3.0))
    assert obs.valid
    assert obs.last_measurement_usec == 50 * US


def test_first_measurement_is_delay_compensated():
    obs = make()
    for k in range(1, 101):
        obs.predict(DT, k * US, (0.0, 0.0, 0.0))
    obs.add_position(50 * US, (1.0, 2.0, 3.0))
    # initialised at the capture time, then 50 corrected steps with zero innovation
    assert obs.pos_ned_m == pytest.approx((1.0, 2.0, 3.0))
    assert obs.vel_ned_mps == (0.0, 0.0, 0.0)


def test_coasting_after_timeout_then_reinit_on_return():
    obs = make(timeout_s=0.5)
    bias = (0.1, 0.0, 0.0)
    k = 0
    for k in range(1, 10001):
        obs.predict(DT, k * US, bias)
        if k % 100 == 0:
            obs.add_position(k * US, (0.0, 0.0, 0.0))
    last = k
    # measurements stop; a real (unmeasured) acceleration of 1 m/s^2 in y starts
    b_before = None
    for k in range(last + 1, last + 1001):
        obs.predict(DT, k * US, (bias[0], 1.0, 0.0))
        if k - last <= 500:
            assert not obs.coasting
        else:
            assert obs.coasting
            if b_before is None:
                b_before = obs.bias_ned_mps2
    assert obs.bias_ned_mps2 == b_before  # bias held while coasting
    # pure integration: velocity integrates the unmeasured acceleration
    assert obs.vel_ned_mps[1] == pytest.approx(1.0, abs=0.15)
    vel_before = obs.vel_ned_mps
    # the vision comes back with a position far from the estimate: re-initialise, no pull
    now = last + 1000
    assert obs.add_position(now * US, (5.0, 6.0, -2.0))
    assert not obs.coasting
    assert obs.pos_ned_m == pytest.approx((5.0, 6.0, -2.0), abs=1e-9)
    assert obs.vel_ned_mps == pytest.approx(vel_before, abs=1e-9)
    assert obs.bias_ned_mps2 == b_before


def test_reset_counter_change_reinitialises_position():
    obs = make()
    for k in range(1, 2001):
        obs.predict(DT, k * US, (0.0, 0.0, 0.0))
        if k % 100 == 0:
            obs.add_position(k * US, (1.0, 1.0, 1.0), reset_counter=3)
    obs.predict(DT, 2001 * US, (0.0, 0.0, 0.0))
    # same counter: a jump is filtered (pulled slowly)
    obs.add_position(2001 * US, (3.0, 3.0, 3.0), reset_counter=3)
    assert obs.pos_ned_m[0] < 1.1
    # new counter: the map frame changed, take the measurement as the position
    obs.predict(DT, 2002 * US, (0.0, 0.0, 0.0))
    obs.add_position(2002 * US, (-4.0, 2.0, 0.5), reset_counter=4)
    assert obs.pos_ned_m == pytest.approx((-4.0, 2.0, 0.5))


@pytest.mark.parametrize("bad", [(math.nan, 0.0, 0.0), (0.0, math.inf, 0.0), (0.0, 0.0, -math.inf)])
def test_nan_or_inf_measurement_is_rejected_and_counted(bad):
    obs = make()
    obs.predict(DT, US, (0.0, 0.0, 0.0))
    assert obs.add_position(US, (0.0, 0.0, 0.0))
    obs.predict(DT, 2 * US, (0.0, 0.0, 0.0))
    state = (obs.pos_ned_m, obs.vel_ned_mps, obs.bias_ned_mps2)
    assert not obs.add_position(2 * US, bad)
    assert obs.rejected_count == 1
    assert (obs.pos_ned_m, obs.vel_ned_mps, obs.bias_ned_mps2) == state


def test_future_too_old_and_out_of_order_measurements_are_rejected():
    obs = make(history_s=0.5)
    for k in range(1, 1001):
        obs.predict(DT, k * US, (0.0, 0.0, 0.0))
    assert not obs.add_position(1001 * US, (0.0, 0.0, 0.0))  # in the future
    assert not obs.add_position(400 * US, (0.0, 0.0, 0.0))  # older than the 0.5 s buffer
    assert obs.rejected_count == 2
    assert obs.add_position(900 * US, (0.0, 0.0, 0.0))
    assert not obs.add_position(850 * US, (0.0, 0.0, 0.0))  # older than the last one
    assert obs.rejected_count == 3
    assert obs.accepted_count == 1


def test_without_delay_compensation_capture_time_is_ignored():
    obs = make(delay_compensation=False)
    for k in range(1, 1001):
        obs.predict(DT, k * US, (0.0, 0.0, 0.0))
    assert obs.add_position(10 * US, (1.0, 0.0, 0.0))  # would be too old with compensation
    assert obs.last_measurement_usec == 1000 * US


def test_explicit_reset_sets_state_and_discards_history():
    obs = make()
    for k in range(1, 201):
        obs.predict(DT, k * US, (0.0, 0.0, 0.0))
    obs.reset((1.0, 2.0, 3.0), (0.5, 0.0, -0.5))
    assert obs.valid and not obs.coasting
    assert obs.pos_ned_m == (1.0, 2.0, 3.0)
    assert obs.vel_ned_mps == (0.5, 0.0, -0.5)
    obs.predict(DT, 201 * US, (0.0, 0.0, 0.0))
    assert obs.pos_ned_m == pytest.approx((1.0005, 2.0, 2.9995))
    assert not obs.add_position(150 * US, (0.0, 0.0, 0.0))  # captured before the reset


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 20))
def test_a_stationary_truth_is_never_left_by_noise_free_measurements(period_ms_tenths):
    """Any measurement period: a consistent estimate stays exactly on the truth."""
    obs = make()
    obs.predict(DT, US, (0.0, 0.0, 0.0))
    obs.add_position(US, (1.0, -2.0, 0.5))
    period = 10 * period_ms_tenths
    for k in range(2, 2000):
        obs.predict(DT, k * US, (0.0, 0.0, 0.0))
        if k % period == 0:
            obs.add_position(k * US, (1.0, -2.0, 0.5))
    assert obs.pos_ned_m == pytest.approx((1.0, -2.0, 0.5), abs=1e-12)
    assert obs.vel_ned_mps == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
