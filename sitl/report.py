"""Flight report: hover RMS, disturbance responses and crash detection (pure functions).

Inputs are the sim's 200 Hz truth (``truth.npz``) and the autopilot's position command
from the tlog (POSITION_TARGET_LOCAL_NED), both on the sim clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sim.scenario import FAULT_KINDS, FORCE_KINDS, Scenario
from wire.mav import mavlink

AXES = ("x", "y", "z")
RECOVERY_S = 6.0  # after a disturbance ends, this long is response, not hover
SETTLE_BAND_M = 0.05  # settled: within max(5 cm, 10 % of the peak), above the hover jitter
OVERSHOOT_WINDOW_S = 1.5  # overshoot: the far-side excursion this long after the crossing
TILT_CRASH_RAD = math.radians(60.0)


@dataclass(frozen=True)
class Setpoints:
    """Position command samples: time [s] (N,), position NED [m] (N, 3)."""

    t_s: np.ndarray
    pos_ned_m: np.ndarray

    def at(self, t_s: np.ndarray) -> np.ndarray:
        """Zero-order hold of the command at times ``t_s``; NaN before the first."""
        idx = np.searchsorted(self.t_s, t_s, side="right") - 1
        out = np.full((len(t_s), 3), np.nan)
        ok = idx >= 0
        out[ok] = self.pos_ned_m[idx[ok]]
        return out


def read_setpoints(tlog: Path) -> Setpoints:
    """POSITION_TARGET_LOCAL_NED samples sent by the autopilot (component 1)."""
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(tlog), dialect="common", robust_parsing=True)
    ts: list[float] = []
    ps: list[tuple[float, float, float]] = []
    while True:
        m = mlog.recv_match(type="POSITION_TARGET_LOCAL_NED")
        if m is None:
            break
        if m.get_srcComponent() != 1:
            continue
        ts.append(m.time_boot_ms * 1e-3)
        ps.append((m.x, m.y, m.z))
    return Setpoints(np.array(ts), np.array(ps).reshape(-1, 3))


def _rms(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(np.sqrt(np.mean(a * a))) if a.size else float("nan")


def hover_mask(t_s: np.ndarray, sc: Scenario) -> np.ndarray:
    """Samples inside the hover phase and outside every push/pull response.

    Gusts stay in: they are the outdoor environment the hover RMS is measured in (as do the
    faults of ``sitl faults``: a hover with a vision dropout is measured with it).
    """
    m = (t_s >= sc.hover_start_s) & (t_s < sc.land_at_s)
    for d in sc.timeline:
        if d.kind not in FORCE_KINDS:
            continue
        a = sc.hover_start_s + d.t_s
        b = sc.hover_start_s + d.end_s + RECOVERY_S
        m &= ~((t_s >= a) & (t_s < b))
    return m


def disturbance_metrics(t_s: np.ndarray, err: np.ndarray, sc: Scenario) -> list[dict[str, Any]]:
    """Peak deviation, settling time and overshoot after each force disturbance."""
    out: list[dict[str, Any]] = []
    events = [d for d in sc.timeline if d.kind not in FAULT_KINDS]
    for i, d in enumerate(events):
        if d.kind == "gust":
            continue
        t0 = sc.hover_start_s + d.t_s
        t_end = min(sc.hover_start_s + d.end_s + RECOVERY_S + 2.0, sc.land_at_s)
        if i + 1 < len(events):
            t_end = min(t_end, sc.hover_start_s + events[i + 1].t_s)
        pre = (t_s >= t0 - 1.0) & (t_s < t0)
        win = (t_s >= t0) & (t_s < t_end)
        e = err[:, d.axis]
        base = float(np.nanmean(e[pre])) if pre.any() else 0.0
        tw, ew = t_s[win], e[win] - base
        if ew.size == 0:
            continue
        k = int(np.nanargmax(np.abs(ew)))
        peak = float(ew[k])
        sign = 1.0 if peak >= 0 else -1.0
        band = max(SETTLE_BAND_M, 0.1 * abs(peak))
        outside = np.nonzero(np.abs(ew) > band)[0]
        settle = float(tw[outside[-1]] - t0) if outside.size else 0.0
        if outside.size and outside[-1] == ew.size - 1:
            settle = float("nan")  # never settled inside the window
        # Overshoot: how far the return goes past the setpoint, in the excursion that
        # follows the first crossing (later wobble is hover jitter, not overshoot).
        crossed = np.nonzero(sign * ew[k:] <= 0.0)[0]
        overshoot = 0.0
        if crossed.size:
            j = k + int(crossed[0])
            after = (tw >= tw[j]) & (tw < tw[j] + OVERSHOOT_WINDOW_S)
            overshoot = max(0.0, float(np.nanmax(-sign * ew[after])))
        dev = {a: float(np.nanmax(np.abs(err[win, i] - np.nanmean(err[pre, i]))))
               if pre.any() else float("nan") for i, a in enumerate(AXES)}
        out.append({
            "t_s": d.t_s, "type": d.kind, "axis": AXES[d.axis], "force_n": d.force_n,
            "duration_s": d.duration_s, "peak_deviation_m": abs(peak),
            "max_deviation_m": dev,
            "settle_time_s": settle, "overshoot_m": overshoot,
            "overshoot_ratio": overshoot / abs(peak) if peak else 0.0,
        })
    return out


def crashed(t_s: np.ndarray, q: np.ndarray, on_ground: np.ndarray, sc: Scenario,
            landing_from_s: float) -> tuple[bool, str]:
    """Ground contact outside take-off/landing, or a tilt past 60 degrees."""
    tilt = np.arccos(np.clip(1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2), -1.0, 1.0))
    if np.any(tilt > TILT_CRASH_RAD):
        k = int(np.argmax(tilt > TILT_CRASH_RAD))
        return True, f"tilt {math.degrees(tilt[k]):.0f} deg at t={t_s[k]:.2f} s"
    flying = (t_s > sc.takeoff_at_s + 3.0) & (t_s < landing_from_s)
    touch = flying & (on_ground > 0.5)
    if np.any(touch):
        k = int(np.argmax(touch))
        return True, f"ground contact at t={t_s[k]:.2f} s"
    return False, ""


def camera_metrics(companion_npz: Path, t_truth_s: np.ndarray, pos_truth_ned_m: np.ndarray,
                   sc: Scenario) -> dict[str, Any] | None:
    """Scale, pressure bias and VSLAM figures of a camera run from the companion's record
    (``companion.npz``, one row per frame) against the truth; None without a record.

    True scale: the map height above the ground ``h_v`` over the true height above the
    ground, median over the hover. ``converged_after_s``: from the map's initialisation (the
    end of the init climb) to the first frame after which the EKF's scale error stays under
    2 % until the landing; ``error_pct_2s_after_init``: the error 2 s after it. True pressure bias:
    the mean over the hover of the pressure altitude minus the true height (white noise
    averages out). ``frame_offset_m``: mean of truth minus the vision position over the
    hover, the registration of the VSLAM frame in the sim's.
    """
    if not companion_npz.exists():
        return None
    z = np.load(companion_npz)
    cols = [str(c) for c in z["columns"]]
    d = z["data"]
    if d.size == 0:
        return None

    def col(name: str) -> np.ndarray:
        return d[:, cols.index(name)]

    t = col("time_usec") * 1e-6
    idx = np.clip(np.searchsorted(t_truth_s, t), 0, len(t_truth_s) - 1)
    p_true = pos_truth_ned_m[idx]
    h_true = -p_true[:, 2]
    hover = (t >= sc.hover_start_s) & (t < sc.land_at_s)
    tracking = col("vs_state") == 2
    h_v = col("h_v")
    ok = hover & np.isfinite(h_v) & (h_true > 0.2)
    lam_true = float(np.median(h_v[ok] / h_true[ok])) if ok.any() else float("nan")
    scale = col("scale")
    fin = np.isfinite(scale)
    est = float(scale[fin & hover][-1]) if (fin & hover).any() else float("nan")
    rel = np.abs(scale / lam_true - 1.0)
    t_map = float(t[tracking][0]) if tracking.any() else float("nan")
    flying = (t >= t_map) & (t < sc.land_at_s) if math.isfinite(t_map) else np.zeros(len(t), bool)
    bad = np.flatnonzero(~(rel < 0.02) & flying)
    at2 = (np.flatnonzero((t >= t_map + 2.0) & fin) if math.isfinite(t_map)
           else np.zeros(0, np.int64))
    if not flying.any():
        conv = float("nan")
    elif len(bad) == 0:
        conv = 0.0
    elif bad[-1] + 1 < len(t) and flying[bad[-1] + 1]:
        conv = float(t[bad[-1] + 1] - t_map)
    else:
        conv = float("nan")
    err_2s = 100.0 * float(rel[at2[0]]) if len(at2) else float("nan")
    baro = col("baro_alt_m")
    bias = col("bias_m")
    bok = hover & np.isfinite(baro)
    b_true = float(np.mean(baro[bok] - h_true[bok])) if bok.any() else float("nan")
    b_est = float(bias[fin & hover][-1]) if (fin & hover).any() else float("nan")
    sent = col("vision_sent") > 0
    vpe = np.column_stack([col("vpe_x"), col("vpe_y"), col("vpe_z")])
    vm = hover & sent
    offset = (p_true[vm] - vpe[vm]).mean(axis=0) if vm.any() else np.zeros(3)
    after = t >= t_map if math.isfinite(t_map) else np.zeros(len(t), bool)
    period = float(np.median(np.diff(t))) if len(t) > 1 else float("nan")
    qual = col("vs_qual")
    span = float(t[after][-1] - t[after][0]) if after.sum() > 1 else float("nan")
    return {
        "scale": {"true": lam_true, "estimate": est,
                  "error_pct": 100.0 * abs(est / lam_true - 1.0), "converged_after_s": conv,
                  "error_pct_2s_after_init": err_2s, "initialised_at_s": t_map},
        "pressure_bias": {"true_m": b_true, "estimate_m": b_est,
                          "error_m": abs(b_est - b_true)},
        "vslam": {"rate_hz": float(after.sum() / span) if span > 0 else float("nan"),
                  "lost_s": float(np.sum(after & (qual == 2)) * period),
                  "keyframes_max": int(np.max(col("keyframes"))),
                  "vision_sent": int(sent.sum()), "frames": len(t),
                  "track_ms_median": 1e3 * float(np.median(col("track_s"))),
                  "track_ms_p99": 1e3 * float(np.percentile(col("track_s"), 99))},
        "frame_offset_m": [float(c) for c in offset],
    }


def read_local_positions(tlog: Path) -> tuple[np.ndarray, np.ndarray]:
    """The autopilot's LOCAL_POSITION_NED: times [s] (N,) and positions [m] (N, 3)."""
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(tlog), dialect="common", robust_parsing=True)
    ts: list[float] = []
    ps: list[tuple[float, float, float]] = []
    while True:
        m = mlog.recv_match(type="LOCAL_POSITION_NED")
        if m is None:
            break
        if m.get_srcComponent() == 1:
            ts.append(m.time_boot_ms * 1e-3)
            ps.append((m.x, m.y, m.z))
    t = np.array(ts)
    order = np.argsort(t, kind="stable")
    return t[order], np.array(ps).reshape(-1, 3)[order]


