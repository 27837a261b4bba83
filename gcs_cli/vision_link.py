"""The vision link of a flight log: arrival delay and jitter, rate and gaps, resets, and
when the motion made the monocular scale observable. Pure (numpy) core; the adapters
:func:`link_from_tlog` and :func:`link_from_ulog` pick the inputs.

Arrival delay (arrival minus capture, [ms]) and which clocks are compared:

- ULog: ``vehicle_visual_odometry.timestamp`` (when PX4 published the sample) minus its
  ``timestamp_sample`` (the capture time, which PX4's MAVLink receiver took onto its boot
  clock through TIMESYNC): both are PX4's boot clock, so they are comparable as logged.
- tlog: the arrival is the tlog's own per-record receive time [us] (the logger's clock:
  the ground station's wall clock, or, for this SITL's autopilot, a fixed base plus sim
  time); the capture is the message's stamp (VISION_POSITION_ESTIMATE ``usec``, ODOMETRY
  ``time_usec``), on the clock of whoever stamped it. The logger's clock is mapped onto the
  autopilot's boot clock by the smallest ``record time - time_boot_ms`` over the
  autopilot's own timed messages (:data:`BOOT_TIMED_TYPES`): the smallest offset is the
  fastest autopilot-to-logger transit, so what is left is the time from capture until the
  message reached the logger, less that fastest transit (the vision reaches the autopilot
  and is forwarded to the logger; on the vehicle's own log the transit is 0). The stamp is
  then taken as (1) on the autopilot's boot clock when ``median(arrival - stamp)`` lies in
  :data:`PLAUSIBLE_DELAY_S`; else (2) on the autopilot's Unix clock mapped to its boot
  clock by SYSTEM_TIME (``time_unix_usec - time_boot_ms``) when that puts it in range; else
  (3) a Unix stamp against a Unix logger clock directly (which assumes the two computers'
  clocks agree: said in ``clock``). Otherwise the delay is "not measurable" (``reason``
  says why) and only the jitter is given, about the smallest ``arrival - stamp``.

Jitter is the standard deviation of the arrival delay [ms] (and its 5-95 % spread).

Rate and gaps are taken on the capture stamps (the camera's own timeline; repeated stamps,
e.g. one message logged once per link, count once): the nominal period is the median
interval, a gap is an interval over :data:`GAP_FACTOR` nominal periods.

Resets: each change of ``reset_counter`` (VISION_POSITION_ESTIMATE, ODOMETRY,
``vehicle_visual_odometry``), at the capture time of the first sample with the new value.

Scale observability over sliding (consecutive) windows of :data:`SCALE_WINDOW_S`:

- with the companion's scale EKF telemetry (NAMED_VALUE_FLOAT ``EKF_SCALE`` and
  ``EKF_SVAR``, :mod:`wire.vio`): a window is "observable" when the scale's relative
  standard deviation ``sqrt(EKF_SVAR) / EKF_SCALE`` at its end is at least
  :data:`SCALE_MIN_STD_DROP` (a fraction) below its value at its start (the filter learnt
  the scale from the motion), "held" otherwise (in hover the scale is not observable and
  its uncertainty only grows), "uninitialised" while the scale is not finite;
- without it (a ULog, a tlog without the companion): from the vertical velocity
  (``vehicle_local_position.vz`` / LOCAL_POSITION_NED ``vz``) over the time in flight: a
  window is "observable" when the standard deviation of ``vz`` in it is at least
  :data:`SCALE_MIN_VZ_STD_M_S`, "held" otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "GAP_FACTOR", "PLAUSIBLE_DELAY_S", "SCALE_WINDOW_S", "SCALE_MIN_STD_DROP",
    "SCALE_MIN_VZ_STD_M_S", "BOOT_TIMED_TYPES", "TLOG_TYPES", "VisionLink",
    "vision_link", "scale_from_ekf", "scale_from_excitation", "link_from_tlog",
    "link_from_ulog",
]

GAP_FACTOR = 2.0  # a gap is an interval longer than this many nominal periods
PLAUSIBLE_DELAY_S = (-0.5, 10.0)  # an arrival delay outside this: not the same clock
SCALE_WINDOW_S = 2.0
SCALE_MIN_STD_DROP = 0.01  # the scale's relative std drops by 1 % in a window: observable
SCALE_MIN_VZ_STD_M_S = 0.05  # vertical velocity std in a window that makes it observable
MAX_LISTED = 50  # gaps and resets listed in the JSON (all are counted)

#: The autopilot's messages whose ``time_boot_ms`` maps the logger's clock.
BOOT_TIMED_TYPES = ("LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION",
                    "GLOBAL_POSITION_INT", "SCALED_PRESSURE", "POSITION_TARGET_LOCAL_NED",
                    "SYSTEM_TIME")
#: What :func:`link_from_tlog` reads.
TLOG_TYPES = (*BOOT_TIMED_TYPES, "VISION_POSITION_ESTIMATE", "ODOMETRY", "NAMED_VALUE_FLOAT")


@dataclass(frozen=True)
class VisionLink:
    """The vision link figures (see the module docstring); :meth:`as_dict` is the JSON."""

    source: str  # message / topic, "" when the log has no vision
    count: int = 0
    capture_s: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    delay_s: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))  # (N,)
    arrival: dict[str, Any] = field(default_factory=dict)
    rate: dict[str, Any] = field(default_factory=dict)
    resets: dict[str, Any] = field(default_factory=dict)
    scale: dict[str, Any] = field(default_factory=dict)

    @property
    def present(self) -> bool:
        return bool(self.source)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form (NaN becomes None; the per-sample arrays are left out)."""
        from gcs_cli.log_analysis import _clean

        return dict(_clean({"present": self.present, "source": self.source,
                            "count": self.count, "arrival": self.arrival,
                            "rate": self.rate, "resets": self.resets,
                            "scale": self.scale}))


