"""Flight report of a SITL run: the typed ``report.json`` and what fills it.

Inputs are the sim's 200 Hz truth (``truth.npz``: columns t_s, n_m, e_m, d_m, vn_mps,
ve_mps, vd_mps, qw, qx, qy, qz, on_ground, ...), the autopilot's position command from the
tlog (POSITION_TARGET_LOCAL_NED) and, on a camera run, the companion's per-frame record
(``companion.npz``), all on the sim clock. Every figure is computed by
:mod:`gcs_cli.metrics` (the definitions ``gcs log analyze`` uses too); this module reads
the files, picks the scenario's windows and assembles :class:`FlightReport`.

``report.json`` is :meth:`FlightReport.to_json`; :meth:`FlightReport.from_json` reads it
back (keys the launcher adds after the report, e.g. ``commands``, are kept in ``extra``).
:func:`build_report` returns the JSON form as a dict, which the launcher and ``sitl
faults`` complete and write.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from gcs_cli.metrics import (
    AXES,
    RECOVERY_S,
    at_or_after,
    bias_convergence,
    camera_height_up_m,
    disturbance_response,
    frame_registration_m,
    hover_rms_m,
    largest_step_m,
    last_in,
    map_height_fit,
    pressure_bias_track_m,
    pressure_bias_true_m,
    scale_convergence,
    scale_error_pct,
    time_in_s,
    true_scale,
    window_mask,
)
from sim.scenario import FAULT_KINDS, FORCE_KINDS, Scenario
from wire.mav import mavlink
from wire.tlog import read_tlog_columns
from wire.vio import VS_QUAL_CODES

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


def _autopilot_xyz(tlog: Path, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Message ``name``'s samples sent by the autopilot (component 1), in file order: its
    ``time_boot_ms`` [s] (N,) and ``x, y, z`` (N, 3), float64 (read as columns: the same
    values pymavlink's decode gives, at numpy speed)."""
    tab = read_tlog_columns(tlog, [name]).tables.get(name)
    if tab is None:
        return np.zeros(0), np.zeros((0, 3))
    mine = tab.src_component == 1
    t = tab["time_boot_ms"][mine].astype(np.float64) * 1e-3
    xyz = np.column_stack([tab[c][mine] for c in ("x", "y", "z")]).astype(np.float64)
    return t, xyz.reshape(-1, 3)


def read_setpoints(tlog: Path) -> Setpoints:
    """POSITION_TARGET_LOCAL_NED samples sent by the autopilot (component 1)."""
    return Setpoints(*_autopilot_xyz(tlog, "POSITION_TARGET_LOCAL_NED"))


def hover_mask(t_s: np.ndarray, sc: Scenario) -> np.ndarray:
    """Samples inside the hover phase and outside every push/pull response.

    Gusts stay in: they are the outdoor environment the hover RMS is measured in (as do the
    faults of ``sitl faults``: a hover with a vision dropout is measured with it).
    """
    spans = [(sc.hover_start_s + d.t_s, sc.hover_start_s + d.end_s + RECOVERY_S)
             for d in sc.timeline if d.kind in FORCE_KINDS]
    return window_mask(t_s, sc.hover_start_s, sc.land_at_s, spans)


