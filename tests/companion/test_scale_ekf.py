"""Tests of the visual-scale EKF (paper Sec. IV-C, eq. 1-6).

Synthetic flights: the truth is integrated from a piecewise-constant vertical acceleration
(hover at ``climb_m`` above the VSLAM origin, then a sinusoidal climb of +-``amp_m``), so the
filter's zero-order-hold process model is exact and any error comes from the sensor noise
(seeded): IMU 100 Hz with the MPU-6000's 0.0039 m/s^2/sqrt(Hz), pressure 50 Hz with 0.1 m
(MS5611), VSLAM height 20 Hz (the sim camera's rate) with 5 mm, in map units times lambda.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from companion.scale_ekf import (
    GRAVITY_MPS2,
    ScaleEkf,
    ScaleEkfParams,
    ScaleEkfState,
    vertical_accel_up_mps2,
)

DT_US = 10_000                     # 100 Hz IMU
BIAS_M = 1.7


# -- synthetic flights ----------------------------------------------------------------------

@dataclass(frozen=True)
class Flight:
    scale: float                                  # true lambda [map units / m]
    bias_m: float                                 # true pressure bias [m]
    motion_start_us: int
    imu: list[tuple[int, float]]                  # (time, measured a_z up) from t = 0
    height_m: list[float]                         # true p_z after each IMU sample
    pressure: list[tuple[int, float]]             # (capture time, h_p [m])
    vision: list[tuple[int, float]]               # (capture time, h_v [map units])
    init: tuple[int, float, float, float]         # initialise(time, h_v, h_p, h_p_origin)


def make_flight(scale: float, seed: int, *, duration_s: float, motion_start_s: float = 1.0,
                amp_m: float = 0.3, freq_hz: float = 0.5, climb_m: float = 1.0,
                bias_m: float = BIAS_M, vision_noise_m: float = 0.005,
                pressure_noise_m: float = 0.1, accel_density: float = 0.0039,
                vision_period_us: int = 50_000, pressure_period_us: int = 20_000,
                vision_offset_us: int = 0, pressure_offset_us: int = 0,
                meas_end_s: float | None = None, accel_bias_mps2: float = 0.0,
                motion_end_s: float = math.inf, accel_scale_error: float = 0.0) -> Flight:
    rng = np.random.default_rng(seed)
    n = int(round(duration_s * 1e6 / DT_US))
    omega = 2.0 * math.pi * freq_hz
    t0m = int(round(motion_start_s * 1e6))
    acc = np.zeros(n + 1)                          # acc[k]: true a over (t_{k-1}, t_k]
    for k in range(1, n + 1):
        tm = (k - 0.5) * DT_US * 1e-6 - motion_start_s
        moving = 0.0 < tm < motion_end_s - motion_start_s
        acc[k] = amp_m * omega * omega * math.cos(omega * tm) if moving else 0.0
    p = np.zeros(n + 1)
    v = np.zeros(n + 1)
    p[0] = climb_m
    dt = DT_US * 1e-6
    for k in range(1, n + 1):
        p[k] = p[k - 1] + v[k - 1] * dt + 0.5 * acc[k] * dt * dt
        v[k] = v[k - 1] + acc[k] * dt

    def truth_at(t_us: int) -> float:
        k = -(-t_us // DT_US)                      # the interval (t_{k-1}, t_k] holding t
        if k == 0:
            return float(p[0])
        tau = (t_us - (k - 1) * DT_US) * 1e-6
        return float(p[k - 1] + v[k - 1] * tau + 0.5 * acc[k] * tau * tau)

    sigma_a = accel_density * math.sqrt(1e6 / DT_US)
    # the sensor reads (1 + accel_scale_error) times the true acceleration, plus its bias
    imu = [(0, 0.0)] + [(k * DT_US, float((1.0 + accel_scale_error) * acc[k] + accel_bias_mps2
                                          + rng.normal(0.0, sigma_a)))
                        for k in range(1, n + 1)]
    t_end = n * DT_US if meas_end_s is None else int(meas_end_s * 1e6)
    pressure = [(t, truth_at(t) + bias_m + float(rng.normal(0.0, pressure_noise_m)))
                for t in range(pressure_period_us + pressure_offset_us, t_end + 1,
                               pressure_period_us)]
    vision = [(t, scale * truth_at(t) + float(rng.normal(0.0, vision_noise_m * scale)))
              for t in range(vision_period_us + vision_offset_us, t_end + 1,
                             vision_period_us)]
    init = (0, scale * climb_m + float(rng.normal(0.0, vision_noise_m * scale)),
            climb_m + bias_m + float(rng.normal(0.0, pressure_noise_m)),
            bias_m + float(rng.normal(0.0, pressure_noise_m)))
    return Flight(scale, bias_m, t0m, imu, list(p), pressure, vision, init)


def matched_params(scale: float, **kw: float) -> ScaleEkfParams:
    """Filter parameters matched to :func:`make_flight`'s default sensors."""
    base: dict = dict(vision_noise_map=0.005 * scale, pressure_noise_m=0.1,
                      accel_noise_mps2_per_sqrthz=0.01, bias_random_walk_m_per_sqrts=0.01)
    base.update(kw)
    return ScaleEkfParams(**base)