def _stats_ms(d_s: np.ndarray) -> dict[str, float]:
    d = d_s[np.isfinite(d_s)] * 1e3
    if not d.size:
        return {}
    p5, p95 = np.percentile(d, [5, 95])
    return {"median": float(np.median(d)), "mean": float(d.mean()), "min": float(d.min()),
            "max": float(d.max()), "p5": float(p5), "p95": float(p95),
            "jitter_std": float(np.std(d)), "spread_5_95": float(p95 - p5)}


def vision_link(source: str, capture_s: np.ndarray, arrival_s: np.ndarray | None,
                reset_counter: np.ndarray | None, clock: str = "",
                not_measurable: str = "") -> VisionLink:
    """The figures of one vision stream: capture stamps [s] (N,), arrival times [s] (N,)
    on the same clock as the stamps (None: not logged), reset counters (N,).

    ``clock`` says which clocks were compared; ``not_measurable`` (non-empty) says why the
    absolute delay cannot be had: then only the jitter (about the smallest delay) is given.
    """
    c = np.asarray(capture_s, float)
    order = np.argsort(c, kind="stable")
    c = c[order]
    a = None if arrival_s is None else np.asarray(arrival_s, float)[order]
    rc = (np.zeros(c.size) if reset_counter is None
          else np.asarray(reset_counter, float)[order])
    keep = np.r_[True, np.diff(c) > 0] if c.size else np.zeros(0, bool)
    c, rc = c[keep], rc[keep]
    a = None if a is None else a[keep]
    n = int(c.size)
    arrival: dict[str, Any]
    delay = np.zeros(0)
    if a is None:
        arrival = {"measurable": False, "reason": not_measurable or "no arrival time logged",
                   "clock": clock}
    else:
        delay = a - c
        if not_measurable:
            rel = delay - (np.nanmin(delay) if n else 0.0)
            arrival = {"measurable": False, "reason": not_measurable, "clock": clock,
                       "jitter_ms": _stats_ms(rel)}
            delay = np.full(n, np.nan)
        else:
            arrival = {"measurable": True, "reason": "", "clock": clock,
                       "delay_ms": _stats_ms(delay)}
    rate: dict[str, Any] = {}
    if n >= 2:
        dt = np.diff(c)
        period = float(np.median(dt))
        thr = GAP_FACTOR * period
        gi = np.nonzero(dt > thr)[0]
        span = float(c[-1] - c[0])
        rate = {"rate_hz": (n - 1) / span if span > 0 else float("nan"),
                "nominal_period_s": period, "span_s": [float(c[0]), float(c[-1])],
                "longest_interval_s": float(dt.max()),
                "longest_interval_at_s": float(c[int(np.argmax(dt))]),
                "gaps": {"threshold_s": thr, "gap_factor": GAP_FACTOR,
                         "count": int(gi.size),
                         "total_s": float(dt[gi].sum()) if gi.size else 0.0,
                         "list": [{"t_s": float(c[i]), "length_s": float(dt[i])}
                                  for i in gi[:MAX_LISTED]]}}
    ch = np.nonzero(np.diff(rc) != 0)[0] + 1 if n >= 2 else np.zeros(0, int)
    resets = {"count": int(ch.size),
              "events": [{"t_s": float(c[i]), "from": int(rc[i - 1]), "to": int(rc[i])}
                         for i in ch[:MAX_LISTED]],
              "final_counter": int(rc[-1]) if n else None}
    return VisionLink(source, n, c, delay, arrival, rate, resets)


