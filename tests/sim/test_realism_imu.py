"""The IMU realism (issue 14): each effect of sim.realism.RealisticImu alone, on a
synthetic input, gives the figure its profile states; switched off it is gone; with the
realism off (or every effect off) the stream is today's bit for bit; a seed repeats.

GIVEN worlds/pelican_real.json with all but one effect switched off, the wrapped IMU's own
      noise and bias set to zero (so the output is the effect alone)
WHEN held or ramped rates, a specific force beyond full scale, constant rotor speeds, or a
     long Gauss-Markov run go through it
THEN the lever arm adds w x (w x r) and alpha x r; the output clips at full scale; the
     Gauss-Markov bias has the profile's variance (within 10 %) and correlation time
     (autocorrelation at tau e^-1 within 0.05); the vibration lines sit at k x the rotor
     speed with the profile's amplitude (1 %) before the filter and |H(f)| x that after it
     (H computed here with scipy's freqz of the same Butterworth at the internal rate),
     and a line above the output Nyquist frequency appears aliased; scale, cross-axis,
     misalignment and g-sensitivity lie within the datasheet's tolerances.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy import signal

from sim.airframe import ImuSpec, load_airframe
from sim.realism import Harmonic, RealisticImu, load_realism
from sim.scenario import load_scenario
from sim.sensors import Imu
from sim.simulation import Simulation

ALL = ("imu.gauss_markov_bias", "imu.scale_factor", "imu.cross_axis", "imu.misalignment",
       "imu.g_sensitivity", "imu.clipping", "imu.lever_arm", "imu.vibration",
       "imu.sensor_filter")
QUIET = ImuSpec(0.0, 0.0, 0.0, 0.0)
HOVER_F = (0.0, 0.0, -9.80665)


def only(*effects, **imu_changes):
    # the IMU on the ideal plant: the vehicle effects are tests/sim/test_vehicle_realism.py's
    p = load_realism("pelican_real").without("vehicle", *[e for e in ALL if e not in effects])
    return replace(p.imu, **imu_changes)


def make(cfg, seed=3, rotors=4):
    return RealisticImu(Imu(QUIET, np.random.default_rng(0)), cfg,
                        np.random.default_rng(seed), rotors)


def run(imu, n, f=HOVER_F, w=(0.0, 0.0, 0.0), omega=(0.0,) * 4):
    out = np.empty((n, 6))
    for k in range(n):
        a, g = imu.update(0.001, f, w, omega)
        out[k] = (*a, *g)
    return out


def test_every_effect_off_is_todays_stream_bit_for_bit():
    af = load_airframe("airframes/pelican.json")
    ideal = Imu(af.imu, np.random.default_rng(11))
    real = RealisticImu(Imu(af.imu, np.random.default_rng(11)), only(),
                        np.random.default_rng(5), 4)
    rng = np.random.default_rng(2)
    for _ in range(1500):
        f = tuple(rng.normal(0, 3, 3) + HOVER_F)
        w = tuple(rng.normal(0, 0.5, 3))
        assert real.update(0.001, f, w, (500.0,) * 4) == ideal.update(0.001, f, w)


def test_lever_arm_adds_the_centripetal_and_tangential_acceleration():
    r = (0.10, -0.05, 0.02)
    imu = make(only("imu.lever_arm", lever_arm_frd_m=r))
    w = np.array([0.0, 0.0, 2.0])
    out = run(imu, 5, w=tuple(w))
    expect = np.array(HOVER_F) + np.cross(w, np.cross(w, r))  # -|w|^2 r_perp
    assert out[-1, :3] == pytest.approx(expect, abs=1e-12)
    assert out[-1, :3] - HOVER_F == pytest.approx([-0.4, 0.2, 0.0], abs=1e-12)
    # a rate ramp of 10 rad/s^2 about x: alpha x r on top
    imu = make(only("imu.lever_arm", lever_arm_frd_m=r))
    a = np.array([10.0, 0.0, 0.0])
    for k in range(4):
        acc, _ = imu.update(0.001, HOVER_F, tuple(a * 0.001 * k), ())
    om = a * 0.003
    expect = np.array(HOVER_F) + np.cross(a, r) + np.cross(om, np.cross(om, r))
    assert np.array(acc) == pytest.approx(expect, abs=1e-9)


def test_the_output_clips_at_full_scale():
    cfg = only("imu.clipping")
    imu = make(cfg)
    out = run(imu, 3, f=(300.0, -200.0, -9.8), w=(50.0, -1.0, -40.0))[-1]
    assert out[:3] == pytest.approx([cfg.accel_full_scale_mps2, -cfg.accel_full_scale_mps2,
                                     -9.8])
    assert out[3:] == pytest.approx([cfg.gyro_full_scale_rad_s, -1.0,
                                     -cfg.gyro_full_scale_rad_s])
    assert cfg.accel_full_scale_mps2 == pytest.approx(16 * 9.80665)
    # off: the same input passes
    imu = make(replace(cfg, clipping_enabled=False))
    assert run(imu, 1, f=(300.0, 0, 0))[-1, 0] == 300.0


def test_gauss_markov_bias_has_the_profiles_variance_and_correlation_time():
    cfg = only("imu.gauss_markov_bias")
    g = cfg.gauss_markov
    assert g.accel_sigma_mps2 == pytest.approx(g.accel_random_walk_mps3_per_sqrthz
                                               * math.sqrt(g.accel_correlation_time_s / 2))
    # the profile's tau (300 s, 1000 s) needs hours of samples: the same process with the
    # same drive density and a 50 ms / 80 ms tau, 400 s at 1 kHz (thousands of tau)
    tau_a, tau_g = 0.05, 0.08
    short = replace(cfg, gauss_markov=replace(g, accel_correlation_time_s=tau_a,
                                              gyro_correlation_time_s=tau_g))
    imu = make(short)
    rows = []
    for _ in range(400):
        imu._refill_gm(0.001)
        rows.append(np.array(imu._gm_rows))
    b = np.concatenate(rows)
    sig = np.array([short.gauss_markov.accel_sigma_mps2] * 3
                   + [short.gauss_markov.gyro_sigma_rad_s] * 3)
    assert b.std(axis=0) == pytest.approx(sig, rel=0.10)
    for c, tau in ((0, tau_a), (4, tau_g)):
        lag = int(round(tau / 0.001))
        x = b[:, c] - b[:, c].mean()
        rho = float(np.dot(x[:-lag], x[lag:]) / np.dot(x, x))
        assert rho == pytest.approx(math.exp(-1), abs=0.05)
    # it reaches the output, and is gone when switched off
    out = run(make(cfg), 10)
    assert np.abs(out[-1] - (*HOVER_F, 0, 0, 0)).max() > 0
    assert np.array_equal(run(make(replace(cfg, gauss_markov=replace(g, enabled=False))), 10),
                          np.tile([*HOVER_F, 0, 0, 0], (10, 1)))


def line_amplitude(x, f_hz, fs=1000.0):
    """Single-sided amplitude of the line at f_hz (on an FFT bin) of x."""
    spec = np.fft.rfft(x) / len(x) * 2.0
    freqs = np.fft.rfftfreq(len(x), 1.0 / fs)
    k = int(np.argmin(np.abs(freqs - f_hz)))
    assert abs(freqs[k] - f_hz) < 1e-9
    return float(abs(spec[k]))


SHAFT_HZ = (80.0, 85.0, 90.0, 95.0)  # the four rotors, distinct so their lines separate
OMEGA = tuple(2 * math.pi * f for f in SHAFT_HZ)


def vib_run(cfg, seconds=2.0, settle=0.2):
    imu = make(cfg)
    out = run(imu, int((seconds + settle) * 1000), omega=OMEGA)
    return out[int(settle * 1000):]


def test_vibration_lines_at_blade_pass_with_the_profiles_amplitude_before_the_filter():
    cfg = only("imu.vibration")
    blade = next(h for h in cfg.harmonics if h.order == 2)
    out = vib_run(cfg)
    for axis in range(3):
        for f in SHAFT_HZ:
            assert line_amplitude(out[:, axis], 2 * f) == pytest.approx(
                blade.accel_amplitude_mps2[axis], rel=0.01)
    # the largest line of the spectrum is a blade-pass line, and the gyro sees none here
    spec = np.abs(np.fft.rfft(out[:, 2] - out[:, 2].mean()))
    peak_hz = np.fft.rfftfreq(len(out), 0.001)[int(np.argmax(spec))]
    assert peak_hz in [2 * f for f in SHAFT_HZ]
    assert np.ptp(out[:, 3:]) == 0.0
    assert np.array_equal(vib_run(replace(cfg, vibration_enabled=False)),
                          np.tile([*HOVER_F, 0, 0, 0], (2000, 1)))


def test_after_the_parts_low_pass_and_decimation_the_lines_are_filtered_and_aliased():
    base = only("imu.vibration", "imu.sensor_filter")
    # add a line above the 500 Hz output Nyquist frequency: 8 x 90 Hz = 720 Hz, which the
    # 1 kHz output register shows at 1000 - 720 = 280 Hz (rotor 3 only: distinct lines)
    amp8 = (0.8, 0.0, 0.0)
    cfg = replace(base, harmonics=base.harmonics + (Harmonic(8, amp8, (0.0, 0.0, 0.0)),))
    fs = cfg.internal_rate_hz
    b, a = signal.butter(cfg.filter_order, cfg.accel_bandwidth_hz, fs=fs)

    def gain(f):
        return float(abs(signal.freqz(b, a, worN=[f], fs=fs)[1][0]))

    out = vib_run(cfg)
    blade = next(h for h in cfg.harmonics if h.order == 2).accel_amplitude_mps2
    for f in SHAFT_HZ:
        assert line_amplitude(out[:, 1], 2 * f) == pytest.approx(blade[1] * gain(2 * f),
                                                                 rel=0.01)
    # the 720 Hz lines of all four rotors: 640, 680, 720, 760 Hz -> 360, 320, 280, 240 Hz
    for f in SHAFT_HZ:
        f8 = 8 * f
        assert line_amplitude(out[:, 0], 1000.0 - f8) == pytest.approx(
            amp8[0] * gain(f8), rel=0.02)
    # without the filter the aliased line keeps its full amplitude
    out = vib_run(replace(cfg, filter_enabled=False))
    assert line_amplitude(out[:, 0], 1000.0 - 8 * 90.0) == pytest.approx(0.8, rel=0.01)
    # and with 98 Hz at 180 Hz the blade-pass line is about a quarter of its mount level
    assert 0.2 < gain(180.0) < 0.35


def test_the_explicit_path_near_full_scale_agrees_with_the_one_matrix_path():
    # GIVEN the vibrating, filtered part (blade-pass lines of 1.5 m/s^2 per rotor) with a
    #       full scale of 16.3 m/s^2: the conservative bound (|f| + 4 x 1.5) reaches it
    #       when |f| is 10.5, while the four lines' sum stays short of their 6 m/s^2 bound
    base = only("imu.vibration", "imu.sensor_filter", "imu.clipping")
    free = make(replace(base, clipping_enabled=False))
    near = make(replace(base, accel_full_scale_mps2=16.3))
    paths = []
    step = near._imu_step

    def spy(*args):
        linear = step(*args)
        paths.append(linear)
        return linear

    near._imu_step = spy
    # WHEN the rotor speeds change (and one list comes short) while the specific force
    #      swings, so that the explicit path and the one-matrix path alternate
    rng = np.random.default_rng(4)
    outs = []
    for k in range(600):
        f = (0.0, 0.0, -10.5 if (k // 37) % 2 else -9.80665)
        omega = tuple(w * (1.0 + 0.3 * math.sin(k / 90.0)) for w in OMEGA)
        omega = omega[:3] if k % 101 == 0 else omega
        w = tuple(rng.normal(0.0, 0.2, 3))
        outs.append([np.r_[imu.update(0.001, f, w, omega)].ravel() for imu in (free, near)])
    a, b = np.array(outs).transpose(1, 0, 2)
    # THEN both paths ran, and they give the same samples to rounding
    assert 100 < sum(paths) < 500
    assert b == pytest.approx(a, abs=1e-9)


def test_the_filter_delays_a_step_as_a_second_order_low_pass_does():
    cfg = only("imu.sensor_filter")
    imu = make(cfg)
    run(imu, 5)
    out = run(imu, 20, f=(1.0, 0.0, -9.80665))
    # closed-form stepping equals scipy's lfilter at 8 kHz, decimated to the newest sample
    b, a = signal.butter(2, cfg.accel_bandwidth_hz, fs=cfg.internal_rate_hz)
    u = np.concatenate([np.zeros(5 * 8), np.ones(20 * 8)])
    y = signal.lfilter(b, a, u)[7::8][5:]
    assert out[:, 0] == pytest.approx(y, abs=1e-12)
    assert 0.3 < out[2, 0] < 0.9 and out[-1, 0] == pytest.approx(1.0, abs=1e-3)


def test_a_calibrated_accelerometer_keeps_only_the_temperature_drift_of_its_scale():
    # GIVEN the profile's calibration: +-0.02 %/C over 20 C
    cal = only("imu.scale_factor", "imu.accel_calibration")
    raw = only("imu.scale_factor", accel_calibration_enabled=False)
    assert cal.accel_calibrated_tolerance == pytest.approx(0.0002 * 20.0)
    worst = 0.0
    for seed in range(20):
        c, r = make(cal, seed), make(raw, seed)
        s_cal, s_raw = np.diag(c.accel_matrix) - 1, np.diag(r.accel_matrix) - 1
        # THEN each axis is within the residual, not the part's +-3 %
        assert np.all(np.abs(s_cal) <= cal.accel_calibrated_tolerance + 1e-15)
        worst = max(worst, float(np.abs(s_cal).max()), float(np.abs(s_raw).max()) / 100)
        # the same draw on the narrower interval: nothing else moved
        assert s_cal == pytest.approx(s_raw * (0.004 / 0.03), abs=1e-15)
        # the gyroscope's scale is not calibrated
        assert np.array_equal(c.gyro_matrix, r.gyro_matrix)
    assert worst > 0.002  # the residual is drawn, not zero
    # without the scale effect there is nothing to calibrate
    none = make(only("imu.accel_calibration"))
    assert np.array_equal(none.accel_matrix, np.eye(3))


def test_scale_cross_axis_misalignment_and_g_sensitivity_within_their_figures():
    cfg = only("imu.scale_factor", "imu.cross_axis")
    for seed in range(5):
        imu = make(cfg, seed)
        m = imu.accel_matrix
        assert np.all(np.abs(np.diag(m) - 1) <= cfg.accel_scale_tolerance)
        off = m[~np.eye(3, dtype=bool)]
        assert np.all(np.abs(off) <= cfg.accel_cross_axis_tolerance) and np.any(off != 0)
        assert np.all(np.abs(np.diag(imu.gyro_matrix) - 1) <= cfg.gyro_scale_tolerance)
        f = (1.0, -2.0, -9.0)
        assert run(imu, 1, f=f)[0, :3] == pytest.approx(m @ f, abs=1e-12)
    # misalignment (the profile's is 0, unsourced): a synthetic 0.02 rad is a rotation
    imu = make(only("imu.misalignment", misalignment_tolerance_rad=0.02))
    r = imu.misalignment
    assert r @ r.T == pytest.approx(np.eye(3), abs=1e-12)
    angle = math.acos((np.trace(r) - 1) / 2)
    assert 0 < angle <= 0.02 * math.sqrt(3)
    out = run(imu, 1, f=HOVER_F)[0, :3]
    assert np.linalg.norm(out) == pytest.approx(9.80665)
    # g-sensitivity: 0.1 deg/s per g on the gyro, on each axis
    cfg = only("imu.g_sensitivity")
    out = run(make(cfg), 1, f=(9.80665, -9.80665, -9.80665))[0, 3:]
    assert np.abs(out) == pytest.approx([math.radians(0.1)] * 3)


def flight_stream(seed, realism, steps=600):
    af = load_airframe("airframes/pelican.json")
    sc = load_scenario("scenarios/hover_indoor.json")
    sim = Simulation(af, sc, seed, realism=realism)
    cmd = [af.hover_command * 1.02] * 4
    rows = []
    try:
        for _ in range(steps):
            s = sim.sensors()
            rows.append((*s.accel_frd_mps2, *s.gyro_frd_rad_s, *s.mag_frd_gauss,
                         s.abs_pressure_hpa))
            sim.step(cmd, True)
    finally:
        sim.close()
    return np.array(rows)


def test_a_seed_repeats_bit_for_bit_and_realism_off_is_todays_sim():
    # the ideal plant and magnetometer under it (sim.mag_realism has its own tests)
    real = load_realism("pelican_real").without("vehicle", "mag")
    a = flight_stream(1, real)
    assert np.array_equal(a, flight_stream(1, real))
    assert not np.array_equal(a[:, :6], flight_stream(2, real)[:, :6])
    ideal = flight_stream(1, None)
    # mag and baro draw before the realism: unchanged by it
    assert np.array_equal(a[:, 6:], ideal[:, 6:])
    # today's IMU stream (sim.simulation before the realism: the first of the sim rng's draws)
    af = load_airframe("airframes/pelican.json")
    rng = np.random.default_rng(1)
    imu = Imu(af.imu, np.random.default_rng(rng.integers(2**63)))
    sc = load_scenario("scenarios/hover_indoor.json")
    sim = Simulation(af, sc, 1)
    try:
        for k in range(200):
            sf, rates = sim._imu
            assert sim.sensors().accel_frd_mps2 == imu.update(0.001, sf, rates)[0], k
            sim.step([af.hover_command * 1.02] * 4, True)
    finally:
        sim.close()
    # the rotors spin up in the stream: vibration reaches the accelerometer
    assert np.std(a[300:, 0]) > 3 * np.std(ideal[300:, 0])