def schedule(flight: Flight, vision_delays_us: list[int] | int = 0,
             pressure_delays_us: list[int] | int = 0) -> list[list[tuple[str, int, float]]]:
    """Per IMU index: the measurements delivered right after that sample, by arrival time.

    A measurement captured at ``t`` with delay ``d`` arrives at ``t + d`` and is delivered
    after the first IMU sample at or after its arrival.
    """
    def delays(d: list[int] | int, n: int) -> list[int]:
        return [d] * n if isinstance(d, int) else list(d)

    arrivals = []
    for kind, meas, dl in (("p", flight.pressure, delays(pressure_delays_us, len(flight.pressure))),
                           ("v", flight.vision, delays(vision_delays_us, len(flight.vision)))):
        for (t, z), d in zip(meas, dl, strict=True):
            arrivals.append((t + d, kind, t, z))
    arrivals.sort(key=lambda a: (a[0], a[1], a[2]))
    out: list[list[tuple[str, int, float]]] = [[] for _ in flight.imu]
    for arrival, kind, t, z in arrivals:
        k = -(-arrival // DT_US)
        assert k < len(flight.imu), "measurement arrives after the last IMU sample"
        out[k].append((kind, t, z))
    return out


def fly(ekf: ScaleEkf, flight: Flight, sched: list[list[tuple[str, int, float]]] | None = None,
        on_sample=None, initialise: bool | tuple = True, last_k: int | None = None) -> None:
    """Feed ``flight`` to ``ekf`` up to IMU index ``last_k``: IMU samples in order,
    measurements as scheduled; ``initialise`` after the first sample with ``flight.init``
    (True), the given arguments (a tuple) or not at all (False)."""
    sched = schedule(flight) if sched is None else sched
    imu = flight.imu if last_k is None else flight.imu[:last_k + 1]
    for k, (t, a) in enumerate(imu):
        ekf.predict(t, a)
        if k == 0 and initialise is not False:
            args = flight.init if initialise is True else initialise
            assert ekf.initialise(*args).accepted
        for kind, tm, z in sched[k]:
            (ekf.update_pressure if kind == "p" else ekf.update_vision)(tm, z)
        if on_sample is not None:
            on_sample(k, t, ekf.state())


def assert_states_close(a: ScaleEkfState, b: ScaleEkfState, rel: float = 1e-9) -> None:
    for f in fields(ScaleEkfState):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, float):
            assert x == pytest.approx(y, rel=rel, abs=1e-12), f.name
        else:
            assert x == y, f.name


# -- eq. 1 helper ---------------------------------------------------------------------------

def _frd_specific_force(q_wxyz, accel_ned_mps2) -> list[float]:
    """f_body = R^T (a_ned - g e_down), with R = body->NED from scipy (scalar-last)."""
    w, x, y, z = q_wxyz
    r = Rotation.from_quat([x, y, z, w]).as_matrix()
    f_ned = np.asarray(accel_ned_mps2, float) - np.array([0.0, 0.0, GRAVITY_MPS2])
    return list(r.T @ f_ned)


_ROLL30 = (math.cos(math.radians(15)), math.sin(math.radians(15)), 0.0, 0.0)


@pytest.mark.parametrize("q, f_frd, expected", [
    ((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, -GRAVITY_MPS2), 0.0),           # level, at rest
    ((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, -GRAVITY_MPS2 - 2.0), 2.0),     # level, pushing up
    ((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), -GRAVITY_MPS2),           # free fall
    ((2.0, 0.0, 0.0, 0.0), (0.0, 0.0, -GRAVITY_MPS2 - 1.0), 1.0),     # non-unit quaternion
    ((0.0, 1.0, 0.0, 0.0), (0.0, 0.0, GRAVITY_MPS2), 0.0),            # upside down, at rest
    (_ROLL30, tuple(_frd_specific_force(_ROLL30, (0, 0, 0))), 0.0),   # rolled 30 deg, hover
    (_ROLL30, tuple(_frd_specific_force(_ROLL30, (1, 2, -3))), 3.0),  # rolled, climbing
])
def test_vertical_accel_up_table(q, f_frd, expected):
    assert vertical_accel_up_mps2(q, f_frd) == pytest.approx(expected, abs=1e-9)


@given(st.tuples(*[st.floats(-1.0, 1.0)] * 4).filter(lambda q: sum(c * c for c in q) > 0.01),
       st.tuples(*[st.floats(-20.0, 20.0)] * 3))
def test_vertical_accel_up_is_minus_ned_down_acceleration(q, a_ned):
    f = _frd_specific_force(q, a_ned)
    assert vertical_accel_up_mps2(q, f) == pytest.approx(-a_ned[2], abs=1e-6)