def reset_metrics(reset_at_s: float, tlog: Path, t_truth_s: np.ndarray,
                  pos_truth_ned_m: np.ndarray, companion_npz: Path | None,
                  window_s: float = 8.0) -> dict[str, Any]:
    """What followed a VSLAM reset at ``reset_at_s``: the largest step of the autopilot's
    position estimate between consecutive LOCAL_POSITION_NED samples (a jump on the
    re-initialisation shows here), the truth's largest excursion from where it was, and
    when the vision came back."""
    t, p = read_local_positions(tlog)
    m = (t >= reset_at_s - 0.5) & (t <= reset_at_s + window_s)
    steps = np.linalg.norm(np.diff(p[m], axis=0), axis=1) if m.sum() > 1 else np.zeros(0)
    i0 = int(np.searchsorted(t_truth_s, reset_at_s))
    mt = (t_truth_s >= reset_at_s) & (t_truth_s <= reset_at_s + window_s)
    exc = (np.linalg.norm(pos_truth_ned_m[mt] - pos_truth_ned_m[min(i0, len(t_truth_s) - 1)],
                          axis=1) if mt.any() else np.zeros(0))
    back = float("nan")
    if companion_npz is not None and companion_npz.exists():
        z = np.load(companion_npz)
        cols = [str(c) for c in z["columns"]]
        d = z["data"]
        tc = d[:, cols.index("time_usec")] * 1e-6
        sent = d[:, cols.index("vision_sent")] > 0
        after = np.flatnonzero((tc > reset_at_s + 0.2) & sent)
        if len(after):
            back = float(tc[after[0]] - reset_at_s)
    return {"at_s": reset_at_s,
            "position_jump_m": float(steps.max()) if steps.size else float("nan"),
            "truth_excursion_m": float(exc.max()) if exc.size else float("nan"),
            "vision_back_after_s": back}


