"""The metrics that ``sitl experiments`` and ``sitl faults`` take from gcs_cli/metrics.py
instead of computing their own (issue 13), on signals whose figures are known by
construction.

GIVEN synthetic scale histories, tracking-lost flags and position tracks
WHEN the shared metrics are computed
THEN they are the figures the construction fixes (stated in each test), and the
experiments' scale track is those metrics.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs_cli.metrics import (
    largest_step_m,
    scale_convergence,
    scale_rms_error_pct,
    time_in_s,
    window_mask,
)
from sitl.experiments import scale_track


def _history() -> tuple[np.ndarray, np.ndarray]:
    """Frames at 10 Hz from 9 s; no estimate before the map at 10 s, 4 % off until 11.5 s,
    then 1 % off (true scale 0.65)."""
    t = np.round(np.arange(9.0, 22.0, 0.1), 6)
    lam = np.where(t < 11.5 - 1e-9, 0.65 * 1.04, 0.65 * 1.01)
    lam[t < 10.0 - 1e-9] = np.nan
    return t, lam


def test_convergence_band_is_a_parameter_the_default_the_reports_2pct():
    t, lam = _history()
    assert scale_convergence(t, lam, 0.65, 10.0, 20.0)[0] == pytest.approx(1.5, abs=1e-9)
    # 4 % is inside a 5 % band from the map on
    assert scale_convergence(t, lam, 0.65, 10.0, 20.0, band=0.05)[0] == 0.0
    # 1 % is outside a 0.5 % band to the end: never
    assert math.isnan(scale_convergence(t, lam, 0.65, 10.0, 20.0, band=0.005)[0])


def test_scale_rms_error_is_over_the_finite_estimates_in_the_mask():
    t, lam = _history()
    m = window_mask(t, 10.0, 20.0)  # 15 frames 4 % off, 85 frames 1 % off
    expected = 100.0 * math.sqrt((15 * 0.04**2 + 85 * 0.01**2) / 100)
    assert scale_rms_error_pct(lam, 0.65, m) == pytest.approx(expected, rel=1e-9)
    assert math.isnan(scale_rms_error_pct(lam, 0.65, t < 10.0 - 1e-9))  # no estimate


def test_time_in_is_frames_times_the_median_period():
    t = np.arange(0.0, 10.0, 0.1)
    lost = (t >= 2.0 - 1e-9) & (t < 5.0 - 1e-9)  # 30 frames
    assert time_in_s(t, lost, t >= 0.0) == pytest.approx(3.0, abs=1e-9)
    assert time_in_s(t, lost, t >= 4.0 - 1e-9) == pytest.approx(1.0, abs=1e-9)
    assert math.isnan(time_in_s(t[:1], lost[:1], t[:1] >= 0.0))  # no period


def test_largest_step_is_the_biggest_jump_between_consecutive_positions():
    p = np.zeros((5, 3))
    p[3:] = [0.3, 0.4, 0.0]  # a 0.5 m jump between samples 2 and 3
    assert largest_step_m(p) == pytest.approx(0.5)
    assert math.isnan(largest_step_m(p[:1]))


def test_experiments_scale_track_is_the_shared_metrics():
    t, lam = _history()
    rec = {"time_usec": t * 1e6, "vs_state": np.where(t >= 10.0 - 1e-9, 2.0, 1.0),
           "scale": lam}
    got = scale_track(rec, 0.65, 20.0)
    m = window_mask(t, 10.0, 20.0)
    assert got["rms_error_pct"] == scale_rms_error_pct(lam, 0.65, m)
    assert got["within_band_after_s"] == scale_convergence(t, lam, 0.65, 10.0, 20.0,
                                                           band=0.05)[0]
    assert math.isnan(scale_track(rec, math.nan, 20.0)["rms_error_pct"])