def test_vertical_accel_rejects_zero_quaternion():
    with pytest.raises(ValueError):
        vertical_accel_up_mps2((0, 0, 0, 0), (0, 0, -9.8))


# -- convergence ----------------------------------------------------------------------------

@pytest.mark.parametrize("scale", [0.5, 3.0])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_converges_to_known_scale_and_bias_within_2s_of_motion(scale, seed):
    flight = make_flight(scale, seed, duration_s=7.0)
    ekf = ScaleEkf(matched_params(scale))
    t_check = flight.motion_start_us + 2_000_000
    seen: dict[str, object] = {"conv_before_motion": False, "conv_at_2s": None}

    def check(k, t, s):
        if t < flight.motion_start_us:
            seen["conv_before_motion"] = seen["conv_before_motion"] or s.converged
        if t >= t_check:
            assert abs(s.scale / scale - 1.0) < 0.02, (t, s.scale)
            assert abs(s.bias_m - flight.bias_m) < 0.05, (t, s.bias_m)
        if t == t_check:
            seen["conv_at_2s"] = s.converged

    fly(ekf, flight, on_sample=check)
    assert seen["conv_before_motion"] is False
    assert seen["conv_at_2s"] is True
    final = ekf.state()
    assert math.sqrt(final.scale_var) / final.scale < 0.01
    assert final.height_m == pytest.approx(flight.height_m[-1], abs=0.02)
    c = ekf.counts()
    assert c.vision_accepted >= 0.97 * len(flight.vision)
    assert c.pressure_accepted >= 0.97 * len(flight.pressure)


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("accel_bias_mps2", [-0.03, 0.03])
def test_an_accelerometer_bias_is_estimated(seed, accel_bias_mps2):
    # GIVEN a flight whose accelerometer reads accel_bias_mps2 [m/s^2] too high (vertical),
    # unknown to the filter but within its stated prior
    flight = make_flight(1.5, seed, duration_s=20.0, accel_bias_mps2=accel_bias_mps2)
    ekf = ScaleEkf(matched_params(1.5, accel_bias_std_mps2=0.05))
    # WHEN it flies 19 s of climbs and descents
    fly(ekf, flight)
    # THEN the bias state holds the bias, within its own 3 sigma, and the scale is right
    s = ekf.state()
    assert s.accel_bias_mps2 == pytest.approx(accel_bias_mps2, abs=0.005)
    assert abs(s.accel_bias_mps2 - accel_bias_mps2) < 3.0 * math.sqrt(s.accel_bias_var)
    assert s.scale == pytest.approx(1.5, rel=0.01)


def test_without_a_bias_prior_the_filter_is_the_papers_four_state_one():
    # the paper's model (no accelerometer bias): a zero prior and random walk keep beta at 0
    flight = make_flight(1.5, 1, duration_s=5.0, accel_bias_mps2=0.02)
    ekf = ScaleEkf(matched_params(1.5, accel_bias_std_mps2=0.0,
                                  accel_bias_random_walk_mps2_per_sqrts=0.0))
    fly(ekf, flight)
    s = ekf.state()
    assert s.accel_bias_mps2 == 0.0 and s.accel_bias_var == 0.0
    cov = np.array(ekf.internal_covariance())
    assert cov.shape == (6, 6)
    # no bias and (accel_scale_std 0) no accelerometer scale error: both rows stay zero
    assert np.all(cov[4:, :] == 0.0) and np.all(cov[:, 4:] == 0.0)


# -- positivity -----------------------------------------------------------------------------

@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1),
       log10_factor=st.one_of(st.sampled_from([-1.0, 1.0]), st.floats(-1.0, 1.0)),
       cause=st.sampled_from(["vision", "pressure"]))
def test_scale_stays_positive_and_recovers_from_a_bad_start(seed, log10_factor, cause):
    factor = 10.0 ** log10_factor
    flight = make_flight(1.0, seed, duration_s=9.0, climb_m=3.0)
    t, hv, hp, hp0 = flight.init
    if cause == "vision":                          # the second view's map height is off
        hv *= factor
    else:                                          # the baro climb is off
        hp = hp0 + (hp - hp0) / factor
    ekf = ScaleEkf(matched_params(1.0))
    start = []

    def check(k, t, s):
        if k == 0:
            start.append(s.scale)
        assert s.scale > 0.0 and math.isfinite(s.scale)
        assert s.scale_var >= 0.0

    fly(ekf, flight, on_sample=check, initialise=(t, hv, hp, hp0))
    assert start[0] == pytest.approx(factor, rel=0.25)  # it did start from the bad pair
    assert ekf.state().scale == pytest.approx(1.0, rel=0.05)


_value = st.one_of(st.floats(-1e4, 1e4), st.sampled_from([0.0, -1e4, 1e4, 1e-300]))