@dataclass(frozen=True)
class DisturbanceReport:
    """One scripted push or pull and the response (definitions of :mod:`gcs_cli.metrics`).

    t_s: onset from the hover start [s]; type: the timeline kind; axis: x, y or z;
    force_n [N]; duration_s [s]; peak_deviation_m [m]; max_deviation_m: per axis [m];
    settle_time_s [s] (NaN: never settled in the window); overshoot_m [m]; overshoot_ratio.
    """

    t_s: float
    type: str
    axis: str
    force_n: float
    duration_s: float
    peak_deviation_m: float
    max_deviation_m: dict[str, float]
    settle_time_s: float
    overshoot_m: float
    overshoot_ratio: float

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (the keys of ``report.json``'s ``disturbances`` items)."""
        return {"t_s": self.t_s, "type": self.type, "axis": self.axis, "force_n": self.force_n,
                "duration_s": self.duration_s, "peak_deviation_m": self.peak_deviation_m,
                "max_deviation_m": dict(self.max_deviation_m),
                "settle_time_s": self.settle_time_s, "overshoot_m": self.overshoot_m,
                "overshoot_ratio": self.overshoot_ratio}

    @staticmethod
    def from_dict(d: dict[str, Any]) -> DisturbanceReport:
        """Inverse of :meth:`to_dict`."""
        return DisturbanceReport(
            t_s=_f(d["t_s"]), type=str(d["type"]), axis=str(d["axis"]),
            force_n=_f(d["force_n"]), duration_s=_f(d["duration_s"]),
            peak_deviation_m=_f(d["peak_deviation_m"]),
            max_deviation_m={k: _f(v) for k, v in d["max_deviation_m"].items()},
            settle_time_s=_f(d["settle_time_s"]), overshoot_m=_f(d["overshoot_m"]),
            overshoot_ratio=_f(d["overshoot_ratio"]))


def disturbance_metrics(t_s: np.ndarray, err: np.ndarray, sc: Scenario
                        ) -> list[DisturbanceReport]:
    """Peak deviation, settling time and overshoot after each scripted push or pull, from
    its scripted onset to the end of its recovery (or the next event, or the landing)."""
    out: list[DisturbanceReport] = []
    events = [d for d in sc.timeline if d.kind not in FAULT_KINDS]
    for i, d in enumerate(events):
        if d.kind == "gust":
            continue
        t0 = sc.hover_start_s + d.t_s
        t_end = min(sc.hover_start_s + d.end_s + RECOVERY_S + 2.0, sc.land_at_s)
        if i + 1 < len(events):
            t_end = min(t_end, sc.hover_start_s + events[i + 1].t_s)
        r = disturbance_response(t_s, err, t0, t_end, d.axis)
        if r is None:
            continue
        out.append(DisturbanceReport(
            t_s=d.t_s, type=d.kind, axis=AXES[d.axis], force_n=d.force_n,
            duration_s=d.duration_s, peak_deviation_m=r.peak_deviation_m,
            max_deviation_m=r.max_deviation_m, settle_time_s=r.settle_time_s,
            overshoot_m=r.overshoot_m, overshoot_ratio=r.overshoot_ratio))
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


@dataclass(frozen=True)
class ScaleReport:
    """The visual scale (definitions of :mod:`gcs_cli.metrics`): ``true`` and ``estimate``
    [map units / m], ``error_pct`` [%], ``converged_after_s`` [s from the map],
    ``error_pct_2s_after_init`` [%], ``initialised_at_s`` [s, sim clock; NaN: no map];
    ``height_slope`` [map units / m] and ``height_offset_m`` [m]: the map height's fit
    against the true height from the map to the landing (:func:`map_height_fit`), with
    ``error_pct_vs_slope`` [%] the estimate against that slope (NaN where the flight's
    height range is too small to fit)."""

    true: float
    estimate: float
    error_pct: float
    converged_after_s: float
    error_pct_2s_after_init: float
    initialised_at_s: float
    height_slope: float = math.nan
    height_offset_m: float = math.nan
    error_pct_vs_slope: float = math.nan


@dataclass(frozen=True)
class PressureBiasReport:
    """The pressure-height bias: true and EKF estimate and their difference [m];
    ``converged_after_s`` [s from the map] and ``error_m_2s_after_init`` [m]: when the
    estimate came within :data:`gcs_cli.metrics.BIAS_BAND_M` of the bias at each frame (the
    drifting truth, :func:`gcs_cli.metrics.pressure_bias_track_m`) for good, and its error
    2 s after the map (:func:`gcs_cli.metrics.bias_convergence`)."""

    true_m: float
    estimate_m: float
    error_m: float
    converged_after_s: float = math.nan
    error_m_2s_after_init: float = math.nan


@dataclass(frozen=True)
class VslamReport:
    """The tracker: frame rate after the map [Hz], time lost [s], most keyframes, vision
    positions sent, frames processed, tracking time median and 99th percentile [ms]."""

    rate_hz: float
    lost_s: float
    keyframes_max: int
    vision_sent: int
    frames: int
    track_ms_median: float
    track_ms_p99: float


@dataclass(frozen=True)
class CameraReport:
    """A camera run's figures; ``frame_offset_m``: the VSLAM frame's registration in the
    sim's, truth minus vision [m, NED] (:func:`gcs_cli.metrics.frame_registration_m`)."""

    scale: ScaleReport
    pressure_bias: PressureBiasReport
    vslam: VslamReport
    frame_offset_m: tuple[float, float, float]

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (four top-level keys of ``report.json``)."""
        return {"scale": _fields(self.scale), "pressure_bias": _fields(self.pressure_bias),
                "vslam": _fields(self.vslam), "frame_offset_m": list(self.frame_offset_m)}

    @staticmethod
    def from_dict(d: dict[str, Any]) -> CameraReport:
        """Inverse of :meth:`to_dict` (reads the four keys out of a whole report)."""
        s, b, v = d["scale"], d["pressure_bias"], d["vslam"]
        off = [_f(c) for c in d["frame_offset_m"]]
        return CameraReport(
            scale=ScaleReport(**{k: _f(s.get(k, math.nan)) for k in _names(ScaleReport)}),
            pressure_bias=PressureBiasReport(**{k: _f(b.get(k, math.nan))
                                                for k in _names(PressureBiasReport)}),
            vslam=VslamReport(
                rate_hz=_f(v["rate_hz"]), lost_s=_f(v["lost_s"]),
                keyframes_max=int(v["keyframes_max"]), vision_sent=int(v["vision_sent"]),
                frames=int(v["frames"]), track_ms_median=_f(v["track_ms_median"]),
                track_ms_p99=_f(v["track_ms_p99"])),
            frame_offset_m=(off[0], off[1], off[2]))


def camera_metrics(companion_npz: Path, t_truth_s: np.ndarray, pos_truth_ned_m: np.ndarray,
                   sc: Scenario, q_truth_wxyz: np.ndarray | None = None,
                   camera_lever_arm_frd_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
                   ) -> CameraReport | None:
    """Scale, pressure bias and VSLAM figures of a camera run from the companion's record
    (``companion.npz``, one row per frame) against the truth; None without a record.

    Each frame is compared with the truth sample at or after its exposure time. The hover
    is ``[hover_start_s, land_at_s)``. The true height is the CAMERA's
    (:func:`camera_height_up_m` with ``q_truth_wxyz`` (N, 4) and the camera's true position
    on the body ``camera_lever_arm_frd_m`` [m, FRD]; the body's when that is zero): the map
    is the camera's, so its scale is map units per metre of the camera's motion, and the
    EKF's ``b`` is the pressure altitude where the camera's height is zero. True scale:
    the tracker's map height above the ground ``h_v`` over the true height, median over
    the hover; estimate: the EKF's last
    scale in the hover (:func:`gcs_cli.metrics.true_scale`). ``converged_after_s`` and
    ``error_pct_2s_after_init`` count from the map's initialisation (the first tracking
    frame; :func:`gcs_cli.metrics.scale_convergence`). True pressure bias: the mean over
    the hover of the pressure altitude minus the true height; its estimate: the EKF's last
    in the hover. ``frame_offset_m``: the registration over the vision positions sent in
    the hover.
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
    p_true = at_or_after(t_truth_s, pos_truth_ned_m, t)
    q_true = at_or_after(t_truth_s, q_truth_wxyz, t) if q_truth_wxyz is not None else None
    h_true = camera_height_up_m(p_true, q_true, camera_lever_arm_frd_m)
    hover = window_mask(t, sc.hover_start_s, sc.land_at_s)
    tracking = col("vs_state") == 2
    lam_true = true_scale(col("h_v"), h_true, hover)
    scale = col("scale")
    fin = np.isfinite(scale)
    est = last_in(scale, fin & hover)
    t_map = float(t[tracking][0]) if tracking.any() else float("nan")
    conv, err_2s = scale_convergence(t, scale, lam_true, t_map, sc.land_at_s)
    flown = tracking & window_mask(t, t_map, sc.land_at_s) if math.isfinite(t_map) else \
        np.zeros(len(t), bool)
    slope, offset_m = map_height_fit(col("h_v"), h_true, flown)
    b_true = pressure_bias_true_m(col("baro_alt_m"), h_true, hover)
    b_est = last_in(col("bias_m"), fin & hover)
    b_conv, b_err_2s = bias_convergence(
        t, col("bias_m"), pressure_bias_track_m(t, col("baro_alt_m"), h_true), t_map,
        sc.land_at_s)
    sent = col("vision_sent") > 0
    vpe = np.column_stack([col("vpe_x"), col("vpe_y"), col("vpe_z")])
    offset = frame_registration_m(p_true, vpe, hover & sent)
    after = t >= t_map if math.isfinite(t_map) else np.zeros(len(t), bool)
    qual = col("vs_qual")
    span = float(t[after][-1] - t[after][0]) if after.sum() > 1 else float("nan")
    return CameraReport(
        scale=ScaleReport(true=lam_true, estimate=est, error_pct=scale_error_pct(est, lam_true),
                          converged_after_s=conv, error_pct_2s_after_init=err_2s,
                          initialised_at_s=t_map, height_slope=slope,
                          height_offset_m=offset_m,
                          error_pct_vs_slope=scale_error_pct(est, slope)),
        pressure_bias=PressureBiasReport(true_m=b_true, estimate_m=b_est,
                                         error_m=abs(b_est - b_true), converged_after_s=b_conv,
                                         error_m_2s_after_init=b_err_2s),
        vslam=VslamReport(
            rate_hz=float(after.sum() / span) if span > 0 else float("nan"),
            lost_s=time_in_s(t, qual == VS_QUAL_CODES["lost"], after),
            keyframes_max=int(np.max(col("keyframes"))), vision_sent=int(sent.sum()),
            frames=len(t), track_ms_median=1e3 * float(np.median(col("track_s"))),
            track_ms_p99=1e3 * float(np.percentile(col("track_s"), 99))),
        frame_offset_m=(float(offset[0]), float(offset[1]), float(offset[2])))


def read_local_positions(tlog: Path) -> tuple[np.ndarray, np.ndarray]:
    """The autopilot's LOCAL_POSITION_NED: times [s] (N,) and positions [m] (N, 3)."""
    t, p = _autopilot_xyz(tlog, "LOCAL_POSITION_NED")
    order = np.argsort(t, kind="stable")
    return t[order], p[order]


@dataclass(frozen=True)
class ResetReport:
    """What followed a VSLAM reset at ``at_s`` [s]: the largest step of the autopilot's
    estimate [m], the truth's largest excursion [m], when the vision came back [s after]."""

    at_s: float
    position_jump_m: float
    truth_excursion_m: float
    vision_back_after_s: float
    truth_excursion_xy_m: float = math.nan


def reset_metrics(reset_at_s: float, tlog: Path, t_truth_s: np.ndarray,
                  pos_truth_ned_m: np.ndarray, companion_npz: Path | None,
                  window_s: float = 8.0) -> ResetReport:
    """What followed a VSLAM reset at ``reset_at_s``: the largest step of the autopilot's
    position estimate between consecutive LOCAL_POSITION_NED samples (a jump on the
    re-initialisation shows here), the truth's largest excursion from where it was (3-D,
    the re-initialisation's climb included, and horizontal alone), and when the vision came
    back."""
    t, p = read_local_positions(tlog)
    m = (t >= reset_at_s - 0.5) & (t <= reset_at_s + window_s)
    i0 = int(np.searchsorted(t_truth_s, reset_at_s))
    mt = (t_truth_s >= reset_at_s) & (t_truth_s <= reset_at_s + window_s)
    moved = (pos_truth_ned_m[mt] - pos_truth_ned_m[min(i0, len(t_truth_s) - 1)]
             if mt.any() else np.zeros((0, 3)))
    exc = np.linalg.norm(moved, axis=1)
    exc_xy = np.linalg.norm(moved[:, :2], axis=1)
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
    return ResetReport(at_s=reset_at_s,
                       position_jump_m=largest_step_m(p[m]),
                       truth_excursion_m=float(exc.max()) if exc.size else float("nan"),
                       vision_back_after_s=back,
                       truth_excursion_xy_m=float(exc_xy.max()) if exc.size else float("nan"))


@dataclass(frozen=True)
class FlightReport:
    """A SITL run's report (``report.json``; the README describes the fields).

    Times [s] on the sim clock, positions [m] NED; ``hover_rms_m``: x, y, z, xy [m] (truth,
    in the vision frame on a camera run, against the commands over the hover window);
    ``camera``: None unless the run flew on the camera; ``vslam_reset``: None unless one
    was commanded; ``extra``: keys added after the report (the launcher's ``commands``),
    written after the others.
    """

    scenario: str
    seed: int
    vision: str
    airframe: str
    sim_time_s: float
    wall_time_s: float
    lockstep_wall_s: float
    real_time_factor: float
    hover_phase_s: tuple[float, float]
    hover_samples: int
    hover_rms_m: dict[str, float]
    disturbances: tuple[DisturbanceReport, ...]
    crashed: bool
    crash_reason: str
    stop_reason: str
    tlog: str
    mavlink_hil_parse_errors: int
    #: x, y, z, xy [m] about the mean over the hover instead of the command: the paper's
    #: outdoor Table I figure ("we computed the mean of the hovering phases and computed the
    #: error relative to this mean"); empty in a report written before it
    hover_rms_about_mean_m: dict[str, float] = field(default_factory=dict)
    camera: CameraReport | None = None
    vslam_reset: ResetReport | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The JSON form: the keys and key order of ``report.json``."""
        out: dict[str, Any] = {
            "scenario": self.scenario, "seed": self.seed, "vision": self.vision,
            "airframe": self.airframe, "sim_time_s": self.sim_time_s,
            "wall_time_s": self.wall_time_s, "lockstep_wall_s": self.lockstep_wall_s,
            "real_time_factor": self.real_time_factor,
            "hover_phase_s": list(self.hover_phase_s), "hover_samples": self.hover_samples,
            "hover_rms_m": dict(self.hover_rms_m),
            "hover_rms_about_mean_m": dict(self.hover_rms_about_mean_m),
            "disturbances": [d.to_dict() for d in self.disturbances],
            "crashed": self.crashed, "crash_reason": self.crash_reason,
            "stop_reason": self.stop_reason, "tlog": self.tlog,
            "mavlink_hil_parse_errors": self.mavlink_hil_parse_errors,
        }
        if self.camera is not None:
            out.update(self.camera.to_dict())
        if self.vslam_reset is not None:
            out["vslam_reset"] = _fields(self.vslam_reset)
        out.update(self.extra)
        return out

    @staticmethod
    def from_dict(d: dict[str, Any]) -> FlightReport:
        """Inverse of :meth:`to_dict`; unknown keys land in ``extra``."""
        known = {*_names(FlightReport), "scale", "pressure_bias", "vslam", "frame_offset_m"}
        a, b = d["hover_phase_s"]
        r = d.get("vslam_reset")
        return FlightReport(
            scenario=str(d["scenario"]), seed=int(d["seed"]), vision=str(d["vision"]),
            airframe=str(d["airframe"]), sim_time_s=_f(d["sim_time_s"]),
            wall_time_s=_f(d["wall_time_s"]), lockstep_wall_s=_f(d["lockstep_wall_s"]),
            real_time_factor=_f(d["real_time_factor"]), hover_phase_s=(_f(a), _f(b)),
            hover_samples=int(d["hover_samples"]),
            hover_rms_m={k: _f(v) for k, v in d["hover_rms_m"].items()},
            hover_rms_about_mean_m={k: _f(v) for k, v in
                                    (d.get("hover_rms_about_mean_m") or {}).items()},
            disturbances=tuple(DisturbanceReport.from_dict(x) for x in d["disturbances"]),
            crashed=bool(d["crashed"]), crash_reason=str(d["crash_reason"]),
            stop_reason=str(d["stop_reason"]), tlog=str(d["tlog"]),
            mavlink_hil_parse_errors=int(d["mavlink_hil_parse_errors"]),
            camera=CameraReport.from_dict(d) if "scale" in d else None,
            vslam_reset=(ResetReport(**{k: _f(r.get(k, math.nan)) for k in _names(ResetReport)})
                         if r is not None else None),
            extra={k: v for k, v in d.items() if k not in known})

    def to_json(self) -> str:
        """``report.json``'s text (indented; NaN written as ``NaN``, as json does)."""
        return json.dumps(self.to_dict(), indent=2, default=str)

    @staticmethod
    def from_json(text: str) -> FlightReport:
        """Parse ``report.json``'s text."""
        return FlightReport.from_dict(json.loads(text))

    @staticmethod
    def load(path: str | Path) -> FlightReport:
        """Read a ``report.json`` file."""
        return FlightReport.from_json(Path(path).read_text())


def compute_report(sc: Scenario, truth_npz: Path, tlog: Path, vision: str, wall_time_s: float,
                   companion_npz: Path | None = None, vslam_reset_at_s: float = math.nan
                   ) -> FlightReport:
    """The report of one run from its files (see the module docstring). The scale's and
    the pressure bias's truth are the camera's height (:func:`camera_metrics`), from the
    camera's true position on the body the sim recorded in ``truth_npz``
    (``camera_lever_arm_frd_m`` [m, FRD]; zero in a record that has none)."""
    z = np.load(truth_npz)
    a = (np.asarray(z["camera_lever_arm_frd_m"], dtype=float)
         if "camera_lever_arm_frd_m" in z.files else np.zeros(3))
    arm = (float(a[0]), float(a[1]), float(a[2]))
    data = z["data"]
    t = data[:, 0]
    pos = data[:, 1:4]
    q = data[:, 7:11]
    on_ground = data[:, 11]
    sp = read_setpoints(tlog)
    cmd = sp.at(t) if sp.t_s.size else np.full_like(pos, np.nan)
    hm = hover_mask(t, sc)
    cam = (camera_metrics(companion_npz, t, pos, sc, q, arm)
           if companion_npz is not None else None)
    if cam is not None:
        # The camera's frame is anchored where VSLAM was initialised (the first keyframe
        # and the autopilot's estimate then), not at the sim's origin: express the truth
        # in it before comparing with the commands.
        pos = pos - np.asarray(cam.frame_offset_m)
    err = pos - cmd
    # the offset a hover holds from its command, which the paper's outdoor figure leaves out
    mean_err = (np.nanmean(err[hm], axis=0) if hm.any() and np.isfinite(err[hm]).any()
                else np.full(3, np.nan))
    sim_wall = float(z["wall_s"]) if "wall_s" in z else wall_time_s
    sim_time = float(t[-1]) if t.size else 0.0
    bad, why = crashed(t, q, on_ground, sc, sc.land_at_s)
    return FlightReport(
        scenario=sc.name, seed=sc.seed, vision=vision, airframe=sc.airframe,
        sim_time_s=sim_time, wall_time_s=wall_time_s, lockstep_wall_s=sim_wall,
        real_time_factor=sim_time / sim_wall if sim_wall > 0 else float("nan"),
        hover_phase_s=(sc.hover_start_s, sc.land_at_s), hover_samples=int(hm.sum()),
        hover_rms_m=hover_rms_m(err, hm), disturbances=tuple(disturbance_metrics(t, err, sc)),
        hover_rms_about_mean_m=hover_rms_m(err - mean_err, hm),
        crashed=bad, crash_reason=why,
        stop_reason=str(z["stop_reason"]) if "stop_reason" in z else "",
        tlog=str(tlog),
        mavlink_hil_parse_errors=int(z["parse_errors"]) if "parse_errors" in z else 0,
        camera=cam,
        vslam_reset=(reset_metrics(vslam_reset_at_s, tlog, t, data[:, 1:4], companion_npz)
                     if math.isfinite(vslam_reset_at_s) else None))


def build_report(sc: Scenario, truth_npz: Path, tlog: Path, vision: str, wall_time_s: float,
                 companion_npz: Path | None = None, vslam_reset_at_s: float = math.nan
                 ) -> dict[str, Any]:
    """:func:`compute_report`'s JSON form (``FlightReport.to_dict``), for the callers that
    add keys before writing ``report.json``."""
    return compute_report(sc, truth_npz, tlog, vision, wall_time_s, companion_npz,
                          vslam_reset_at_s).to_dict()


def _f(x: Any) -> float:
    return float("nan") if x is None else float(x)


def _names(cls: type) -> list[str]:
    return [f.name for f in fields(cls)]


def _fields(obj: Any) -> dict[str, Any]:
    return {k: getattr(obj, k) for k in _names(type(obj))}


__all__ = ["FlightReport", "CameraReport", "ScaleReport", "PressureBiasReport", "VslamReport",
           "DisturbanceReport", "ResetReport", "compute_report", "build_report",
           "camera_metrics", "camera_height_up_m", "read_setpoints", "hover_mask",
           "disturbance_metrics", "crashed", "reset_metrics", "mavlink"]