def _merge(wins: list[tuple[float, float, str]]) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for a, b, s in wins:
        if out and out[-1]["state"] == s and abs(out[-1]["end_s"] - a) < 1e-9:
            out[-1]["end_s"] = b
        else:
            out.append({"start_s": a, "end_s": b, "state": s})
    return out


def _summary(method: str, wins: list[tuple[float, float, str]], rule: dict[str, Any]
             ) -> dict[str, Any]:
    tot = {s: sum(b - a for a, b, x in wins if x == s)
           for s in ("observable", "held", "uninitialised")}
    judged = tot["observable"] + tot["held"]
    first = next((a for a, _, s in wins if s == "observable"), None)
    return {"method": method, "window_s": SCALE_WINDOW_S, **rule,
            "windows": len(wins), "observable_s": tot["observable"], "held_s": tot["held"],
            "uninitialised_s": tot["uninitialised"],
            "share_observable": tot["observable"] / judged if judged > 0 else float("nan"),
            "first_observable_s": first, "intervals": _merge(wins)[:MAX_LISTED]}


def _windows(a: float, b: float) -> list[tuple[float, float]]:
    n = int(math.floor((b - a) / SCALE_WINDOW_S + 1e-9))
    return [(a + k * SCALE_WINDOW_S, a + (k + 1) * SCALE_WINDOW_S) for k in range(n)]


