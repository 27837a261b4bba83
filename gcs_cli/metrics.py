"""The flight metrics, defined once: hover RMS, disturbance responses, the visual scale's
error and the VSLAM frame's registration (pure functions on numpy arrays, no I/O).

Both consumers compute their figures here: ``sitl/report.py`` (a SITL run's
``report.json``, from the sim's 200 Hz ``truth.npz``, the companion's per-frame record
``companion.npz`` and the tlog's commands) and :mod:`gcs_cli.log_analysis` (``gcs log
analyze``, from a tlog alone: truth from HIL_STATE_QUATERNION). They differ only in where
the samples come from, never in how a figure is computed.

Frames, units, clocks: positions local NED [m]; heights up [m] above the ground; times [s]
on the vehicle's boot clock, which in SITL is the sim clock. ``axis`` 0, 1, 2 is x (north),
y (east), z (down).

Definitions
-----------
Hover RMS (:func:`hover_rms_m`): the root mean square, per axis and over x and y together,
of the position minus the position command held since its last sample (zero-order hold),
over the hover window (:func:`window_mask`): the hover phase without the response spans
of the disturbances (each from its onset to ``RECOVERY_S`` after its force ended).

Disturbance response (:func:`disturbance_response`): from the onset ``t0`` to ``t_end`` on
the pushed axis, relative to the mean error over the second before ``t0``: the peak
deviation, the settling time (the last sample outside ``max(SETTLE_BAND_M, 10 % of the
peak)``; NaN when the window ends outside), the overshoot (the far-side excursion within
``OVERSHOOT_WINDOW_S`` of the first crossing back) and the largest deviation per axis.
The report knows the onsets from the scenario; the log analysis detects them.

Frame registration (:func:`frame_registration_m`): a camera flight flies in the VSLAM's
frame, anchored where the map was made (the autopilot's estimate then), not at the sim's
origin. Its registration is the mean over the hover of the truth minus the vision position
sent (VISION_POSITION_ESTIMATE at its exposure time; the truth sample at or after that
time, :func:`at_or_after`). The hover RMS of a camera flight is the truth expressed in the
vision frame (truth minus the registration) against the commands.

Scale (:func:`true_scale`, :func:`last_in`, :func:`scale_error_pct`): the true scale
lambda [map units / m] is the median over the hover of the map height above the ground
over the true height above the ground (samples above ``MIN_TRUE_HEIGHT_M``); the estimate
is the scale EKF's last value in the hover; the error is ``100 |estimate / true - 1|`` [%].
The map height is the tracker's ``h_v`` (the EKF's measurement, paper eq. 5) in the
companion's record. A tlog does not carry ``h_v``: it carries the EKF's state as
NAMED_VALUE_FLOAT, EKF_SCALE (lambda) and EKF_HGT (``p_z`` [m]), whose product
``lambda p_z`` is the EKF's map height, the filtered ``h_v`` (eq. 5: ``h_v = lambda p_z``).
The log analysis uses that product. The choice keeps the report's figures what they were
(and what the README quotes); on the seed-1 indoor camera hover the two map heights differ
by at most 1.2e-3 map units and the scale errors by about 0.01 percentage points.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

__all__ = [
    "AXES", "RECOVERY_S", "SETTLE_BAND_M", "OVERSHOOT_WINDOW_S", "PRE_ONSET_S",
    "MIN_TRUE_HEIGHT_M", "SCALE_BAND", "Response", "rms", "window_mask", "hover_rms_m",
    "disturbance_response", "at_or_after", "frame_registration_m", "true_scale", "last_in",
    "scale_error_pct", "scale_convergence", "band_convergence", "bias_convergence",
    "BIAS_BAND_M", "BIAS_TRUTH_HALF_WINDOW_S", "pressure_bias_track_m",
    "pressure_bias_true_m", "scale_rms_error_pct",
    "time_in_s", "largest_step_m", "camera_height_up_m",
]

AXES = ("x", "y", "z")
RECOVERY_S = 6.0  # after a disturbance's force ends, this long is response, not hover [s]
SETTLE_BAND_M = 0.05  # settled: within max(5 cm, 10 % of the peak), above the hover jitter
OVERSHOOT_WINDOW_S = 1.5  # overshoot: the far-side excursion this long after the crossing
PRE_ONSET_S = 1.0  # the error's baseline: its mean over this long before the onset [s]
MIN_TRUE_HEIGHT_M = 0.2  # the true scale uses samples this far above the ground [m]
SCALE_BAND = 0.02  # the scale has converged once its relative error stays below this
#: the pressure bias has converged once its error stays below this [m]: one reading's noise
#: (the MS5611's 1.2 Pa RMS at its highest resolution, about 0.10 m of altitude), which
#: every height pair the EKF has averaged must beat
BIAS_BAND_M = 0.10
#: half the window [s] over which the pressure bias's truth at a time is averaged
#: (:func:`pressure_bias_track_m`): +-2 s of the companion's record hold about 40 frames'
#: pressure readings at 10 Hz (their mean 1.6 cm from the truth) while the sensor drifts
#: about 2 cm (the MS5611 figure's 0.15 Pa/sqrt(s))
BIAS_TRUTH_HALF_WINDOW_S = 2.0


def rms(a: np.ndarray) -> float:
    """Root mean square of the finite values of ``a`` (any unit); NaN if none."""
    a = a[np.isfinite(a)]
    return float(np.sqrt(np.mean(a * a))) if a.size else float("nan")


def window_mask(t_s: np.ndarray, start_s: float, end_s: float,
                excluded_s: Iterable[tuple[float, float]] = ()) -> np.ndarray:
    """Samples at times ``t_s`` [s] (N,) with ``start_s <= t < end_s`` and outside every
    ``[a_s, b_s)`` of ``excluded_s`` (the disturbance responses): (N,) bool."""
    m = (t_s >= start_s) & (t_s < end_s)
    for a, b in excluded_s:
        m &= ~((t_s >= a) & (t_s < b))
    return m


def hover_rms_m(err_m: np.ndarray, mask: np.ndarray) -> dict[str, float]:
    """Hover RMS [m] of the position error ``err_m`` (N, 3) (position minus command, NED)
    over ``mask`` (N,): keys ``x``, ``y``, ``z`` and ``xy`` (x and y samples together)."""
    e = err_m[mask]
    out = {a: rms(e[:, i]) for i, a in enumerate(AXES)}
    out["xy"] = rms(np.concatenate([e[:, 0], e[:, 1]]))
    return out


@dataclass(frozen=True)
class Response:
    """The response to one disturbance (see the module docstring).

    peak_deviation_m: largest |error - baseline| on the pushed axis [m].
    sign: +1 if that peak is positive (along the axis), else -1.
    settle_time_s: from the onset to the last sample outside the band [s]; NaN: the window
        ended outside it.
    overshoot_m: the far-side excursion after the first crossing back [m] (>= 0).
    overshoot_ratio: overshoot over peak (0 when the peak is 0).
    max_deviation_m: per axis ``x``, ``y``, ``z``, largest |error - its baseline| [m].
    """

    peak_deviation_m: float
    sign: int
    settle_time_s: float
    overshoot_m: float
    overshoot_ratio: float
    max_deviation_m: dict[str, float]


def disturbance_response(t_s: np.ndarray, err_m: np.ndarray, t0_s: float, t_end_s: float,
                         axis: int) -> Response | None:
    """The response in ``[t0_s, t_end_s)`` to a disturbance on ``axis`` (0, 1, 2 = x, y, z)
    that began at ``t0_s``; ``t_s`` [s] (N,), ``err_m`` position minus command [m] (N, 3).
    None when the window holds no sample."""
    pre = (t_s >= t0_s - PRE_ONSET_S) & (t_s < t0_s)
    win = (t_s >= t0_s) & (t_s < t_end_s)
    e = err_m[:, axis]
    base = float(np.nanmean(e[pre])) if pre.any() else 0.0
    tw, ew = t_s[win], e[win] - base
    if ew.size == 0:
        return None
    k = int(np.nanargmax(np.abs(ew)))
    peak = float(ew[k])
    sign = 1.0 if peak >= 0 else -1.0
    band = max(SETTLE_BAND_M, 0.1 * abs(peak))
    outside = np.nonzero(np.abs(ew) > band)[0]
    settle = float(tw[outside[-1]] - t0_s) if outside.size else 0.0
    if outside.size and outside[-1] == ew.size - 1:
        settle = float("nan")  # never settled inside the window
    # Overshoot: how far the return goes past the setpoint, in the excursion that follows
    # the first crossing (later wobble is hover jitter, not overshoot).
    crossed = np.nonzero(sign * ew[k:] <= 0.0)[0]
    overshoot = 0.0
    if crossed.size:
        j = k + int(crossed[0])
        after = (tw >= tw[j]) & (tw < tw[j] + OVERSHOOT_WINDOW_S)
        overshoot = max(0.0, float(np.nanmax(-sign * ew[after])))
    dev = {a: float(np.nanmax(np.abs(err_m[win, i] - np.nanmean(err_m[pre, i]))))
           if pre.any() else float("nan") for i, a in enumerate(AXES)}
    return Response(peak_deviation_m=abs(peak), sign=int(sign), settle_time_s=settle,
                    overshoot_m=overshoot,
                    overshoot_ratio=overshoot / abs(peak) if peak else 0.0,
                    max_deviation_m=dev)


def at_or_after(t_src_s: np.ndarray, values: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """``values`` (M, ...) sampled at sorted times ``t_src_s`` [s] (M,), taken at times
    ``t_s`` (N,): the first sample at or after each time (the last one past the end)."""
    idx = np.clip(np.searchsorted(t_src_s, t_s), 0, len(t_src_s) - 1)
    return values[idx]


def frame_registration_m(pos_true_ned_m: np.ndarray, pos_vision_ned_m: np.ndarray,
                         mask: np.ndarray) -> np.ndarray:
    """The vision frame's registration in the truth's (3,) [m, NED]: the mean over ``mask``
    (N,) (the vision positions sent in the hover) of the truth (N, 3) minus the vision
    position (N, 3) at the same instants; zeros when ``mask`` selects nothing. The truth
    in the vision frame is ``truth - registration``."""
    if not mask.any():
        return np.zeros(3)
    return np.asarray((pos_true_ned_m[mask] - pos_vision_ned_m[mask]).mean(axis=0))


def camera_height_up_m(pos_ned_m: np.ndarray, q_wxyz: np.ndarray | None,
                       lever_arm_frd_m: tuple[float, float, float]) -> np.ndarray:
    """The camera's true height [m, up] (N,) from the body's truth: position ``pos_ned_m``
    (N, 3) [m, NED], attitude ``q_wxyz`` (N, 4) (body FRD to NED; None: level) and the
    camera's true position on the body ``lever_arm_frd_m`` [m, FRD] (the realism profile's
    drawn mounting, as the simulator draws it): ``-(p_d + (R r)_d)``."""
    r = np.asarray(lever_arm_frd_m, dtype=float)
    if q_wxyz is None or not np.any(r):
        return -pos_ned_m[:, 2] - r[2]
    w, x, y, z = (q_wxyz[:, i] for i in range(4))
    n2 = w * w + x * x + y * y + z * z
    # third row of R (body -> NED) times r, for a unit quaternion
    down = (2.0 * (x * z - w * y) * r[0] + 2.0 * (y * z + w * x) * r[1]
            + (w * w - x * x - y * y + z * z) * r[2]) / n2
    return -(pos_ned_m[:, 2] + down)


def true_scale(map_height: np.ndarray, true_height_m: np.ndarray, mask: np.ndarray) -> float:
    """The true visual scale [map units / m]: the median over ``mask`` (N,) of the map
    height above the ground [map units] (N,) over the true height above the ground [m]
    (N,), on the finite samples above ``MIN_TRUE_HEIGHT_M``; NaN if none."""
    ok = mask & np.isfinite(map_height) & (true_height_m > MIN_TRUE_HEIGHT_M)
    return float(np.median(map_height[ok] / true_height_m[ok])) if ok.any() else float("nan")


#: the least height range [m] over which :func:`map_height_fit` fits a slope
MIN_FIT_RANGE_M = 0.3


def map_height_fit(map_height: np.ndarray, true_height_m: np.ndarray,
                   mask: np.ndarray) -> tuple[float, float]:
    """The map height against the true height over ``mask`` (N,), least squares:
    ``map_height = slope (true_height - offset)``; returns (slope [map units / m], offset
    [m]). The slope is the scale the vertical motion shows (what the scale EKF can
    observe), the offset where the map's ground plane sits against the true ground (0 for a
    map that is a similarity of the world; :func:`true_scale`, the height ratio, is the
    slope only then). NaN for both when the finite samples above ``MIN_TRUE_HEIGHT_M``
    span less than ``MIN_FIT_RANGE_M`` of height."""
    ok = mask & np.isfinite(map_height) & (true_height_m > MIN_TRUE_HEIGHT_M)
    h, m = true_height_m[ok], map_height[ok]
    if h.size < 2 or float(np.ptp(h)) < MIN_FIT_RANGE_M:
        return float("nan"), float("nan")
    slope, intercept = np.polyfit(h, m, 1)
    return float(slope), float(-intercept / slope) if slope != 0 else float("nan")


def last_in(values: np.ndarray, mask: np.ndarray) -> float:
    """The last value of ``values`` (N,) where ``mask`` (N,) holds; NaN if nowhere."""
    return float(values[mask][-1]) if mask.any() else float("nan")


def scale_error_pct(estimate: float, true: float) -> float:
    """The scale error [%]: ``100 |estimate / true - 1|`` (NaN when either is)."""
    return 100.0 * abs(estimate / true - 1.0)


def band_convergence(t_s: np.ndarray, error: np.ndarray, t_map_s: float, end_s: float,
                     band: float) -> tuple[float, float]:
    """How fast an error ``error`` (N,) at times ``t_s`` [s] (N,) came inside ``band`` (the
    error's unit) for good, counted from the map's initialisation ``t_map_s`` [s] to
    ``end_s`` [s] (the landing command).

    Returns ``converged_after_s``: from ``t_map_s`` to the first sample after which the
    error stays under ``band`` until ``end_s`` (0 if it always did, NaN if it never settled
    or there is no map; a NaN error, a sample without an estimate, counts as outside), and
    the error at the first finite one 2 s after ``t_map_s`` (NaN without one).
    """
    fin = np.isfinite(error)
    have_map = bool(np.isfinite(t_map_s))
    flying = (t_s >= t_map_s) & (t_s < end_s) if have_map else np.zeros(len(t_s), bool)
    bad = np.flatnonzero(~(error < band) & flying)
    at2 = np.flatnonzero((t_s >= t_map_s + 2.0) & fin) if have_map else np.zeros(0, np.int64)
    if not flying.any():
        conv = float("nan")
    elif len(bad) == 0:
        conv = 0.0
    elif bad[-1] + 1 < len(t_s) and flying[bad[-1] + 1]:
        conv = float(t_s[bad[-1] + 1] - t_map_s)
    else:
        conv = float("nan")
    return conv, float(error[at2[0]]) if len(at2) else float("nan")


def scale_convergence(t_s: np.ndarray, scale: np.ndarray, lam_true: float, t_map_s: float,
                      end_s: float, band: float = SCALE_BAND) -> tuple[float, float]:
    """How fast the scale estimate ``scale`` (N,) at times ``t_s`` [s] (N,) reached the
    true scale ``lam_true`` (:func:`band_convergence` on the relative error, from the map
    ``t_map_s`` [s] to ``end_s`` [s]): ``converged_after_s`` with the relative ``band``
    (default ``SCALE_BAND``, the report's 2 %; ``sitl experiments``' Fig. 7 also reports
    5 %) and ``error_pct_2s_after_init`` [%]."""
    conv, rel_2s = band_convergence(t_s, np.abs(scale / lam_true - 1.0), t_map_s, end_s, band)
    return conv, 100.0 * rel_2s


def pressure_bias_track_m(t_s: np.ndarray, baro_alt_m: np.ndarray, true_height_m: np.ndarray,
                          half_window_s: float = BIAS_TRUTH_HALF_WINDOW_S) -> np.ndarray:
    """The pressure sensor's true bias at each time ``t_s`` [s] (N,, increasing): the mean
    of the pressure altitude [m] (N,) minus the true height [m] (N,) over the finite samples
    within ``half_window_s`` [s] either side (NaN where none). The bias drifts (the sensor's
    random walk), so the EKF's estimate at a time is compared with the bias then, not with
    a mean over the whole hover; the window averages the white noise down."""
    e = baro_alt_m - true_height_m
    fin = np.isfinite(e)
    csum = np.concatenate(([0.0], np.cumsum(np.where(fin, e, 0.0))))
    cnt = np.concatenate(([0], np.cumsum(fin)))
    lo = np.searchsorted(t_s, t_s - half_window_s, side="left")
    hi = np.searchsorted(t_s, t_s + half_window_s, side="right")
    n = cnt[hi] - cnt[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, (csum[hi] - csum[lo]) / np.maximum(n, 1), np.nan)


def bias_convergence(t_s: np.ndarray, bias_m: np.ndarray, b_true_m: np.ndarray | float,
                     t_map_s: float, end_s: float, band_m: float = BIAS_BAND_M
                     ) -> tuple[float, float]:
    """How fast the pressure-bias estimate ``bias_m`` (N,) [m] at times ``t_s`` [s] (N,)
    reached the true bias ``b_true_m`` [m] (N,, :func:`pressure_bias_track_m`, or one
    value): ``converged_after_s`` [s from the map ``t_map_s``, to ``end_s``] with ``band_m``
    (default ``BIAS_BAND_M``) and the error [m] 2 s after the map
    (:func:`band_convergence`)."""
    return band_convergence(t_s, np.abs(bias_m - b_true_m), t_map_s, end_s, band_m)


def pressure_bias_true_m(baro_alt_m: np.ndarray, true_height_m: np.ndarray,
                         mask: np.ndarray) -> float:
    """The pressure sensor's true bias [m]: the mean over ``mask`` (N,) of the pressure
    altitude [m] (N,) minus the true height above the ground [m] (N,), on the finite
    pressure samples (white noise averages out); NaN if none."""
    ok = mask & np.isfinite(baro_alt_m)
    return float(np.mean(baro_alt_m[ok] - true_height_m[ok])) if ok.any() else float("nan")


def scale_rms_error_pct(scale: np.ndarray, lam_true: float, mask: np.ndarray) -> float:
    """The scale's RMS relative error [%]: ``100 rms(scale / lam_true - 1)`` over ``mask``
    (N,) on the finite estimates of ``scale`` (N,) [map units / m] against the true scale
    ``lam_true`` [map units / m]; NaN if none. ``sitl experiments`` takes it from the map's
    initialisation to the landing command (every frame the filter flew on, not only its
    end value)."""
    return 100.0 * rms(scale[mask] / lam_true - 1.0)


def time_in_s(t_s: np.ndarray, state: np.ndarray, mask: np.ndarray) -> float:
    """How long a per-frame condition held [s]: the frames at times ``t_s`` [s] (N,) where
    both ``state`` (N,) bool (e.g. tracking lost) and ``mask`` (N,) hold, times the
    record's median frame period; NaN with fewer than two frames (no period). The
    report's, the experiments' and the faults' "tracking lost" figures."""
    period = float(np.median(np.diff(t_s))) if len(t_s) > 1 else float("nan")
    return float(np.sum(mask & state) * period)


def largest_step_m(pos_m: np.ndarray) -> float:
    """The largest distance [m] between consecutive positions of ``pos_m`` (N, 3) [m] (a
    jump of an estimate, e.g. when vision returns after a reset); NaN with fewer than two."""
    if len(pos_m) < 2:
        return float("nan")
    return float(np.max(np.linalg.norm(np.diff(pos_m, axis=0), axis=1)))