def build_report(sc: Scenario, truth_npz: Path, tlog: Path, vision: str, wall_time_s: float,
                 companion_npz: Path | None = None, vslam_reset_at_s: float = math.nan
                 ) -> dict[str, Any]:
    """Everything ``report.json`` holds (see the README for the fields)."""
    z = np.load(truth_npz)
    data = z["data"]
    t = data[:, 0]
    pos = data[:, 1:4]
    q = data[:, 7:11]
    on_ground = data[:, 11]
    sp = read_setpoints(tlog)
    cmd = sp.at(t) if sp.t_s.size else np.full_like(pos, np.nan)
    hm = hover_mask(t, sc)
    cam = camera_metrics(companion_npz, t, pos, sc) if companion_npz is not None else None
    if cam is not None:
        # The camera's frame is anchored where VSLAM was initialised (the first keyframe
        # and the autopilot's estimate then), not at the sim's origin: express the truth
        # in it before comparing with the commands.
        pos = pos - np.asarray(cam["frame_offset_m"])
    err = pos - cmd
    hover = {a: _rms(err[hm, i]) for i, a in enumerate(AXES)}
    hover["xy"] = _rms(np.concatenate([err[hm, 0], err[hm, 1]]))
    sim_wall = float(z["wall_s"]) if "wall_s" in z else wall_time_s
    sim_time = float(t[-1]) if t.size else 0.0
    bad, why = crashed(t, q, on_ground, sc, sc.land_at_s)
    return {
        "scenario": sc.name,
        "seed": sc.seed,
        "vision": vision,
        "airframe": sc.airframe,
        "sim_time_s": sim_time,
        "wall_time_s": wall_time_s,
        "lockstep_wall_s": sim_wall,
        "real_time_factor": sim_time / sim_wall if sim_wall > 0 else float("nan"),
        "hover_phase_s": [sc.hover_start_s, sc.land_at_s],
        "hover_samples": int(hm.sum()),
        "hover_rms_m": hover,
        "disturbances": disturbance_metrics(t, err, sc),
        "crashed": bad,
        "crash_reason": why,
        "stop_reason": str(z["stop_reason"]) if "stop_reason" in z else "",
        "tlog": str(tlog),
        "mavlink_hil_parse_errors": int(z["parse_errors"]) if "parse_errors" in z else 0,
        **(cam or {}),
        **({"vslam_reset": reset_metrics(vslam_reset_at_s, tlog, t, data[:, 1:4],
                                          companion_npz)}
           if math.isfinite(vslam_reset_at_s) else {}),
    }


__all__ = ["build_report", "camera_metrics", "read_setpoints", "hover_mask",
           "disturbance_metrics", "crashed",
           "mavlink"]