@settings(max_examples=60, deadline=None)
@given(gate=st.sampled_from([9.0, math.inf]),
       steps=st.lists(st.tuples(st.sampled_from(["p", "v", "imu"]), _value,
                                st.floats(-30.0, 30.0)), min_size=1, max_size=60))
def test_scale_stays_positive_under_adversarial_measurements(gate, steps):
    ekf = ScaleEkf(ScaleEkfParams(gate_nis=gate, rejects_before_reset=2))
    ekf.predict(0, 0.0)
    assert ekf.initialise(0, 1.0, 2.7, 1.7).accepted
    t = 0
    for kind, z, a in steps:
        t += DT_US
        ekf.predict(t, a)
        if kind == "p":
            ekf.update_pressure(t, z)
        elif kind == "v":
            ekf.update_vision(t, z)
        s = ekf.state()
        assert s.scale > 0.0 and math.isfinite(s.scale)
        assert s.scale_var >= 0.0 and math.isfinite(s.scale_var)
        assert math.isfinite(s.height_m) and math.isfinite(s.bias_m)


# -- outliers -------------------------------------------------------------------------------

@pytest.mark.parametrize("kind, glitch_m", [("v", 2.0), ("v", -2.0), ("p", 2.0), ("p", -2.0)])
def test_outlier_is_gated_and_does_not_move_the_estimate(kind, glitch_m):
    scale = 3.0
    flight = make_flight(scale, 7, duration_s=6.0)
    t_glitch = 5_000_000
    meas = flight.vision if kind == "v" else flight.pressure
    i = next(j for j, (t, _) in enumerate(meas) if t == t_glitch)
    z_true = meas[i][1]
    z_glitch = z_true + glitch_m * (scale if kind == "v" else 1.0)   # 2 m in map units
    sched = schedule(flight)
    k_glitch = t_glitch // DT_US
    sched_without = [list(s) for s in sched]
    sched_without[k_glitch] = [m for m in sched[k_glitch] if (m[0], m[1]) != (kind, t_glitch)]

    ref = ScaleEkf(matched_params(scale))
    fly(ref, flight, sched_without, last_k=k_glitch)
    ekf = ScaleEkf(matched_params(scale))
    fly(ekf, flight, sched_without, last_k=k_glitch)
    before = ekf.counts()
    assert ekf.state().converged
    update = ekf.update_vision if kind == "v" else ekf.update_pressure
    res = update(t_glitch, z_glitch)
    assert not res.accepted
    assert res.reason.startswith("rejected")
    assert res.nis > ekf.params.gate_nis
    assert res.innovation == pytest.approx(z_glitch - z_true, rel=0.1)
    assert ekf.state() == ref.state()                       # the estimate did not move
    after = ekf.counts()
    if kind == "v":
        assert (after.vision_rejected, after.vision_accepted) == (
            before.vision_rejected + 1, before.vision_accepted)
    else:
        assert (after.pressure_rejected, after.pressure_accepted) == (
            before.pressure_rejected + 1, before.pressure_accepted)
    # a good measurement of the same kind is accepted and counted
    good = update(t_glitch, z_true)
    assert good.accepted and good.reason.startswith("accepted")
    c = ekf.counts()
    assert (c.vision_accepted if kind == "v" else c.pressure_accepted) == (
        (after.vision_accepted if kind == "v" else after.pressure_accepted) + 1)


# -- delays and order -----------------------------------------------------------------------

@pytest.mark.parametrize("vision_offset_us, pressure_offset_us", [(0, 0), (3_000, 7_500)])
def test_delayed_out_of_order_measurements_equal_in_time_order(vision_offset_us,
                                                                pressure_offset_us):
    flight = make_flight(0.5, 11, duration_s=4.0, meas_end_s=3.8,
                         vision_offset_us=vision_offset_us,
                         pressure_offset_us=pressure_offset_us)
    in_order = schedule(flight)
    delayed = schedule(flight, vision_delays_us=60_000, pressure_delays_us=20_000)
    # the delayed arrival order really interleaves: some pressure captured after a vision
    # measurement is delivered before it
    order = [(kind, t) for step in delayed for kind, t, _ in step]
    assert any(a[0] == "p" and b[0] == "v" and a[1] > b[1]
               for a, b in zip(order, order[1:], strict=False))
    ref = ScaleEkf(matched_params(0.5))
    fly(ref, flight, in_order)
    ekf = ScaleEkf(matched_params(0.5))
    fly(ekf, flight, delayed)
    assert_states_close(ekf.state(), ref.state())
    assert ekf.counts() == ref.counts()
    assert ref.state().converged