def scale_from_ekf(t_s: np.ndarray, scale: np.ndarray, scale_var: np.ndarray
                   ) -> dict[str, Any]:
    """Scale observability from the EKF's scale and its variance, sampled at ``t_s`` [s]
    (see the module docstring)."""
    t = np.asarray(t_s, float)
    lam = np.asarray(scale, float)
    var = np.asarray(scale_var, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.sqrt(np.clip(var, 0.0, None)) / lam
    ok = np.isfinite(rel) & (lam > 0)
    wins: list[tuple[float, float, str]] = []
    if t.size >= 2:
        for a, b in _windows(float(t[0]), float(t[-1])):
            i0 = int(np.searchsorted(t, a, side="right")) - 1
            i1 = int(np.searchsorted(t, b, side="right")) - 1
            i0 = max(i0, 0)
            if not (ok[i0] and ok[i1]):
                wins.append((a, b, "uninitialised"))
            elif rel[i1] <= (1.0 - SCALE_MIN_STD_DROP) * rel[i0]:
                wins.append((a, b, "observable"))
            else:
                wins.append((a, b, "held"))
    return _summary("ekf_variance", wins, {
        "metric": "relative std of the scale, sqrt(EKF_SVAR) / EKF_SCALE",
        "threshold": SCALE_MIN_STD_DROP, "unit": "fraction dropped per window",
        "rule": f"observable when the scale's relative std drops by at least "
                f"{100 * SCALE_MIN_STD_DROP:g} % over a {SCALE_WINDOW_S:g} s window"})


def scale_from_excitation(t_s: np.ndarray, vz_m_s: np.ndarray,
                          spans_s: list[tuple[float, float]] | None = None,
                          source: str = "vz") -> dict[str, Any]:
    """Scale observability from the vertical velocity [m/s] at ``t_s`` [s] over
    ``spans_s`` (in flight; None: the whole series) (see the module docstring)."""
    t = np.asarray(t_s, float)
    v = np.asarray(vz_m_s, float)
    ok = np.isfinite(t) & np.isfinite(v)
    t, v = t[ok], v[ok]
    if spans_s is None:
        spans_s = [(float(t[0]), float(t[-1]))] if t.size >= 2 else []
    wins: list[tuple[float, float, str]] = []
    for a0, b0 in spans_s:
        lo = max(a0, float(t[0])) if t.size else a0
        hi = min(b0, float(t[-1])) if t.size else b0
        for a, b in _windows(lo, hi):
            m = (t >= a) & (t < b)
            if m.sum() < 3:
                continue
            wins.append((a, b, "observable" if float(np.std(v[m])) >= SCALE_MIN_VZ_STD_M_S
                         else "held"))
    return _summary("vertical_excitation", wins, {
        "metric": f"standard deviation of the vertical velocity ({source}) in a window",
        "threshold": SCALE_MIN_VZ_STD_M_S, "unit": "m/s",
        "rule": f"observable when the vertical velocity varies by at least "
                f"{SCALE_MIN_VZ_STD_M_S:g} m/s (std) over a {SCALE_WINDOW_S:g} s window"})


# -- inputs from the logs -----------------------------------------------------------------
#: stamps [us] at or beyond this are no time (the uint64 field's top half; year 294 000)
STAMP_LIMIT_US = 2**63


def _name(m: Any) -> str:
    return m.name.rstrip("\x00") if isinstance(m.name, str) else str(m.name)


def link_from_tlog(records: Any, sysid: int, compid: int,
                   vz: tuple[np.ndarray, np.ndarray] | None = None,
                   airborne_s: list[tuple[float, float]] | None = None) -> VisionLink:
    """The vision link of system ``sysid`` (autopilot component ``compid``) from tlog
    records; ``vz`` (t [s], vz [m/s]) on the boot clock and the ``airborne_s`` spans feed
    the excitation rule when the companion's EKF telemetry is not logged."""
    offs: list[int] = []
    unix_offs: list[int] = []
    vis: list[tuple[int, int, int]] = []
    odo: list[tuple[int, int, int]] = []
    named: dict[str, list[tuple[float, float]]] = {"EKF_SCALE": [], "EKF_SVAR": []}
    for r in records:
        m = r.msg
        if m.get_srcSystem() != sysid or not 0 <= r.time_usec < STAMP_LIMIT_US:
            continue
        t = m.get_type()
        if t == "VISION_POSITION_ESTIMATE":
            if 0 <= int(m.usec) < STAMP_LIMIT_US:  # a larger uint64 stamp is no time
                vis.append((r.time_usec, int(m.usec), int(m.reset_counter)))
        elif t == "ODOMETRY":
            if 0 <= int(m.time_usec) < STAMP_LIMIT_US:
                odo.append((r.time_usec, int(m.time_usec),
                            int(getattr(m, "reset_counter", 0))))
        elif t == "NAMED_VALUE_FLOAT":
            k = _name(m)
            if k in named:
                named[k].append((m.time_boot_ms * 1e-3, float(m.value)))
        elif m.get_srcComponent() == compid and t in BOOT_TIMED_TYPES:
            offs.append(r.time_usec - int(m.time_boot_ms) * 1000)
            if t == "SYSTEM_TIME" and m.time_unix_usec > 0:
                unix_offs.append(int(m.time_unix_usec) - int(m.time_boot_ms) * 1000)
    scale = _tlog_scale(named, vz, airborne_s)
    rows, source = (vis, "VISION_POSITION_ESTIMATE") if vis else (odo, "ODOMETRY")
    if not rows:
        return VisionLink("", scale=scale)
    a = np.array(rows, dtype=np.int64)
    rec_us, stamp_us, rc = a[:, 0], a[:, 1], a[:, 2].astype(float)
    capture = stamp_us * 1e-6
    if not offs:
        return vision_link(source, capture, rec_us * 1e-6, rc,
                           clock="logger clock against the stamps' own clock",
                           not_measurable="no autopilot message with time_boot_ms to map "
                                          "the logger's clock onto the autopilot's")
    off = min(offs)
    arr_boot_us = rec_us - off
    lo, hi = PLAUSIBLE_DELAY_S
    med = float(np.median(arr_boot_us - stamp_us)) * 1e-6
    if lo < med < hi:
        clock = ("arrival: tlog receive time on the autopilot's boot clock (smallest "
                 "record-time minus time_boot_ms offset); capture: the stamp, on the "
                 "autopilot's boot clock")
        link = vision_link(source, capture, arr_boot_us * 1e-6, rc, clock)
    elif unix_offs and lo < float(np.median(arr_boot_us - (stamp_us - int(
            np.median(unix_offs))))) * 1e-6 < hi:
        u = int(np.median(unix_offs))
        clock = ("arrival: tlog receive time on the autopilot's boot clock; capture: the "
                 "stamp on the autopilot's Unix clock, taken to its boot clock by "
                 "SYSTEM_TIME (time_unix_usec - time_boot_ms)")
        link = vision_link(source, (stamp_us - u) * 1e-6, arr_boot_us * 1e-6, rc, clock)
    elif stamp_us.min() > 10**15 and rec_us.min() > 10**15 and lo < float(
            np.median(rec_us - stamp_us)) * 1e-6 < hi:
        clock = ("arrival: tlog receive time (Unix); capture: the stamp (Unix), compared "
                 "directly: assumes the logger's and the stamping computer's clocks agree")
        link = vision_link(source, capture, rec_us * 1e-6, rc, clock)
    else:
        why = (f"the stamps are on no clock this log maps (median arrival minus stamp "
               f"{med:.3g} s on the autopilot's boot clock"
               + ("" if unix_offs else "; no SYSTEM_TIME to map a Unix stamp") + ")")
        link = vision_link(source, capture, arr_boot_us * 1e-6, rc,
                           clock="logger clock against the stamps' own clock",
                           not_measurable=why)
    return VisionLink(link.source, link.count, link.capture_s, link.delay_s, link.arrival,
                      link.rate, link.resets, scale)


def _tlog_scale(named: dict[str, list[tuple[float, float]]],
                vz: tuple[np.ndarray, np.ndarray] | None,
                airborne_s: list[tuple[float, float]] | None) -> dict[str, Any]:
    if len(named["EKF_SCALE"]) >= 2 and len(named["EKF_SVAR"]) >= 2:
        s = np.array(sorted(set(named["EKF_SCALE"])), float)
        v = np.array(sorted(set(named["EKF_SVAR"])), float)
        idx = np.clip(np.searchsorted(v[:, 0], s[:, 0], side="right") - 1, 0, len(v) - 1)
        return scale_from_ekf(s[:, 0], s[:, 1], v[idx, 1])
    if vz is not None and vz[0].size >= 3:
        return scale_from_excitation(vz[0], vz[1], airborne_s, "LOCAL_POSITION_NED vz")
    return {"method": "none", "reason": "no EKF_SCALE/EKF_SVAR and no vertical velocity"}


def link_from_ulog(ulog: Any, in_flight_s: list[tuple[float, float]] | None = None
                   ) -> VisionLink:
    """The vision link of a ULog (``vehicle_visual_odometry``; times [s] since the log
    start); the scale rule from ``vehicle_local_position.vz`` over ``in_flight_s``."""
    t0 = int(ulog.start_timestamp)
    by: dict[str, Any] = {}
    for d in ulog.data_list:  # each topic's instance with the most samples
        if d.name not in by or len(d.data["timestamp"]) > len(by[d.name].data["timestamp"]):
            by[d.name] = d
    scale: dict[str, Any] = {"method": "none",
                             "reason": "no vehicle_local_position vertical velocity"}
    lp = by.get("vehicle_local_position")
    if lp is not None and "vz" in lp.data and lp.data["timestamp"].size >= 3:
        t = (lp.data["timestamp"].astype(np.int64) - t0) * 1e-6
        vz = lp.data["vz"].astype(float)
        if "v_z_valid" in lp.data:
            vz = np.where(lp.data["v_z_valid"].astype(bool), vz, np.nan)
        scale = scale_from_excitation(t, vz, list(in_flight_s) if in_flight_s else None,
                                      "vehicle_local_position vz")
        scale["note"] = ("PX4 logs no monocular scale: this is when the vertical motion "
                         "would have made one observable")
    vo = by.get("vehicle_visual_odometry")
    if vo is None or vo.data["timestamp"].size == 0:
        return VisionLink("", scale=scale)
    d = vo.data
    arr = (d["timestamp"].astype(np.int64) - t0) * 1e-6
    if "timestamp_sample" in d:
        cap = (d["timestamp_sample"].astype(np.int64) - t0) * 1e-6
        link = vision_link("vehicle_visual_odometry", cap, arr, d.get("reset_counter"),
                           clock="timestamp (published) minus timestamp_sample (capture), "
                                 "both PX4's boot clock")
    else:
        link = vision_link("vehicle_visual_odometry", arr, None, d.get("reset_counter"),
                           clock="", not_measurable="no timestamp_sample (capture time) "
                                                    "in this PX4 release's topic")
    return VisionLink(link.source, link.count, link.capture_s, link.delay_s, link.arrival,
                      link.rate, link.resets, scale)
