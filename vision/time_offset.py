"""The vision's time-stamp offset against the IMU: vision rotation rate against the gyro.

Pure (numpy). One estimator for three users: the log analysis (:mod:`gcs_cli.vision_delay`
picks its inputs from a tlog or a ULog); the autopilot, which runs it online over a sliding
window (:class:`OnlineDelayEstimator`, ``OBS_EV_DLY_EST``) and takes the vision stamps back
by what it finds, as it takes them back by the fixed ``OBS_EV_DELAY``; and the companion
(``--time-offset-est``), which runs it on its own tracker's attitude against HIGHRES_IMU's
gyro and fuses each frame into its scale EKF at the frame's stamp minus what it finds.

Method (rotation rate, cross-correlation). Between two vision samples stamped ``t_k`` and
``t_k+1`` [s] the vision's orientation turned by the angle ``|log(q_k^-1 q_k+1)|`` [rad];
if the stamps lag the true motion by ``d`` [s], the gyro turned by the same angle over
``[t_k - d, t_k+1 - d]``: ``|G(t_k+1 - d) - G(t_k - d)|`` with ``G`` the integral of the
body rates [rad]. The magnitudes of both rotation rates are compared (a magnitude does not
depend on the frame, so the camera's mounting and the vision's world frame do not
matter) for every lag on a :data:`LAG_STEP_S` grid within +-:data:`MAX_LAG_S`; the
estimate is the lag of the highest Pearson correlation, refined by a parabola through the
peak. The gyro's integral ``G`` follows what a sample is: the IMU messages of the logs
(HIGHRES_IMU of this autopilot and of PX4, PX4's ``sensor_combined``) carry the mean rate
over the interval since the previous sample, stamped at its end, so ``G`` adds each mean
times its interval (``gyro_means``, what :func:`from_tlog` and :func:`from_ulog` say); the
trapezoid that suits point samples would put the gyro half a sample period late (5 ms at
100 Hz: measured on the outdoor hover camera flights, -3.2 ms at an injected 0 ms, 45.6 ms
at 50 ms, seed 1). The 95 % confidence interval is the 2.5 / 97.5 percentiles of the estimate over
:data:`BOOTSTRAP_N` moving-block bootstrap resamples of the vision intervals (blocks of
:data:`BOOTSTRAP_BLOCK_S`, fixed seed). Pairs across a vision gap (over
:data:`GAP_FACTOR` median periods) or a reset are left out.

Sign: ``delay_s`` > 0 means the vision stamps are late (the image was taken ``delay_s``
before its stamp): PX4 takes ``EKF2_EV_DELAY`` = ``delay_s`` [ms] off each stamp.

Observability rules (:data:`RULES`): enough intervals, enough rotation (the gyro's rate
magnitude must vary by :data:`MIN_MOTION_RAD_S` RMS), a clear peak (correlation at least
:data:`MIN_CORRELATION`, not at the edge of the lag range) and a sharp one (confidence
interval at most :data:`MAX_CI_WIDTH_S` wide). When one fails the estimate is still
given, but ``observable`` is false and ``reason`` says which.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "MAX_LAG_S", "LAG_STEP_S", "MIN_MOTION_RAD_S", "MIN_CORRELATION", "MAX_CI_WIDTH_S",
    "MIN_INTERVALS", "RULES", "DelayEstimate", "estimate_delay", "quat_from_euler",
    "OnlineDelayParams", "OnlineDelayEstimator",
]

MAX_LAG_S = 0.3
LAG_STEP_S = 0.001
MIN_INTERVALS = 100
MIN_MOTION_RAD_S = 0.02  # the correlation and the interval rules judge the rest
MIN_CORRELATION = 0.5
MAX_CI_WIDTH_S = 0.02
BOOTSTRAP_N = 200
BOOTSTRAP_BLOCK_S = 2.0
BOOTSTRAP_HALF_WINDOW_S = 0.05  # the bootstrap looks for its peak this close to the main one
BOOTSTRAP_SEED = 15
GAP_FACTOR = 3.0
BASELINE_S = 0.2  # the vision's rotation is taken over pairs of samples this far apart

#: The rules the verdict follows, as (name, threshold, unit, what it means).
RULES = (
    ("intervals", MIN_INTERVALS, "", "vision intervals with the gyro around them"),
    ("motion", MIN_MOTION_RAD_S, "rad/s", "RMS variation of the gyro's rate magnitude"),
    ("correlation", MIN_CORRELATION, "", "Pearson correlation at the peak"),
    ("ci_width", MAX_CI_WIDTH_S, "s", "widest 95 % confidence interval accepted"),
)


@dataclass(frozen=True)
class DelayEstimate:
    """The vision time-stamp offset against the IMU (see the module docstring)."""

    method: str  # "rotation_rate"
    source: str  # the topics / messages used
    delay_s: float  # > 0: vision stamps late; NaN when nothing could be computed
    ci95_s: tuple[float, float]
    peak_correlation: float
    intervals: int
    window_s: float
    motion_rad_s: float
    observable: bool
    reason: str  # "" when observable
    lags_s: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    correlation: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))

    def advice(self, autopilot: str = "px4") -> str:
        """The parameter to set, in words (``autopilot``: "px4" or "shim")."""
        if not self.observable:
            return f"vision delay: cannot tell ({self.reason})"
        d_ms = self.delay_s * 1e3
        lo, hi = (x * 1e3 for x in self.ci95_s)
        head = (f"vision time stamps {'lag' if d_ms >= 0 else 'lead'} the IMU by "
                f"{abs(d_ms):.1f} ms (95 % CI {lo:.1f} .. {hi:.1f} ms)")
        if autopilot == "px4":
            return f"{head}: set EKF2_EV_DELAY to {max(d_ms, 0.0):.0f} ms"
        return (f"{head}: set OBS_EV_DELAY to {max(d_ms, 0.0):.0f} ms (or OBS_EV_DLY_EST = 1, "
                f"which finds it in flight); on PX4 set EKF2_EV_DELAY to "
                f"{max(d_ms, 0.0):.0f} ms")

    def as_dict(self, autopilot: str = "px4") -> dict[str, Any]:
        """JSON-ready form (NaN becomes None)."""
        def f(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        return {
            "method": self.method, "source": self.source,
            "delay_ms": f(self.delay_s * 1e3),
            "ci95_ms": [f(self.ci95_s[0] * 1e3), f(self.ci95_s[1] * 1e3)],
            "ci95_half_ms": f(0.5 * (self.ci95_s[1] - self.ci95_s[0]) * 1e3),
            "peak_correlation": f(self.peak_correlation), "intervals": self.intervals,
            "window_s": f(self.window_s), "motion_rad_s": f(self.motion_rad_s),
            "observable": self.observable, "reason": self.reason,
            "parameter": "EKF2_EV_DELAY",
            "parameter_value_ms": (f(max(self.delay_s, 0.0) * 1e3) if self.observable
                                   else None),
            "advice": self.advice(autopilot),
            "rules": [{"name": n, "threshold": t, "unit": u, "meaning": m}
                      for n, t, u, m in RULES],
        }


def no_estimate(source: str, reason: str, intervals: int = 0) -> DelayEstimate:
    nan = float("nan")
    return DelayEstimate("rotation_rate", source, nan, (nan, nan), nan, intervals, nan, nan,
                         False, reason)


def quat_from_euler(roll_rad: np.ndarray, pitch_rad: np.ndarray, yaw_rad: np.ndarray
                    ) -> np.ndarray:
    """(N, 4) quaternions w, x, y, z of ZYX (yaw, pitch, roll) Euler angles [rad]."""
    cr, sr = np.cos(roll_rad / 2), np.sin(roll_rad / 2)
    cp, sp = np.cos(pitch_rad / 2), np.sin(pitch_rad / 2)
    cy, sy = np.cos(yaw_rad / 2), np.sin(yaw_rad / 2)
    return np.stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy], axis=1)


def _pair_angles(q: np.ndarray, s: int = 1) -> np.ndarray:
    """Rotation angle [rad] between unit quaternions ``s`` apart (N, 4) -> (N-s,)."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    dot = np.abs(np.sum(q[s:] * q[:-s], axis=1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def _corr_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pearson correlation of ``a`` (M,) with each row of ``b`` (L, M)."""
    a0 = a - a.mean()
    b0 = b - b.mean(axis=1, keepdims=True)
    den = np.sqrt(np.sum(a0 * a0) * np.sum(b0 * b0, axis=1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, b0 @ a0 / den, np.nan)


def _peak(lags: np.ndarray, c: np.ndarray) -> tuple[float, int]:
    """Lag of the correlation maximum, refined by a parabola; its grid index."""
    k = int(np.nanargmax(c))
    if 0 < k < len(c) - 1 and np.isfinite(c[k - 1:k + 2]).all():
        y0, y1, y2 = c[k - 1], c[k], c[k + 1]
        den = y0 - 2 * y1 + y2
        off = 0.5 * (y0 - y2) / den if den < 0 else 0.0
        return float(lags[k] + np.clip(off, -1, 1) * (lags[1] - lags[0])), k
    return float(lags[k]), k


def estimate_delay(t_gyro_s: np.ndarray, gyro_rad_s: np.ndarray, t_vision_s: np.ndarray,
                   q_vision: np.ndarray, reset_counter: np.ndarray | None = None,
                   source: str = "", max_lag_s: float = MAX_LAG_S,
                   baseline_s: float = BASELINE_S, gyro_means: bool = False,
                   bootstrap_n: int = BOOTSTRAP_N, min_intervals: int = MIN_INTERVALS
                   ) -> DelayEstimate:
    """Offset [s] of the vision stamps ``t_vision_s`` (M,) with orientations ``q_vision``
    (M, 4: w, x, y, z) against the gyro ``gyro_rad_s`` (N, 3) [rad/s] stamped
    ``t_gyro_s`` (N,) [s], both on one clock (see the module docstring). ``gyro_means``:
    each gyro sample is the mean rate since the previous one (stamped at the interval's
    end), not the rate at its stamp. ``bootstrap_n``: resamples for the confidence
    interval; ``min_intervals``: fewer vision intervals than this tell nothing."""
    tg = np.asarray(t_gyro_s, float)
    g = np.asarray(gyro_rad_s, float)
    tv = np.asarray(t_vision_s, float)
    q = np.asarray(q_vision, float)
    ok_g = np.isfinite(g).all(axis=1) & np.isfinite(tg)
    tg, g = tg[ok_g], g[ok_g]
    order = np.argsort(tg, kind="stable")
    tg, g = tg[order], g[order]
    ok_v = np.isfinite(q).all(axis=1) & np.isfinite(tv) & (np.linalg.norm(q, axis=1) > 0)
    rc = (np.zeros(tv.size) if reset_counter is None
          else np.asarray(reset_counter, float))[ok_v]
    tv, q = tv[ok_v], q[ok_v]
    order = np.argsort(tv, kind="stable")
    tv, q, rc = tv[order], q[order], rc[order]
    if tg.size < 10 or tv.size < 3:
        return no_estimate(source, "too few IMU or vision samples")
    if tv[-1] < tg[0] or tv[0] > tg[-1]:
        return no_estimate(source, "the vision and IMU stamps do not overlap (not on one clock)")
    dt1 = np.diff(tv)
    period = float(np.median(dt1[dt1 > 0])) if (dt1 > 0).any() else 0.0
    # Pairs (i, i + s) about baseline_s apart, with no gap or reset between them.
    s = max(1, int(round(baseline_s / period))) if period > 0 else 1
    if tv.size <= s:
        return no_estimate(source, "too few vision samples")
    bad = (dt1 <= 0) | (dt1 > GAP_FACTOR * period) | (rc[1:] != rc[:-1])
    nbad = np.r_[0, np.cumsum(bad)]
    dt = tv[s:] - tv[:-s]
    ang = _pair_angles(q, s)
    use = (nbad[s:] - nbad[:-s]) == 0
    use &= (tv[:-s] - max_lag_s >= tg[0]) & (tv[s:] + max_lag_s <= tg[-1])
    a, b, r_v = tv[:-s][use], tv[s:][use], (ang / np.where(dt > 0, dt, np.inf))[use]
    n = int(r_v.size)
    if n < min_intervals:
        return no_estimate(source, f"{n} vision intervals inside the IMU's span, at least "
                                   f"{min_intervals} needed", n)
    # The gyro's integral G at the interval ends, for every lag: (L, n).
    big_g = np.zeros_like(g)
    step = g[1:] if gyro_means else 0.5 * (g[1:] + g[:-1])
    big_g[1:] = np.cumsum(step * np.diff(tg)[:, None], axis=0)
    lags = np.arange(-max_lag_s, max_lag_s + LAG_STEP_S / 2, LAG_STEP_S)

    def gyro_rates(ls: np.ndarray) -> np.ndarray:
        """The gyro's mean rotation rate [rad/s] over each interval at lags ``ls``: (L, n)."""
        ea, eb = a[None, :] - ls[:, None], b[None, :] - ls[:, None]
        rot = np.stack([np.interp(eb, tg, big_g[:, i]) - np.interp(ea, tg, big_g[:, i])
                        for i in range(3)], axis=-1)
        return np.asarray(np.linalg.norm(rot, axis=-1) / (b - a)[None, :])

    chunk = max(1, int(4_000_000 // (3 * n)))  # bounded memory on long logs
    corr = np.concatenate([_corr_rows(r_v, gyro_rates(lags[i:i + chunk]))
                           for i in range(0, len(lags), chunk)])
    if not np.isfinite(corr).any():
        return no_estimate(source, "no rotation at all in the vision or the gyro", n)
    delay, k = _peak(lags, corr)
    # Moving-block bootstrap of the intervals near the peak.
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    blk = np.floor((a - a[0]) / BOOTSTRAP_BLOCK_S).astype(np.int64)
    groups = [np.nonzero(blk == i)[0] for i in np.unique(blk)]
    w = int(round(BOOTSTRAP_HALF_WINDOW_S / LAG_STEP_S))
    lo_k, hi_k = max(0, k - w), min(len(lags), k + w + 1)
    sub_l = lags[lo_k:hi_k]
    sub_g = gyro_rates(sub_l)
    motion = float(np.std(sub_g[k - lo_k]))
    boots = []
    for _ in range(bootstrap_n):
        pick = rng.integers(0, len(groups), len(groups))
        idx = np.concatenate([groups[i] for i in pick])
        cb = _corr_rows(r_v[idx], sub_g[:, idx])
        if np.isfinite(cb).any():
            boots.append(_peak(sub_l, cb)[0])
    ci = ((float(np.percentile(boots, 2.5)), float(np.percentile(boots, 97.5)))
          if boots else (float("nan"), float("nan")))
    peak_c = float(corr[k])
    reasons = []
    if motion < MIN_MOTION_RAD_S:
        reasons.append(f"the motion is too small to tell: the rotation rate varies by "
                       f"{motion:.3f} rad/s RMS, at least {MIN_MOTION_RAD_S} needed")
    if not peak_c >= MIN_CORRELATION:
        reasons.append(f"no clear match: correlation {peak_c:.2f} at the peak, at least "
                       f"{MIN_CORRELATION} needed")
    if k in (0, len(lags) - 1):
        reasons.append(f"the best lag is at the edge of the +-{max_lag_s * 1e3:.0f} ms searched")
    if not ci[1] - ci[0] <= MAX_CI_WIDTH_S:
        reasons.append(f"the estimate is not sharp: 95 % CI {(ci[1] - ci[0]) * 1e3:.1f} ms "
                       f"wide, at most {MAX_CI_WIDTH_S * 1e3:.0f} ms accepted")
    return DelayEstimate(
        method="rotation_rate", source=source, delay_s=delay, ci95_s=ci,
        peak_correlation=peak_c, intervals=n, window_s=float(b[-1] - a[0]),
        motion_rad_s=motion, observable=not reasons, reason="; ".join(reasons),
        lags_s=lags, correlation=corr)


# -- online, in the autopilot and the companion -------------------------------------------
@dataclass(frozen=True)
class OnlineDelayParams:
    """Online vision-delay estimation (the autopilot's ``OBS_EV_DLY_*``, the companion's
    ``--time-offset-est``).

    window_s: the sliding window the estimate is computed over [s];
    every_s: how often it is computed [s of the autopilot's clock];
    gyro_rate_hz: the gyro is kept as means over 1 / this [Hz] (the 1 kHz samples averaged);
    max_lag_s: the lags searched, +- this [s];
    bootstrap_n: bootstrap resamples behind the confidence interval (the sharpness rule);
    min_intervals: vision intervals needed (fewer than the log analysis's 100: in flight
    the estimate is wanted within seconds of the first motion; the confidence-interval
    rule still judges it).
    """

    window_s: float = 20.0
    every_s: float = 1.0
    gyro_rate_hz: float = 200.0
    max_lag_s: float = MAX_LAG_S
    bootstrap_n: int = 60
    min_intervals: int = 40


class OnlineDelayEstimator:
    """The vision stamps' offset found in flight, from the gyro and the vision's attitude.

    Feed it every gyro sample (:meth:`add_gyro`, body rates [rad/s] at the IMU's rate) and
    every vision attitude with its stamp (:meth:`add_vision`); :meth:`update` recomputes
    :func:`estimate_delay` over the last ``window_s`` every ``every_s`` and keeps the last
    estimate that passed the observability rules as :attr:`delay_s` (NaN until one has; an
    unobservable window, a still hover, keeps the one before). The magnitudes of the
    rotation rates are compared, so the camera's mounting and the vision's world frame do
    not matter. Pure: no I/O, time from the arguments (us on the autopilot's clock, which the
    companion's inputs are stamped on too).
    """

    def __init__(self, params: OnlineDelayParams | None = None) -> None:
        self.params = params or OnlineDelayParams()
        self._gyro: deque[tuple[float, float, float, float]] = deque()
        self._vision: deque[tuple[float, float, float, float, float, float]] = deque()
        self._acc = [0.0, 0.0, 0.0, 0.0]  # the gyro bucket being averaged: x, y, z, dt [s]
        self._bucket_s = 1.0 / self.params.gyro_rate_hz
        self._next_usec: int | None = None
        self.delay_s = math.nan
        self.last: DelayEstimate | None = None
        self.estimates = 0  # windows computed
        self.accepted = 0  # of them, observable

    def add_gyro(self, time_usec: int, dt_s: float, gyro_frd_rad_s: tuple[float, ...]) -> None:
        """One gyro sample [rad/s], the rate over the ``dt_s`` [s] ending at ``time_usec``."""
        a = self._acc
        a[0] += gyro_frd_rad_s[0] * dt_s
        a[1] += gyro_frd_rad_s[1] * dt_s
        a[2] += gyro_frd_rad_s[2] * dt_s
        a[3] += dt_s
        if a[3] >= self._bucket_s - 1e-9:
            d = a[3]
            self._gyro.append((time_usec * 1e-6, a[0] / d, a[1] / d, a[2] / d))
            a[0] = a[1] = a[2] = a[3] = 0.0

    def add_vision(self, time_usec: int, q_wxyz: tuple[float, ...], reset_counter: int) -> None:
        """One vision attitude (unit quaternion [w, x, y, z]; NaN: none) stamped
        ``time_usec`` [us] as sent."""
        if not all(math.isfinite(c) for c in q_wxyz):
            return
        w, x, y, z = (float(c) for c in q_wxyz[:4])
        self._vision.append((time_usec * 1e-6, w, x, y, z, float(reset_counter)))

    def update(self, time_usec: int) -> float:
        """Recompute when due; the delay [s] now applied (NaN: none found yet)."""
        if self._next_usec is None:
            self._next_usec = time_usec + int(self.params.every_s * 1e6)
            return self.delay_s
        if time_usec < self._next_usec:
            return self.delay_s
        self._next_usec = time_usec + int(self.params.every_s * 1e6)
        t_now = time_usec * 1e-6
        keep = t_now - self.params.window_s - self.params.max_lag_s
        while self._gyro and self._gyro[0][0] < keep:
            self._gyro.popleft()
        while self._vision and self._vision[0][0] < keep + self.params.max_lag_s:
            self._vision.popleft()
        if len(self._vision) < self.params.min_intervals or len(self._gyro) < 10:
            return self.delay_s
        g = np.array(self._gyro)
        v = np.array(self._vision)
        est = estimate_delay(g[:, 0], g[:, 1:4], v[:, 0], v[:, 1:5], v[:, 5],
                             source="gyro, vision attitude (online)",
                             max_lag_s=self.params.max_lag_s, gyro_means=True,
                             bootstrap_n=self.params.bootstrap_n,
                             min_intervals=self.params.min_intervals)
        self.last = est
        self.estimates += 1
        if est.observable:
            self.accepted += 1
            self.delay_s = float(est.delay_s)
        return self.delay_s