def test_ignoring_the_delay_gives_a_different_result():
    """Control for the test above: restamping delayed measurements at arrival changes it."""
    flight = make_flight(0.5, 11, duration_s=4.0, meas_end_s=3.8)
    ref = ScaleEkf(matched_params(0.5))
    fly(ref, flight)
    late = [[(kind, -(-(t + (60_000 if kind == "v" else 20_000)) // DT_US) * DT_US, z)
             for kind, t, z in step]
            for step in schedule(flight, vision_delays_us=60_000, pressure_delays_us=20_000)]
    ekf = ScaleEkf(matched_params(0.5))
    fly(ekf, flight, late)
    assert abs(ekf.state().scale - ref.state().scale) > 1e-4


@settings(max_examples=12, deadline=None)
@given(data=st.data())
def test_random_delays_and_jitter_give_the_in_order_result(data):
    flight = make_flight(3.0, data.draw(st.integers(0, 1000)), duration_s=3.0, meas_end_s=2.5)
    vd = data.draw(st.lists(st.integers(0, 300_000), min_size=len(flight.vision),
                            max_size=len(flight.vision)))
    pd = data.draw(st.lists(st.integers(0, 300_000), min_size=len(flight.pressure),
                            max_size=len(flight.pressure)))
    ref = ScaleEkf(matched_params(3.0))
    fly(ref, flight)
    ekf = ScaleEkf(matched_params(3.0))
    fly(ekf, flight, schedule(flight, vd, pd))
    assert_states_close(ekf.state(), ref.state())
    assert ekf.counts() == ref.counts()


def test_refuses_too_old_future_and_non_finite_measurements():
    ekf = ScaleEkf(ScaleEkfParams(history_s=1.0))
    assert ekf.update_pressure(0, 1.0).reason == "refused: no IMU input yet"
    flight = make_flight(1.0, 3, duration_s=2.0)
    fly(ekf, flight)
    now = flight.imu[-1][0]
    before, counts = ekf.state(), ekf.counts()
    cases = [(ekf.update_vision, now - 1_500_000, 1.0, "older than the history"),
             (ekf.update_pressure, now - 1_000_001, 2.7, "older than the history"),
             (ekf.update_vision, now + 1, 1.0, "in the future"),
             (ekf.update_pressure, now, math.nan, "not finite"),
             (ekf.update_vision, now, math.inf, "not finite")]
    for update, t, z, why in cases:
        res = update(t, z)
        assert not res.accepted and why in res.reason, (t, res)
    assert ekf.state() == before
    after = ekf.counts()
    assert after.vision_refused == counts.vision_refused + 3
    assert after.pressure_refused == counts.pressure_refused + 2
    assert ekf.update_pressure(now - 999_000, 2.7).accepted    # inside the history


def test_initialise_in_the_past_replays_the_pressure_it_missed():
    flight = make_flight(1.0, 5, duration_s=1.0)
    ekf = ScaleEkf(matched_params(1.0))
    fly(ekf, flight, initialise=False)
    c = ekf.counts()
    assert c.pressure_refused == len(flight.pressure) and c.pressure_accepted == 0
    assert math.isnan(ekf.state().height_m)
    _, hv, hp, hp0 = flight.init
    assert ekf.initialise(400_000, hv, hp, hp0).accepted
    c = ekf.counts()
    after = sum(1 for t, _ in flight.pressure if t > 400_000)
    assert (c.pressure_accepted, c.pressure_refused) == (after, len(flight.pressure) - after)
    assert c.vision_accepted == sum(1 for t, _ in flight.vision if t > 400_000)
    assert ekf.state().height_m == pytest.approx(1.0, abs=0.2)


@pytest.mark.parametrize("args, why", [
    ((0, 1.0, 1.8, 1.7), "below init_min_climb_m"),
    ((0, -1.0, 2.7, 1.7), "opposite signs"),
    ((0, 1.0, 0.7, 1.7), "opposite signs"),
    ((0, math.nan, 2.7, 1.7), "not finite"),
    ((20_001, 1.0, 2.7, 1.7), "in the future"),
])
def test_initialise_refusals(args, why):
    ekf = ScaleEkf()
    ekf.predict(10_000, 0.0)
    ekf.predict(20_000, 0.0)
    res = ekf.initialise(*args)
    assert not res.accepted and why in res.reason
    assert not ekf.state().initialised and math.isnan(ekf.state().height_m)


def test_predict_rejects_time_going_backwards_and_non_finite_input():
    ekf = ScaleEkf()
    ekf.predict(10_000, 0.0)
    for t, a in [(10_000, 0.0), (5_000, 0.0), (20_000, math.nan)]:
        with pytest.raises(ValueError):
            ekf.predict(t, a)
    ekf = ScaleEkf()                              # initialise before any IMU sample
    assert ekf.initialise(50_000, 1.0, 2.7, 1.7).accepted
    assert ekf.update_vision(50_000, 1.0).reason == "refused: no IMU input yet"
    assert not ekf.initialise(40_000, 1.0, 2.7, 1.7).accepted
    with pytest.raises(ValueError):
        ekf.predict(40_000, 0.0)
    ekf.predict(50_000, 0.0)                      # the same instant: IMU first, then init
    ekf.predict(60_000, 1.0)
    s = ekf.state()
    assert s.initialised and s.time_usec == 60_000
    assert s.climb_mps == pytest.approx(0.01) and s.height_m == pytest.approx(1.00005)


# -- observability --------------------------------------------------------------------------

_TIGHT = dict(vision_noise_m=0.0005, pressure_noise_m=0.001)


@pytest.mark.parametrize("prior", ["honest", "tight"])
@pytest.mark.parametrize("seed", [0, 1])
def test_hover_only_never_reports_converged(prior, seed):
    kw = _TIGHT if prior == "tight" else {}
    flight = make_flight(2.0, seed, duration_s=60.0, motion_start_s=1e6, **kw)
    if prior == "tight":
        params = matched_params(2.0, vision_noise_map=0.0005 * 2.0, pressure_noise_m=0.001,
                                init_scale_rel_std_min=0.0)
    else:
        params = matched_params(2.0)
    ekf = ScaleEkf(params)
    rel_std = []

    def check(k, t, s):
        assert not s.converged, t
        rel_std.append(math.sqrt(s.scale_var) / s.scale)

    fly(ekf, flight, on_sample=check)
    if prior == "tight":
        # the prior alone is below the threshold: only the travel rule holds it back
        assert max(rel_std) < params.converge_rel_std
    assert ekf.state().travel_m < params.converge_travel_m


def test_tight_prior_converges_once_it_moves():
    """Control for the hover test: the same filter reports convergence after motion."""
    flight = make_flight(2.0, 0, duration_s=4.0, **_TIGHT)
    ekf = ScaleEkf(matched_params(2.0, vision_noise_map=0.001, pressure_noise_m=0.001,
                                  init_scale_rel_std_min=0.0))
    fly(ekf, flight)
    assert ekf.state().converged


# -- resets ---------------------------------------------------------------------------------

def test_reset_scale_uninitialises_lambda_and_keeps_height_and_bias():
    flight = make_flight(0.5, 4, duration_s=6.0)
    ekf = ScaleEkf(matched_params(0.5))
    fly(ekf, flight)
    before = ekf.state()
    assert before.converged and before.initialised
    ekf.reset_scale()
    after = ekf.state()
    assert not after.initialised and not after.converged
    assert math.isnan(after.scale) and math.isnan(after.scale_var)
    assert after.travel_m == 0.0
    for name in ("height_m", "climb_mps", "bias_m", "bias_var", "height_var", "time_usec"):
        assert getattr(after, name) == pytest.approx(getattr(before, name), rel=1e-12), name
    # vision needs a new initialisation; pressure and IMU keep the height going
    t = flight.imu[-1][0]
    ekf.predict(t + DT_US, 0.0)
    res = ekf.update_vision(t + DT_US, 0.5)
    assert not res.accepted and "scale not initialised" in res.reason
    t += DT_US
    h = flight.height_m[-1]
    v = (flight.height_m[-1] - flight.height_m[-2]) / (DT_US * 1e-6)
    for k in range(1, 51):                      # 0.5 s coasting at the true climb rate
        ekf.predict(t + k * DT_US, 0.0)
        if k % 2 == 0:
            h_true = h + v * k * DT_US * 1e-6
            assert ekf.update_pressure(t + k * DT_US, h_true + flight.bias_m).accepted
    assert ekf.state().height_m == pytest.approx(h + v * 0.5, abs=0.05)
    assert ekf.state().bias_m == pytest.approx(flight.bias_m, abs=0.05)
    # a new map: origin at the current height, second view 1 m higher
    assert ekf.initialise(t + 50 * DT_US, 2.0, 3.0 + flight.bias_m, 2.0 + flight.bias_m).accepted
    s = ekf.state()
    assert s.initialised and not s.converged and s.travel_m == 0.0
    assert s.scale == pytest.approx(2.0)


def test_reset_forgets_everything():
    ekf = ScaleEkf(matched_params(1.0))
    fly(ekf, make_flight(1.0, 2, duration_s=1.0))
    ekf.reset()
    s = ekf.state()
    assert (s.time_usec, s.initialised, s.converged) == (-1, False, False)
    assert math.isnan(s.height_m) and math.isnan(s.bias_m)
    assert all(v == 0 for v in vars(ekf.counts()).values())
    ekf.predict(0, 0.0)                          # time may start again
    assert ekf.state().time_usec == 0


def test_pressure_step_with_a_converged_scale_resets_the_bias_and_keeps_the_scale():
    scale = 3.0
    flight = make_flight(scale, 8, duration_s=6.0)
    ekf = ScaleEkf(matched_params(scale))
    fly(ekf, flight)
    s0 = ekf.state()
    assert s0.converged
    t = flight.imu[-1][0]
    h = flight.height_m[-1]
    results = []
    for k in range(1, 2 * ekf.params.rejects_before_reset + 10):
        tk = t + k * DT_US
        ekf.predict(tk, 0.0)
        results.append(ekf.update_pressure(tk, h + flight.bias_m + 3.0))   # weather: +3 m
    assert sum(1 for r in results if r.reason.startswith("rejected")) == (
        ekf.params.rejects_before_reset)
    assert ekf.counts().pressure_reinits == 1
    s1 = ekf.state()
    assert s1.bias_m == pytest.approx(flight.bias_m + 3.0, abs=0.1)
    assert s1.scale == pytest.approx(s0.scale, rel=1e-3)
    assert s1.converged


@pytest.mark.parametrize("step_m", [-2.0, 2.0, 5.0])
def test_pressure_step_in_hover_before_convergence_goes_into_the_bias(step_m):
    """GIVEN a scale initialised but not yet converged (no travel after the init pair),
    hovering WHEN the pressure sensor steps THEN the run of rejections re-initialises the
    bias, not the scale: hovering, no scale error can make the innovation jump."""
    scale = 0.66
    flight = make_flight(scale, 4, duration_s=1.0)
    ekf = ScaleEkf(matched_params(scale))
    t, hv, hp, hp0 = flight.init
    fly(ekf, flight, initialise=(t, hv, hp, hp0))
    t = flight.imu[-1][0]
    h = flight.height_m[-1]
    hv_end = h * scale
    for k in range(1, 60):  # hover a little first: accepted readings before the step
        tk = t + k * DT_US
        ekf.predict(tk, 0.0)
        ekf.update_pressure(tk, h + flight.bias_m)
        ekf.update_vision(tk, hv_end)
    s0 = ekf.state()
    assert not s0.converged
    t = tk
    for k in range(1, 2 * ekf.params.rejects_before_reset + 10):
        tk = t + k * DT_US
        ekf.predict(tk, 0.0)
        ekf.update_pressure(tk, h + flight.bias_m + step_m)
        ekf.update_vision(tk, hv_end)
    assert ekf.counts().pressure_reinits == 1
    s1 = ekf.state()
    assert s1.bias_m - s0.bias_m == pytest.approx(step_m, abs=0.1)
    assert s1.scale == pytest.approx(s0.scale, rel=1e-3)


@pytest.mark.parametrize("calls, initialised", [
    (("reset", "init"), True),         # re-initialisation right after a VSLAM reset
    (("init", "reset"), False),        # a reset after an initialisation undoes it
    (("reset", "init", "reset"), False),
])
def test_resets_and_initialisations_at_one_instant_apply_in_call_order(calls, initialised):
    ekf = ScaleEkf(matched_params(1.0))
    fly(ekf, make_flight(1.0, 6, duration_s=1.0))
    t = ekf.state().time_usec
    for c in calls:
        if c == "reset":
            ekf.reset_scale()
        else:
            assert ekf.initialise(t, 1.0, 2.7, 1.7).accepted
    assert ekf.state().initialised is initialised
    # a delayed measurement from before the instant replays through both, order kept
    assert ekf.update_pressure(t - 30_000, 2.7).accepted
    assert ekf.state().initialised is initialised


def test_hover_noise_does_not_drift_the_scale():
    # GIVEN a filter initialised on the true scale, then 30 s of hover: MPU-6000-like
    # accelerometer noise at 100 Hz, 10 cm pressure noise at 50 Hz, 1 mm map height at 10 Hz,
    # over 12 seeds (the scale's wander in a hover is a distribution, not one number)
    lam, h, b = 0.64, 1.5, 488.0
    errors, stds, biases = [], [], []
    for seed in range(12):
        rng = np.random.default_rng(seed)
        ekf = ScaleEkf(ScaleEkfParams(accel_noise_mps2_per_sqrthz=0.01, vision_noise_map=0.003))
        ekf.predict(0, 0.0)
        assert ekf.initialise(0, lam * h, b + h, b).accepted
        for k in range(1, 3001):
            t = k * 10_000
            ekf.predict(t, float(rng.normal(0, 0.039)))
            if k % 2 == 0:
                ekf.update_pressure(t, b + h + float(rng.normal(0, 0.1)))
            if k % 10 == 0:
                ekf.update_vision(t, lam * h + float(rng.normal(0, 0.001)))
        st = ekf.state()
        errors.append(st.scale / lam - 1.0)
        stds.append(math.sqrt(st.scale_var) / st.scale)
        biases.append(st.bias_m - b)
    e = np.abs(np.array(errors))
    # THEN the unobservable scale stays near where the motion left it: the noise does not
    # drag it along the hover's unobservable direction (the [p_z, v_z, ln lambda, b] form
    # drifted 4-28 %), every error is inside the filter's own sigma, and the bias is still
    # estimated
    assert float(np.sqrt(np.mean(e ** 2))) < 0.02
    assert float(e.max()) < 0.035
    assert all(err < sd for err, sd in zip(e, stds, strict=True))
    assert max(abs(x) for x in biases) < 0.05


# -- per-measurement vision noise ------------------------------------------------------------

def test_a_vision_height_with_its_own_std_weighs_by_it():
    """GIVEN one filter state WHEN the same vision height arrives with a small, no and a
    large std THEN the correction of the height grows as the std shrinks, and a NaN std is
    the parameter's vision_noise_map (the same as passing that std)."""
    flight = make_flight(1.0, 5, duration_s=1.0)
    out = {}
    for label, std in (("small", 0.0005), ("none", math.nan), ("param", 0.005),
                       ("large", 0.05)):
        ekf = ScaleEkf(matched_params(1.0))
        fly(ekf, flight, sched=[[] for _ in flight.imu])  # no measurements but the init
        t = flight.imu[-1][0]
        s0 = ekf.state()
        m0 = s0.height_m * s0.scale                        # the predicted h_v [map units]
        assert ekf.update_vision(t, m0 + 0.01, std_map=std).accepted
        s1 = ekf.state()
        out[label] = s1.height_m * s1.scale - m0
    assert out["small"] > out["none"] > out["large"] > 0.0
    assert out["none"] == pytest.approx(out["param"], rel=1e-12)
    assert out["small"] == pytest.approx(0.01, abs=0.002)  # nearly all of the 1 cm step


def test_a_delayed_vision_height_keeps_its_std_through_the_replay():
    """A measurement inserted in the past is re-applied with its own std when later inputs
    are replayed: the result equals feeding everything in time order."""
    flight = make_flight(2.0, 7, duration_s=4.0)
    stds = [0.001 * (1 + (i % 3)) for i in range(len(flight.vision))]
    in_order = ScaleEkf(matched_params(2.0))
    late = ScaleEkf(matched_params(2.0))
    vis = dict(zip((t for t, _ in flight.vision), zip(flight.vision, stds, strict=True),
                   strict=True))
    held: list[tuple[int, float, float]] = []
    for k, (t, a) in enumerate(flight.imu):
        for ekf in (in_order, late):
            ekf.predict(t, a)
            if k == 0:
                assert ekf.initialise(*flight.init).accepted
        for tp, hp in flight.pressure:
            if tp == t:
                in_order.update_pressure(tp, hp)
                late.update_pressure(tp, hp)
        if t in vis:
            (tv, hv), sd = vis[t]
            in_order.update_vision(tv, hv, std_map=sd)
            held.append((tv, hv, sd))
        if len(held) == 3:  # delivered 3 frames late, newest first
            for tv, hv, sd in reversed(held):
                late.update_vision(tv, hv, std_map=sd)
            held.clear()
    for tv, hv, sd in reversed(held):
        late.update_vision(tv, hv, std_map=sd)
    assert_states_close(in_order.state(), late.state(), rel=1e-7)


# -- the accelerometer's scale error (sixth state) ---------------------------------------------

@pytest.mark.parametrize("accel_scale_error", [-0.03, 0.03])
def test_the_scale_error_state_keeps_an_accelerometer_gain_error_out_of_the_scale(
        accel_scale_error):
    # A sensor that reads 3 % too much (or too little) of every acceleration (the MPU-6000's
    # sensitivity tolerance): a filter that trusts the accelerometer's gain learns lambda
    # 3 % off from the climbs; with eps the pressure's metric climbs tell the two apart.
    seeds = range(6)
    errors: dict[float, list[float]] = {0.0: [], 0.03: []}
    eps_est = []
    for seed in seeds:
        flight = make_flight(1.5, seed, duration_s=20.0, amp_m=0.3,
                             accel_scale_error=accel_scale_error)
        for std in errors:
            ekf = ScaleEkf(matched_params(1.5, accel_scale_std=std))
            fly(ekf, flight)
            s = ekf.state()
            errors[std].append(s.scale / 1.5 - 1.0)
            if std > 0.0:
                eps_est.append(s.accel_scale_error)
                assert s.accel_scale_error_var < std ** 2  # learnt, not just the prior
    rms = {std: math.sqrt(float(np.mean(np.square(e)))) for std, e in errors.items()}
    assert rms[0.0] > 0.02                   # the 5-state filter: the gain error in lambda
    assert rms[0.03] < 0.02 and rms[0.03] < 0.5 * rms[0.0]
    assert float(np.mean(eps_est)) == pytest.approx(accel_scale_error, abs=0.015)


def test_without_a_scale_error_prior_the_sixth_state_stays_zero():
    flight = make_flight(1.5, 3, duration_s=5.0, accel_scale_error=0.03)
    ekf = ScaleEkf(matched_params(1.5, accel_scale_std=0.0))
    fly(ekf, flight)
    s = ekf.state()
    assert s.accel_scale_error == 0.0 and s.accel_scale_error_var == 0.0
    cov = np.array(ekf.internal_covariance())
    assert np.all(cov[5, :] == 0.0) and np.all(cov[:, 5] == 0.0)
