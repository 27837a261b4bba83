"""The flight metrics (gcs_cli/metrics.py) on signals whose figures are known by construction.

GIVEN synthetic errors, step responses, vision offsets and scale histories
WHEN the metrics are computed
THEN they are the figures the construction fixes (stated in each test).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs_cli.metrics import (
    BIAS_BAND_M,
    at_or_after,
    bias_convergence,
    disturbance_response,
    frame_registration_m,
    hover_rms_m,
    last_in,
    map_height_fit,
    pressure_bias_track_m,
    scale_convergence,
    scale_error_pct,
    true_scale,
    window_mask,
)


def test_hover_rms_of_whole_sine_periods_is_amplitude_over_sqrt2():
    t = np.arange(0.0, 20.0, 0.01)
    w = 2 * math.pi * 0.5 * t
    err = np.stack([0.04 * np.sin(w), 0.03 * np.cos(w), 0.01 * np.sin(2 * w)], axis=1)
    r = hover_rms_m(err, np.ones(len(t), bool))
    assert r["x"] == pytest.approx(0.04 / math.sqrt(2), abs=1e-9)
    assert r["y"] == pytest.approx(0.03 / math.sqrt(2), abs=1e-9)
    assert r["z"] == pytest.approx(0.01 / math.sqrt(2), abs=1e-9)
    assert r["xy"] == pytest.approx(math.sqrt((0.04 ** 2 + 0.03 ** 2) / 4), abs=1e-9)


def test_window_mask_is_half_open_and_leaves_the_response_spans_out():
    t = np.arange(0.0, 10.0, 1.0)
    m = window_mask(t, 2.0, 8.0, [(4.0, 6.0)])
    assert t[m].tolist() == [2.0, 3.0, 6.0, 7.0]


def test_hover_rms_ignores_samples_outside_the_mask_and_nan():
    err = np.array([[1.0, 1.0, 1.0], [0.1, 0.2, np.nan], [0.1, 0.2, 0.3]])
    r = hover_rms_m(err, np.array([False, True, True]))
    assert r["x"] == pytest.approx(0.1) and r["y"] == pytest.approx(0.2)
    assert r["z"] == pytest.approx(0.3)


def test_disturbance_response_of_a_damped_push():
    # Error on y: 0 before t0 = 5 s, then 0.3 sin(pi (t - 5)) for 1 s (peak 0.3 m at 5.5 s),
    # then an undershoot of -0.06 m (a half sine over 1 s), then 0; x, z stay 0.
    t = np.arange(0.0, 15.0, 0.005)
    e = np.zeros((len(t), 3))
    a = (t >= 5.0) & (t < 6.0)
    e[a, 1] = 0.3 * np.sin(math.pi * (t[a] - 5.0))
    b = (t >= 6.0) & (t < 7.0)
    e[b, 1] = -0.06 * np.sin(math.pi * (t[b] - 6.0))
    r = disturbance_response(t, e, 5.0, 13.0, axis=1)
    assert r is not None
    assert r.peak_deviation_m == pytest.approx(0.3, abs=1e-6) and r.sign == 1
    # band max(0.05, 0.03) = 0.05: the undershoot leaves it too; the last sample outside is
    # where 0.06 sin(pi (s - 1)) comes back under 0.05
    s_last = 2.0 - math.asin(0.05 / 0.06) / math.pi
    assert r.settle_time_s == pytest.approx(s_last, abs=0.006)
    assert r.overshoot_m == pytest.approx(0.06, abs=1e-6)
    assert r.overshoot_ratio == pytest.approx(0.2, abs=1e-5)
    assert r.max_deviation_m["y"] == pytest.approx(0.3, abs=1e-6)
    assert r.max_deviation_m["x"] == 0.0 and r.max_deviation_m["z"] == 0.0


def test_disturbance_response_that_never_settles_is_nan_and_empty_window_is_none():
    t = np.arange(0.0, 10.0, 0.01)
    e = np.zeros((len(t), 3))
    e[t >= 5.0, 0] = -0.2  # a held offset: still outside at the window's end
    r = disturbance_response(t, e, 5.0, 9.0, axis=0)
    assert r is not None and r.sign == -1 and math.isnan(r.settle_time_s)
    assert disturbance_response(t, e, 20.0, 25.0, axis=0) is None


def test_at_or_after_takes_the_first_sample_not_before():
    ts = np.array([0.0, 1.0, 2.0])
    v = np.array([10.0, 11.0, 12.0])
    assert at_or_after(ts, v, np.array([0.0, 0.5, 1.0, 1.2, 5.0])).tolist() == [
        10.0, 11.0, 11.0, 12.0, 12.0]


def test_frame_registration_recovers_a_constant_offset():
    rng = np.random.default_rng(4)
    truth = rng.normal(size=(200, 3))
    offset = np.array([0.01, -0.02, -0.05])
    vision = truth - offset + rng.normal(scale=1e-4, size=(200, 3))
    m = np.ones(200, bool)
    m[:50] = False
    vision[:50] += 5.0  # outside the mask: must not count
    assert frame_registration_m(truth, vision, m) == pytest.approx(offset, abs=5e-5)
    assert frame_registration_m(truth, vision, np.zeros(200, bool)).tolist() == [0, 0, 0]


def test_true_scale_is_the_median_ratio_above_the_ground_and_error_is_absolute():
    h = np.array([0.1, 1.0, 1.2, 1.4, 1.4, np.nan])
    hv = np.array([5.0, 0.65, 0.78, 0.91, np.nan, 1.0])  # 0.65 map units / m; ground 5
    mask = np.ones(6, bool)
    assert true_scale(hv, h, mask) == pytest.approx(0.65)
    assert math.isnan(true_scale(hv, h, np.zeros(6, bool)))
    assert scale_error_pct(0.6435, 0.65) == pytest.approx(1.0)
    assert scale_error_pct(0.6565, 0.65) == pytest.approx(1.0)
    assert last_in(np.array([1.0, 2.0, 3.0]), np.array([True, True, False])) == 2.0


def test_scale_convergence_from_the_map():
    # Map at 10 s; the estimate is 10 % off until 11.5 s, then 1 % off to the landing at 20.
    t = np.arange(9.0, 22.0, 0.1)
    lam = np.where(t < 11.5 - 1e-9, 0.715, 0.6565)
    lam[t < 10.0 - 1e-9] = np.nan
    conv, err2 = scale_convergence(t, lam, 0.65, 10.0, 20.0)
    assert conv == pytest.approx(1.5, abs=1e-9)
    assert err2 == pytest.approx(1.0, abs=1e-6)  # at 12 s
    conv, err2 = scale_convergence(t, lam, 0.65, math.nan, 20.0)
    assert math.isnan(conv) and math.isnan(err2)


@pytest.mark.parametrize(("late_err_m", "band_m", "conv_s"), [
    (0.03, BIAS_BAND_M, 1.5),   # 0.3 m off until 11.5 s, then 3 cm: in the 0.1 m band
    (0.03, 0.5, 0.0),           # always inside a 0.5 m band
    (0.15, BIAS_BAND_M, math.nan),  # 15 cm off to the end: never
])
def test_bias_convergence_from_the_map(late_err_m, band_m, conv_s):
    # Map at 10 s; the bias estimate is 0.3 m off until 11.5 s, then late_err_m off (below
    # the truth) to the landing at 20 s; NaN before the map.
    t = np.arange(9.0, 22.0, 0.1)
    b = np.where(t < 11.5 - 1e-9, 1.7 + 0.3, 1.7 - late_err_m)
    b[t < 10.0 - 1e-9] = np.nan
    conv, err2 = bias_convergence(t, b, 1.7, 10.0, 20.0, band_m)
    if math.isnan(conv_s):
        assert math.isnan(conv)
    else:
        assert conv == pytest.approx(conv_s, abs=1e-9)
    assert err2 == pytest.approx(late_err_m, abs=1e-9)  # at 12 s
    conv, err2 = bias_convergence(t, b, 1.7, math.nan, 20.0)
    assert math.isnan(conv) and math.isnan(err2)


@pytest.mark.parametrize("half_window_s", [0.5, 2.0])
def test_the_bias_track_follows_a_drifting_bias_and_skips_missing_readings(half_window_s):
    # GIVEN pressure readings at 10 Hz whose bias drifts 1 cm/s from 1.7 m, with a
    # deterministic zero-mean wiggle and every 7th reading missing, over a height that moves
    t = np.round(np.arange(0.0, 30.0, 0.1), 6)
    h = 2.0 + 0.3 * np.sin(0.5 * t)
    bias = 1.7 + 0.01 * t
    wiggle = 0.05 * np.where(np.arange(t.size) % 2 == 0, 1.0, -1.0)
    baro = h + bias + wiggle
    baro[::7] = np.nan
    # WHEN the truth is taken over the window
    track = pressure_bias_track_m(t, baro, h, half_window_s)
    # THEN away from the ends it is the drifting bias, to the wiggle's share left over and
    # the drift's curvature-free mean (a linear drift averages to its centre value)
    inner = (t > half_window_s + 0.1) & (t < t[-1] - half_window_s - 0.1)
    n = 2 * half_window_s / 0.1
    assert np.all(np.abs(track[inner] - bias[inner]) < 0.05 / n * 3 + 0.01 * 0.1)
    assert np.all(np.isfinite(track))
    # and a window with no finite reading gives NaN
    assert np.isnan(pressure_bias_track_m(t[:3], np.full(3, np.nan), h[:3], 0.05)).all()


def test_the_bias_band_is_one_ms5611_readings_noise():
    # 1.2 Pa (the airframe's MS5611 figure) at sea-level density: 1.2 / (1.225 * 9.80665)
    assert BIAS_BAND_M == pytest.approx(1.2 / (1.225 * 9.80665), abs=0.005)


@pytest.mark.parametrize("slope, offset_m", [(0.65, 0.0), (0.28, -0.2), (1.3, 0.15)])
def test_map_height_fit_recovers_slope_and_ground_offset(slope, offset_m):
    # GIVEN a map whose ground plane sits offset_m above the true ground, flown 1.4-2.5 m
    h = np.linspace(1.4, 2.5, 200)
    noise = 1e-3 * np.sin(np.arange(200))  # deterministic, zero-mean wiggle
    hv = slope * (h - offset_m) + noise
    s, off = map_height_fit(hv, h, np.ones(200, bool))
    assert s == pytest.approx(slope, rel=2e-3)
    assert off == pytest.approx(offset_m, abs=5e-3)
    # the height ratio is the slope only for a map without offset
    assert (true_scale(hv, h, np.ones(200, bool)) == pytest.approx(slope, rel=2e-3)) is (
        offset_m == 0.0)


def test_map_height_fit_needs_a_height_range():
    h = 1.4 + 0.1 * np.sin(np.arange(50))  # a hover: 0.2 m of height at most
    assert all(math.isnan(x) for x in map_height_fit(0.6 * h, h, np.ones(50, bool)))
    hv = 0.6 * np.linspace(1, 2, 50)
    hv[::2] = np.nan  # the NaN frames (not tracking) are left out, not fitted
    s, off = map_height_fit(hv, np.linspace(1, 2, 50), np.ones(50, bool))
    assert s == pytest.approx(0.6) and off == pytest.approx(0.0, abs=1e-9)
