"""Flight-log analysis (pure): the paper's Table I and Fig. 6-10 figures from a tlog.

Input is the list of decoded records of :mod:`wire.tlog`; nothing here does I/O.

Clock: every series is on the vehicle's boot clock [s] (``time_boot_ms`` of the
autopilot's messages). The tlog's own record time [us] is mapped onto it by the median
offset between the two, so messages without a time field (commands, heartbeats) land on
the same axis. In our SITL the boot clock is the sim clock, the clock of ``truth.npz`` and
``report.json``.

Frames and units: positions local NED [m], heights up [m], times [s]. Ground truth is
the simulator's float LOCAL_POSITION_NED (component 51, :mod:`wire.sim_truth`; PX4's
``vehicle_local_position_groundtruth``) where the log has it. Otherwise it comes from
HIL_STATE_QUATERNION (lat/lon [degE7], alt [mm] MSL, velocity NED [cm/s]), converted to
the local frame anchored at HOME_POSITION (or GPS_GLOBAL_ORIGIN, or the first sample). A
latitude step of 1e-7 deg is 11 mm; to recover millimetres the quantised horizontal
position is fused with the integrated velocity (complementary filter,
:data:`TRUTH_FUSION_WINDOW_S`), which leaves a few millimetres of drift in a hover. The
attitude is HIL_STATE_QUATERNION's; the camera's true lever arm is the simulator's
DEBUG_VECT ``CAM_ARM``.

Every figure is computed by :mod:`gcs_cli.metrics`, as ``sitl/report.py`` computes
``report.json``'s; what the log cannot say is found in it:

- Hover phases: the log does not know the scenario. The hover window of a
  constant-setpoint segment starts ``settle_s`` after the take-off (or the setpoint step)
  that began it and ends at the landing command (or the next setpoint step). On a camera
  flight the segment begins at the companion's hold after the VSLAM init, so the window
  starts a little later than the report's (scenario) window; both end at the landing.
- Disturbances are found in the error signal (the log does not say when the vehicle was
  pushed); the response (:func:`gcs_cli.metrics.disturbance_response`) is measured from
  the detected onset, and the response spans are left out of the hover RMS.
- Frame registration: when the position is the truth and the vision positions come from
  a VSLAM (the companion's VS_STATE or EKF_SCALE are logged), the flight flew in the
  VSLAM's frame: the truth is expressed in it (minus
  :func:`gcs_cli.metrics.frame_registration_m` over the VISION_POSITION_ESTIMATEs (or, in
  a log without them, the companion's ODOMETRY, ``--vision-msg odometry``) of the
  hover windows, each against the truth at or after its exposure stamp) before it is
  compared with the setpoints. A motion-capture flight's vision is in the truth's frame.
- Scale: the true scale is the median over the hover windows of the map height over the
  camera's true height (:func:`gcs_cli.metrics.camera_height_up_m` from the truth, its
  attitude and the logged lever arm; the body's height in a log without the arm)
  (:func:`gcs_cli.metrics.true_scale`); the tlog has no tracker height
  ``h_v``, so the map height is the EKF's ``EKF_SCALE x EKF_HGT`` (its ``lambda p_z``,
  the filtered ``h_v``; see :mod:`gcs_cli.metrics`). The estimate is the last EKF_SCALE in
  the hover windows, the error ``100 |estimate / true - 1|``, all at the status samples
  (each against the truth at or after its time).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gcs_cli.metrics import (
    AXES,
    RECOVERY_S,
    SETTLE_BAND_M,
    at_or_after,
    camera_height_up_m,
    disturbance_response,
    frame_registration_m,
    hover_rms_m,
    last_in,
    scale_error_pct,
    true_scale,
    window_mask,
)
from wire.sim_truth import CAMERA_ARM_NAME, SIM_COMPID
from wire.tlog import MsgTable, TlogColumns, TlogRecord, mavlink

__all__ = [
    "WANTED_TYPES", "Series", "Event", "Vision", "FlightLog", "HoverPhase", "Disturbance",
    "Analysis", "extract", "extract_columns", "analyze", "geodetic_to_ned", "AXES", "SETTLE_BAND_M",
]

DEFAULT_SETTLE_S = 8.0  # the scenarios' settle_s (sim/scenario.py)
MIN_HOVER_S = 2.0
SETPOINT_TOL_M = 1e-3  # a setpoint change smaller than this is no step
STEP_MIN_M = 0.1  # a setpoint step plotted as Fig. 6 moves at least this far
DETECT_MIN_M = 0.05  # a disturbance moves the vehicle at least this far from its setpoint
DETECT_SIGMA = 6.0  # ... and at least this many robust sigmas of the hover error
ONSET_SIGMA = 1.5  # its onset is the last sample before within this many sigmas ...
ONSET_ACC_SIGMA = 3.0  # ... and then back while the acceleration is beyond these sigmas
ONSET_BACK_S = 1.0
CHATTER_S = 0.3  # samples outside the band this close together are one excursion
TRUTH_FUSION_WINDOW_S = 2.0
GAP_FACTOR = 3.0  # a vision gap is longer than this many nominal periods
CMD_ACK_WINDOW_S = 5.0
WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563

WANTED_TYPES = (
    "HEARTBEAT", "EXTENDED_SYS_STATE", "COMMAND_LONG", "COMMAND_INT", "COMMAND_ACK",
    "STATUSTEXT", "HOME_POSITION", "GPS_GLOBAL_ORIGIN", "HIL_STATE_QUATERNION",
    "LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_LOCAL_NED",
    "VISION_POSITION_ESTIMATE", "ODOMETRY", "NAMED_VALUE_FLOAT", "SCALED_PRESSURE",
    "DEBUG_VECT",
)
#: The vision messages, in the order of preference when a log holds both (``--vision-msg
#: both`` sends the same estimate in each): as :mod:`gcs_cli.vision_link`.
VISION_TYPES = ("VISION_POSITION_ESTIMATE", "ODOMETRY")

M = mavlink
CMD_TAKEOFF = M.MAV_CMD_NAV_TAKEOFF
CMD_LAND = M.MAV_CMD_NAV_LAND
CMD_RTL = M.MAV_CMD_NAV_RETURN_TO_LAUNCH
LANDED_ON_GROUND = M.MAV_LANDED_STATE_ON_GROUND
LANDED_IN_AIR = M.MAV_LANDED_STATE_IN_AIR
LANDED_TAKEOFF = M.MAV_LANDED_STATE_TAKEOFF
LANDED_LANDING = M.MAV_LANDED_STATE_LANDING
PX4_MAIN_AUTO, PX4_SUB_RTL, PX4_SUB_LAND = 4, 5, 6
APM_COPTER_RTL, APM_COPTER_LAND, APM_COPTER_SMART_RTL = 6, 9, 21


# -- data ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Series:
    """Samples on the boot clock: times [s] (N,) and values (N, K)."""

    t_s: np.ndarray
    v: np.ndarray

    def __len__(self) -> int:
        return int(self.t_s.size)

    def at(self, t_s: np.ndarray) -> np.ndarray:
        """Zero-order hold at times ``t_s`` (M,) -> (M, K); NaN before the first sample."""
        idx = np.searchsorted(self.t_s, t_s, side="right") - 1
        out = np.full((len(t_s), self.v.shape[1]), np.nan)
        ok = idx >= 0
        out[ok] = self.v[idx[ok]]
        return out

    def between(self, a_s: float, b_s: float) -> Series:
        """The samples with ``a_s <= t < b_s``."""
        m = (self.t_s >= a_s) & (self.t_s < b_s)
        return Series(self.t_s[m], self.v[m])


@dataclass(frozen=True)
class Event:
    """Something that happened at one time [s]: a command, a landed-state change, text."""

    t_s: float
    kind: str  # "command", "landed_state", "mode", "text"
    value: int = 0
    result: int = -1  # COMMAND_ACK result (-1: no answer in the log)
    text: str = ""


@dataclass(frozen=True)
class Vision:
    """Vision estimates (VISION_POSITION_ESTIMATE, or ODOMETRY when the log has no VPE):
    arrival time on the boot clock [s] (N,), the message's own stamp (``usec`` /
    ``time_usec``) [s] (N,), position [m] (N, 3), reset counter (N,) and the message name."""

    t_s: np.ndarray
    stamp_s: np.ndarray
    pos_m: np.ndarray
    reset_counter: np.ndarray
    source: str = "VISION_POSITION_ESTIMATE"


@dataclass(frozen=True)
class FlightLog:
    """Everything the analysis uses, extracted from one tlog (one vehicle)."""

    sysid: int
    compid: int
    clock_offset_s: float  # tlog record time [s] minus boot time [s]
    t_begin_s: float
    t_end_s: float
    truth: Series | None  # ground truth position NED [m] (N, 3)
    truth_vel: Series | None  # ground truth velocity NED [m/s] (N, 3)
    truth_origin: str  # what anchors the truth to the local frame
    position: Series | None  # LOCAL_POSITION_NED position [m] (N, 3)
    velocity: Series | None  # LOCAL_POSITION_NED velocity [m/s] (N, 3)
    setpoint: Series | None  # POSITION_TARGET_LOCAL_NED position [m] (N, 3), NaN = not set
    ref_vel: Series | None  # POSITION_TARGET_LOCAL_NED velocity [m/s] (N, 3)
    ref_acc: Series | None  # POSITION_TARGET_LOCAL_NED acceleration [m/s^2] (N, 3)
    vision: Vision | None
    named: dict[str, Series]  # NAMED_VALUE_FLOAT by name, (N, 1)
    pressure_hpa: Series | None  # SCALED_PRESSURE press_abs [hPa] (N, 1)
    events: tuple[Event, ...]
    setpoint_inputs_s: np.ndarray  # arrival times of commands and setpoints sent to it [s]
    # ground truth attitude, body FRD to NED [w, x, y, z] (N, 4) (HIL_STATE_QUATERNION)
    truth_q: Series | None = None
    # the camera's true centre on the body [m, FRD] (the simulator's DEBUG_VECT CAM_ARM;
    # None: not logged, the body's height is the camera's)
    camera_arm_frd_m: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class Disturbance:
    """One response to a disturbance (definitions of sitl/report.py from the onset)."""

    t_s: float  # detected onset, boot clock [s]
    t_from_hover_start_s: float
    axis: str
    sign: int
    peak_deviation_m: float
    max_deviation_m: dict[str, float]
    settle_time_s: float  # NaN: never settled inside the window
    overshoot_m: float
    overshoot_ratio: float
    window_s: tuple[float, float]
    excluded_s: tuple[float, float]  # left out of the hover RMS


@dataclass(frozen=True)
class HoverPhase:
    """One hover window and its errors."""

    start_s: float
    end_s: float
    began_by: str  # "takeoff", "setpoint_step", "log_start", "airborne"
    samples: int
    rms_m: dict[str, float]  # x, y, z, xy
    height_m: float
    mean_pos_m: tuple[float, float, float]
    disturbances: tuple[Disturbance, ...]


@dataclass(frozen=True)
class Analysis:
    """The result of :func:`analyze` (see :meth:`as_dict` for the JSON form)."""

    position_source: str  # "truth" | "estimate" | "none"
    reference: str  # "setpoint" | "hover_mean" | "none"
    settle_s: float
    phase_source: str
    takeoffs_s: tuple[float, ...]
    landings_s: tuple[float, ...]
    touchdowns_s: tuple[float, ...]
    phases: tuple[HoverPhase, ...]
    hover_rms_m: dict[str, float]
    hover_samples: int
    height_m: float
    err_t_s: np.ndarray = field(repr=False)  # error samples [s] (N,)
    err_m: np.ndarray = field(repr=False)  # position - reference [m] (N, 3), NaN outside
    hover_mask: np.ndarray = field(repr=False)  # (N,) bool
    steps_s: tuple[float, ...] = ()
    vision: dict[str, Any] = field(default_factory=dict)
    ekf: dict[str, Any] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    # the VSLAM frame's registration, truth minus vision [m, NED]; None: not registered
    frame_offset_m: tuple[float, float, float] | None = None

    @property
    def disturbances(self) -> list[Disturbance]:
        """All disturbances of all hover phases."""
        return [d for p in self.phases for d in p.disturbances]

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form (NaN becomes None)."""
        return _clean({
            "position_source": self.position_source,
            "reference": self.reference,
            "settle_s": self.settle_s,
            "phase_source": self.phase_source,
            "takeoffs_s": list(self.takeoffs_s),
            "landings_s": list(self.landings_s),
            "touchdowns_s": list(self.touchdowns_s),
            "table_i": {
                "hover_rms_m": self.hover_rms_m, "height_m": self.height_m,
                "samples": self.hover_samples,
                "hover_phase_s": [[p.start_s, p.end_s] for p in self.phases],
            },
            "hover_rms_m": self.hover_rms_m,
            "hover_samples": self.hover_samples,
            "phases": [{
                "start_s": p.start_s, "end_s": p.end_s, "began_by": p.began_by,
                "samples": p.samples, "rms_m": p.rms_m, "height_m": p.height_m,
                "mean_pos_m": list(p.mean_pos_m),
            } for p in self.phases],
            "disturbances": [{
                "t_s": d.t_s, "t_from_hover_start_s": d.t_from_hover_start_s,
                "axis": d.axis, "peak_deviation_m": d.peak_deviation_m,
                "max_deviation_m": d.max_deviation_m, "settle_time_s": d.settle_time_s,
                "overshoot_m": d.overshoot_m, "overshoot_ratio": d.overshoot_ratio,
                "window_s": list(d.window_s), "excluded_s": list(d.excluded_s),
            } for d in self.disturbances],
            "setpoint_steps_s": list(self.steps_s),
            "frame_offset_m": (list(self.frame_offset_m) if self.frame_offset_m is not None
                               else None),
            "vision": self.vision,
            "ekf": self.ekf,
            "notes": list(self.notes),
        })


def _clean(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (float, np.floating)):
        f = float(x)
        return f if math.isfinite(f) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


# -- geometry -----------------------------------------------------------------------------
def geodetic_to_ned(lat_deg: np.ndarray, lon_deg: np.ndarray, alt_m: np.ndarray,
                    lat0_deg: float, lon0_deg: float, alt0_m: float) -> np.ndarray:
    """WGS84 latitude/longitude [deg] and altitude [m] to local NED [m] (N, 3) at an origin.

    Tangent-plane approximation with the ellipsoid's radii of curvature at the origin
    (error well below 1 mm within 1 km).
    """
    e2 = WGS84_F * (2.0 - WGS84_F)
    s = math.sin(math.radians(lat0_deg))
    w = 1.0 - e2 * s * s
    r_meridian_m = WGS84_A_M * (1.0 - e2) / w ** 1.5
    r_normal_m = WGS84_A_M / math.sqrt(w)
    n = np.radians(np.asarray(lat_deg, float) - lat0_deg) * r_meridian_m
    e = (np.radians(np.asarray(lon_deg, float) - lon0_deg) * r_normal_m
         * math.cos(math.radians(lat0_deg)))
    d = -(np.asarray(alt_m, float) - alt0_m)
    return np.stack([n, e, d], axis=1)


def _fuse_position(t_s: np.ndarray, pos_m: np.ndarray, vel_mps: np.ndarray,
                   window_s: float) -> np.ndarray:
    """Quantised position fused with integrated velocity (per contiguous run of samples).

    The integral of the velocity carries the fast motion; the moving average (over
    ``window_s``) of the difference to the quantised position carries the rest.
    """
    out = pos_m.copy()
    if len(t_s) < 3:
        return out
    dt = np.diff(t_s)
    nominal = float(np.median(dt))
    cuts = np.nonzero(dt > 5.0 * nominal)[0] + 1
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(t_s)], strict=True):
        if b - a < 3:
            continue
        tt, pp, vv = t_s[a:b], pos_m[a:b], vel_mps[a:b]
        pv = np.zeros_like(pp)
        pv[1:] = np.cumsum(0.5 * (vv[1:] + vv[:-1]) * np.diff(tt)[:, None], axis=0)
        n = b - a
        k = min(max(1, int(round(window_s / nominal))) | 1, n if n % 2 else n - 1)
        off = pp - pv
        ker = np.ones(k) / k
        sm = np.stack([np.convolve(np.pad(off[:, i], (k // 2, k // 2), mode="edge"), ker,
                                   mode="valid") for i in range(pp.shape[1])], axis=1)
        out[a:b] = pv + sm
    return out


# -- extraction ---------------------------------------------------------------------------
Rows = list[tuple[float, ...]] | np.ndarray  # one row per sample, time first


def _series(rows: Rows, k: int) -> Series | None:
    if len(rows) == 0:
        return None
    a = np.array(rows, dtype=float).reshape(-1, k + 1)
    order = np.argsort(a[:, 0], kind="stable")
    a = a[order]
    # Drop exact repeats (one message logged once per link).
    keep = np.ones(len(a), bool)
    same_t = a[1:, 0] == a[:-1, 0]
    same_v = np.all((a[1:, 1:] == a[:-1, 1:]) | (np.isnan(a[1:, 1:]) & np.isnan(a[:-1, 1:])),
                    axis=1)
    keep[1:] = ~(same_t & same_v)
    a = a[keep]
    return Series(a[:, 0], a[:, 1:])


def _vehicle(records: list[TlogRecord]) -> tuple[int, int]:
    votes: dict[tuple[int, int], int] = {}
    for r in records:
        m = r.msg
        t = m.get_type()
        if t == "HEARTBEAT" and m.autopilot != M.MAV_AUTOPILOT_INVALID and m.type != M.MAV_TYPE_GCS:
            key = (m.get_srcSystem(), m.get_srcComponent())
            votes[key] = votes.get(key, 0) + 1
    if not votes:
        for r in records:
            if (r.msg.get_type() in ("LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED")
                    and r.msg.get_srcComponent() != SIM_COMPID):  # the sim's truth is not it
                key = (r.msg.get_srcSystem(), r.msg.get_srcComponent())
                votes[key] = votes.get(key, 0) + 1
    if not votes:
        return 1, 1
    return max(votes.items(), key=lambda kv: kv[1])[0]


def _landing_mode(autopilot: int, custom_mode: int) -> bool:
    """PX4 AUTO.LAND / AUTO.RTL, ArduPilot copter LAND / RTL / SMART_RTL."""
    if autopilot == M.MAV_AUTOPILOT_PX4:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        return main == PX4_MAIN_AUTO and sub in (PX4_SUB_LAND, PX4_SUB_RTL)
    if autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return custom_mode in (APM_COPTER_RTL, APM_COPTER_LAND, APM_COPTER_SMART_RTL)
    return False


#: The messages :func:`extract_columns` reads record by record (low rates: events, home);
#: the others are taken from the columns at once.
LOW_RATE_TYPES = ("HEARTBEAT", "EXTENDED_SYS_STATE", "COMMAND_LONG", "COMMAND_INT",
                  "COMMAND_ACK", "STATUSTEXT", "HOME_POSITION", "GPS_GLOBAL_ORIGIN",
                  "SET_POSITION_TARGET_LOCAL_NED")
def _low_rate(recs: Iterable[TlogRecord], sysid: int, compid: int, off_us: int
              ) -> tuple[list[Event], list[float], tuple[float, ...] | None,
                         tuple[float, ...] | None, list[tuple[float, int, int]],
                         list[tuple[float, int]]]:
    """Events, setpoint inputs, home, origin, acks and commands from the records of
    :data:`LOW_RATE_TYPES` (others are passed over)."""
    events: list[Event] = []
    inputs: list[float] = []
    home: tuple[float, ...] | None = None
    origin: tuple[float, ...] | None = None
    acks: list[tuple[float, int, int]] = []
    cmds: list[tuple[float, int]] = []
    last_landed: int | None = None
    last_mode: int | None = None
    for r in recs:
        m = r.msg
        t = m.get_type()
        src_sys, src_comp = m.get_srcSystem(), m.get_srcComponent()
        arr_s = (r.time_usec - off_us) * 1e-6
        own = src_sys == sysid and src_comp == compid
        if t == "HOME_POSITION" and own:
            home = (m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3, m.x, m.y, m.z)
        elif t == "GPS_GLOBAL_ORIGIN" and src_sys == sysid:
            origin = (m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)
        elif t in ("COMMAND_LONG", "COMMAND_INT") and m.target_system in (sysid, 0) \
                and not own:
            cmds.append((arr_s, int(m.command)))
            inputs.append(arr_s)
        elif t == "SET_POSITION_TARGET_LOCAL_NED" and m.target_system in (sysid, 0):
            inputs.append(arr_s)
        elif t == "COMMAND_ACK" and own:
            acks.append((arr_s, int(m.command), int(m.result)))
        elif t == "EXTENDED_SYS_STATE" and own:
            if m.landed_state != last_landed:
                events.append(Event(arr_s, "landed_state", int(m.landed_state)))
                last_landed = int(m.landed_state)
        elif t == "HEARTBEAT" and own:
            if m.custom_mode != last_mode:
                events.append(Event(arr_s, "mode", int(m.custom_mode),
                                    text="land" if _landing_mode(m.autopilot, m.custom_mode)
                                    else ""))
                last_mode = int(m.custom_mode)
        elif t == "STATUSTEXT" and own:
            txt = m.text.rstrip("\x00") if isinstance(m.text, str) else str(m.text)
            events.append(Event(arr_s, "text", int(m.severity), text=txt))
    return events, inputs, home, origin, acks, cmds


def extract(records: Iterable[TlogRecord]) -> FlightLog:
    """Pick the vehicle (the autopilot's HEARTBEAT) and build its series on its boot clock.

    The reference: one pymavlink message per record. :func:`extract_columns` builds the
    same :class:`FlightLog` from a :class:`wire.tlog.TlogColumns` without (the fast path
    of ``gcs log analyze``)."""
    recs = list(records)
    sysid, compid = _vehicle(recs)
    offsets: list[float] = []
    for r in recs:
        m = r.msg
        if (m.get_srcSystem() == sysid and m.get_srcComponent() == compid
                and m.get_type() in ("LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED",
                                     "SCALED_PRESSURE")):
            offsets.append(r.time_usec - m.time_boot_ms * 1000)
    if offsets:
        off_us = int(np.median(offsets))
    else:
        off_us = recs[0].time_usec if recs else 0
    lpos: list[tuple[float, ...]] = []
    lvel: list[tuple[float, ...]] = []
    sp: list[tuple[float, ...]] = []
    rv: list[tuple[float, ...]] = []
    ra: list[tuple[float, ...]] = []
    hil: list[tuple[float, ...]] = []
    vis: list[tuple[float, ...]] = []
    odo: list[tuple[float, ...]] = []
    named: dict[str, list[tuple[float, ...]]] = {}
    press: list[tuple[float, ...]] = []
    sim_lp: list[tuple[float, ...]] = []
    arm: tuple[float, float, float] | None = None
    for r in recs:
        m = r.msg
        t = m.get_type()
        src_sys, src_comp = m.get_srcSystem(), m.get_srcComponent()
        arr_s = (r.time_usec - off_us) * 1e-6
        own = src_sys == sysid and src_comp == compid
        sim = src_sys == sysid and src_comp == SIM_COMPID
        if t == "LOCAL_POSITION_NED" and sim and not own:
            sim_lp.append((m.time_boot_ms * 1e-3, m.x, m.y, m.z, m.vx, m.vy, m.vz))
        elif t == "DEBUG_VECT" and sim and m.name.rstrip("\x00") == CAMERA_ARM_NAME:
            arm = (float(m.x), float(m.y), float(m.z))
        elif t == "LOCAL_POSITION_NED" and own:
            tb = m.time_boot_ms * 1e-3
            lpos.append((tb, m.x, m.y, m.z))
            lvel.append((tb, m.vx, m.vy, m.vz))
        elif t == "POSITION_TARGET_LOCAL_NED" and own:
            tb = m.time_boot_ms * 1e-3
            sp.append((tb, m.x, m.y, m.z))
            rv.append((tb, m.vx, m.vy, m.vz))
            ra.append((tb, m.afx, m.afy, m.afz))
        elif t == "HIL_STATE_QUATERNION":
            hil.append((arr_s, m.time_usec * 1e-6, m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3,
                        m.vx * 0.01, m.vy * 0.01, m.vz * 0.01, *m.attitude_quaternion))
        elif t == "VISION_POSITION_ESTIMATE" and src_sys == sysid:
            vis.append((arr_s, m.usec * 1e-6, m.x, m.y, m.z, float(m.reset_counter)))
        elif t == "ODOMETRY" and src_sys == sysid and not own:
            # the companion's (or any vision source's); not an autopilot's own estimate
            odo.append((arr_s, m.time_usec * 1e-6, m.x, m.y, m.z, float(m.reset_counter)))
        elif t == "NAMED_VALUE_FLOAT" and src_sys == sysid:
            name = m.name.rstrip("\x00") if isinstance(m.name, str) else str(m.name)
            named.setdefault(name, []).append((m.time_boot_ms * 1e-3, m.value))
        elif t == "SCALED_PRESSURE" and own:
            press.append((m.time_boot_ms * 1e-3, m.press_abs))
    low = _low_rate(recs, sysid, compid, off_us)
    rec_s = np.array([(r.time_usec - off_us) * 1e-6 for r in recs] or [0.0])
    return _flight_log(sysid, compid, off_us, lpos, lvel, sp, rv, ra, hil, vis, odo, named,
                       press, low, rec_s, SimTruth(sim_lp, arm))


def _column_vehicle(cols: TlogColumns) -> tuple[int, int]:
    hb = list(cols.records(["HEARTBEAT"]))
    if any(r.msg.autopilot != M.MAV_AUTOPILOT_INVALID and r.msg.type != M.MAV_TYPE_GCS
           for r in hb):
        return _vehicle(hb)
    return _vehicle(list(cols.records(["LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED"])))


def extract_columns(cols: TlogColumns) -> FlightLog:
    """:func:`extract` of a tlog read into columns (:func:`wire.tlog.read_tlog_columns`):
    the same :class:`FlightLog`, the per-sample series taken from the arrays at once."""
    sysid, compid = _column_vehicle(cols)
    f8 = np.float64

    def own(t: MsgTable) -> np.ndarray:
        return (t.src_system == sysid) & (t.src_component == compid)

    offsets: list[np.ndarray] = []
    for name in ("LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED", "SCALED_PRESSURE"):
        tab = cols.get(name)
        if tab is not None:
            m = own(tab)
            offsets.append(tab.time_usec[m] - tab["time_boot_ms"][m].astype(np.int64) * 1000)
    off_all = np.concatenate(offsets) if offsets else np.zeros(0, np.int64)
    tabs = [t for t in cols.tables.values() if len(t)]
    if off_all.size:
        off_us = int(np.median(off_all))
    elif tabs:
        first = min(tabs, key=lambda t: int(t.index[0]))
        off_us = int(first.time_usec[0])
    else:
        off_us = 0
    empty = np.zeros((0, 4))
    lpos = lvel = sp = rv = ra = empty
    tab = cols.get("LOCAL_POSITION_NED")
    if tab is not None:
        m = own(tab)
        tb = tab["time_boot_ms"][m].astype(f8) * 1e-3
        lpos = np.column_stack([tb] + [tab[k][m].astype(f8) for k in ("x", "y", "z")])
        lvel = np.column_stack([tb] + [tab[k][m].astype(f8) for k in ("vx", "vy", "vz")])
    tab = cols.get("POSITION_TARGET_LOCAL_NED")
    if tab is not None:
        m = own(tab)
        tb = tab["time_boot_ms"][m].astype(f8) * 1e-3
        sp = np.column_stack([tb] + [tab[k][m].astype(f8) for k in ("x", "y", "z")])
        rv = np.column_stack([tb] + [tab[k][m].astype(f8) for k in ("vx", "vy", "vz")])
        ra = np.column_stack([tb] + [tab[k][m].astype(f8) for k in ("afx", "afy", "afz")])
    hil: Rows = np.zeros((0, 12))
    tab = cols.get("HIL_STATE_QUATERNION")
    if tab is not None:
        hil = np.column_stack([
            (tab.time_usec - off_us) * 1e-6, tab["time_usec"].astype(f8) * 1e-6,
            tab["lat"].astype(f8) * 1e-7, tab["lon"].astype(f8) * 1e-7,
            tab["alt"].astype(f8) * 1e-3, tab["vx"].astype(f8) * 0.01,
            tab["vy"].astype(f8) * 0.01, tab["vz"].astype(f8) * 0.01,
            tab["attitude_quaternion"].astype(f8).reshape(-1, 4)])
    sim_lp: Rows = np.zeros((0, 7))
    tab = cols.get("LOCAL_POSITION_NED")
    if tab is not None and compid != SIM_COMPID:
        m = (tab.src_system == sysid) & (tab.src_component == SIM_COMPID)
        sim_lp = np.column_stack([tab["time_boot_ms"][m].astype(f8) * 1e-3] + [
            tab[k][m].astype(f8) for k in ("x", "y", "z", "vx", "vy", "vz")])
    arm: tuple[float, float, float] | None = None
    tab = cols.get("DEBUG_VECT")
    if tab is not None:
        m = ((tab.src_system == sysid) & (tab.src_component == SIM_COMPID)
             & (tab["name"] == CAMERA_ARM_NAME.encode()))
        if m.any():
            k = int(np.nonzero(m)[0][-1])
            arm = (float(tab["x"][k]), float(tab["y"][k]), float(tab["z"][k]))

    def vision_rows(name: str, stamp: str, m: np.ndarray | None) -> Rows:
        t = cols.get(name)
        if t is None:
            return np.zeros((0, 6))
        k = (t.src_system == sysid) if m is None else m
        return np.column_stack([
            (t.time_usec[k] - off_us) * 1e-6, t[stamp][k].astype(f8) * 1e-6,
            t["x"][k].astype(f8), t["y"][k].astype(f8), t["z"][k].astype(f8),
            t["reset_counter"][k].astype(f8)])

    vis = vision_rows("VISION_POSITION_ESTIMATE", "usec", None)
    odo_t = cols.get("ODOMETRY")
    odo = vision_rows("ODOMETRY", "time_usec", None if odo_t is None else
                      (odo_t.src_system == sysid) & ~own(odo_t))
    named: dict[str, Rows] = {}
    tab = cols.get("NAMED_VALUE_FLOAT")
    if tab is not None:
        m = tab.src_system == sysid
        raw = tab["name"][m]
        tb = tab["time_boot_ms"][m].astype(f8) * 1e-3
        val = tab["value"][m].astype(f8)
        uniq, inv = np.unique(raw, return_inverse=True)
        cls = mavlink.mavlink_map[tab.msg_id]
        # each name as pymavlink's message class decodes it, in the order first seen
        dec = np.array([cls(0, bytes(u), 0.0).name.rstrip("\x00") for u in uniq.tolist()]
                       or [""], dtype=object)[inv.reshape(-1)]
        seen: list[str] = list(dict.fromkeys(dec.tolist()))
        for nm in seen:
            k = dec == nm
            named[nm] = np.column_stack([tb[k], val[k]])
    press: Rows = np.zeros((0, 2))
    tab = cols.get("SCALED_PRESSURE")
    if tab is not None:
        m = own(tab)
        press = np.column_stack([tab["time_boot_ms"][m].astype(f8) * 1e-3,
                                 tab["press_abs"][m].astype(f8)])
    low = _low_rate(cols.records(LOW_RATE_TYPES), sysid, compid, off_us)
    rec_s = (np.concatenate([t.time_usec for t in tabs]) - off_us) * 1e-6 if tabs \
        else np.array([0.0])
    return _flight_log(sysid, compid, off_us, lpos, lvel, sp, rv, ra, hil, vis, odo, named,
                       press, low, rec_s, SimTruth(sim_lp, arm))


@dataclass(frozen=True)
class SimTruth:
    """What the simulator's own truth frames gave (:mod:`wire.sim_truth`): its float
    LOCAL_POSITION_NED rows ``(t_s, x, y, z, vx, vy, vz)`` and the camera's true lever arm
    [m, FRD] (None: not in the log)."""

    local: Rows
    camera_arm_frd_m: tuple[float, float, float] | None


def _flight_log(sysid: int, compid: int, off_us: int, lpos: Rows, lvel: Rows, sp: Rows,
                rv: Rows, ra: Rows, hil: Rows, vis: Rows, odo: Rows,
                named: dict[str, Any], press: Rows,
                low: tuple[list[Event], list[float], tuple[float, ...] | None,
                           tuple[float, ...] | None, list[tuple[float, int, int]],
                           list[tuple[float, int]]],
                rec_s: np.ndarray, sim: SimTruth | None = None) -> FlightLog:
    """The :class:`FlightLog` from the rows of each series (lists of tuples or arrays).
    The truth is the simulator's float LOCAL_POSITION_NED where the log has it, else
    HIL_STATE_QUATERNION's quantised position (see the module docstring)."""
    events, inputs, home, origin, acks, cmds = low
    off = off_us * 1e-6
    for tc, cmd in cmds:
        res = next((a[2] for a in acks if a[1] == cmd and tc - 1e-6 <= a[0] <= tc
                    + CMD_ACK_WINDOW_S), -1)
        events.append(Event(tc, "command", cmd, res))
    events.sort(key=lambda e: e.t_s)

    truth = truth_vel = truth_q = None
    truth_origin = "none"
    if len(hil):
        h = np.array(hil, dtype=float)
        arr, stamp = h[:, 0], h[:, 1]
        # The message's own time when it is on the boot clock, else its arrival.
        t_h = stamp if abs(float(np.median(stamp - arr))) < 1.0 else arr
        order = np.argsort(t_h, kind="stable")
        h, t_h = h[order], t_h[order]
        _, first = np.unique(t_h, return_index=True)
        h, t_h = h[first], t_h[first]
        truth_q = Series(t_h, h[:, 8:12])
    if sim is not None and len(sim.local):
        # the simulator's float truth: no quantised position to convert and fuse
        a = np.array(sim.local, dtype=float)
        order = np.argsort(a[:, 0], kind="stable")
        _, first = np.unique(a[order, 0], return_index=True)
        a = a[order][first]
        truth = Series(a[:, 0], a[:, 1:4])
        truth_vel = Series(a[:, 0], a[:, 4:7])
        truth_origin = (f"the simulator's LOCAL_POSITION_NED (component {SIM_COMPID}, "
                        "float; the world's local frame)")
    elif len(hil):
        if home is not None:
            o_lat, o_lon, o_alt = home[0], home[1], home[2]
            shift = np.array([home[3], home[4], home[5]])
            truth_origin = "HOME_POSITION"
        elif origin is not None:
            o_lat, o_lon, o_alt = origin
            shift = np.zeros(3)
            truth_origin = "GPS_GLOBAL_ORIGIN"
        else:
            o_lat, o_lon, o_alt = h[0, 2], h[0, 3], h[0, 4]
            shift = np.zeros(3)
            truth_origin = "first HIL_STATE_QUATERNION"
        ned = geodetic_to_ned(h[:, 2], h[:, 3], h[:, 4], o_lat, o_lon, o_alt) + shift
        vel = h[:, 5:8]
        fused = _fuse_position(t_h, ned[:, :2], vel[:, :2], TRUTH_FUSION_WINDOW_S)
        # Keep the fusion only where the velocity explains the position (a log whose
        # velocity fields are empty would otherwise be smoothed into a wrong trajectory).
        # Quantisation alone leaves an RMS difference of step / sqrt(12).
        step_m = math.radians(1e-7) * WGS84_A_M
        if float(np.sqrt(np.mean((fused - ned[:, :2]) ** 2))) < step_m:
            ned[:, :2] = fused
            truth_origin += ", fused with velocity"
        truth = Series(t_h, ned)
        truth_vel = Series(t_h, vel)

    vision = None
    rows, source = (vis, VISION_TYPES[0]) if len(vis) else (odo, VISION_TYPES[1])
    if len(rows):
        a = np.array(rows, dtype=float)
        a = a[np.argsort(a[:, 0], kind="stable")]
        _, first = np.unique(a[:, 1], return_index=True)
        a = a[np.sort(first)]
        vision = Vision(a[:, 0], a[:, 1], a[:, 2:5], a[:, 5], source)

    times = [s.t_s for s in (_series(lpos, 3), _series(sp, 3)) if s is not None]
    if truth is not None:
        times.append(truth.t_s)
    all_t = np.concatenate(times) if times else rec_s
    return FlightLog(
        sysid=sysid, compid=compid, clock_offset_s=off,
        t_begin_s=float(all_t.min()), t_end_s=float(all_t.max()),
        truth=truth, truth_vel=truth_vel, truth_origin=truth_origin,
        position=_series(lpos, 3), velocity=_series(lvel, 3),
        setpoint=_series(sp, 3), ref_vel=_series(rv, 3), ref_acc=_series(ra, 3),
        vision=vision,
        named={k: s for k, v in named.items() if (s := _series(v, 1)) is not None},
        pressure_hpa=_series(press, 1),
        events=tuple(events),
        setpoint_inputs_s=np.array(sorted(inputs)),
        truth_q=truth_q,
        camera_arm_frd_m=sim.camera_arm_frd_m if sim is not None else None,
    )


# -- phases -------------------------------------------------------------------------------
def _accepted(e: Event) -> bool:
    return e.result in (-1, M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_IN_PROGRESS)


def _airborne(log: FlightLog, pos: Series | None) -> tuple[str, list[tuple[float, float]],
                                                          list[float], list[float],
                                                          list[float]]:
    """Airborne intervals [s] and where they came from; take-off, land, touchdown times.

    Sources, first found wins: accepted take-off/land/RTL commands; EXTENDED_SYS_STATE's
    landed state; the height rising 0.3 m above its lowest; else the whole log.
    """
    t0, t1 = log.t_begin_s, log.t_end_s + 1e-6  # the last sample is inside
    cmds = [e for e in log.events if e.kind == "command" and _accepted(e)]
    tk = [e.t_s for e in cmds if e.value == CMD_TAKEOFF]
    ld = [e.t_s for e in cmds if e.value in (CMD_LAND, CMD_RTL)]
    ls = [e for e in log.events if e.kind == "landed_state" and e.value != 0]
    flying = (LANDED_TAKEOFF, LANDED_IN_AIR, LANDED_LANDING)
    touch = [e.t_s for i, e in enumerate(ls) if e.value == LANDED_ON_GROUND and i > 0]
    starts_in_air = False
    if tk or ld:
        src = "commands"
        starts_in_air = bool(ld) and (not tk or min(ld) < min(tk))
    elif ls:
        src = "landed_state"
        prev: int | None = None
        for e in ls:
            if e.value in (LANDED_TAKEOFF, LANDED_IN_AIR) and prev in (None, LANDED_ON_GROUND):
                if prev is None:
                    starts_in_air = True
                else:
                    tk.append(e.t_s)
            elif e.value == LANDED_LANDING and prev != LANDED_LANDING:
                if prev is None:
                    starts_in_air = True
                ld.append(e.t_s)
            elif e.value == LANDED_ON_GROUND and prev in (LANDED_TAKEOFF, LANDED_IN_AIR):
                ld.append(e.t_s)
            prev = e.value
        starts_in_air = starts_in_air or ls[0].value in flying
    elif pos is not None and len(pos) > 10:
        h = -pos.v[:, 2]
        up = h > float(np.percentile(h, 2)) + 0.3
        if up.any() and not up.all():
            src = "height"
            edges = np.diff(up.astype(int))
            tk = [float(pos.t_s[i + 1]) for i in np.nonzero(edges == 1)[0]]
            ld = [float(pos.t_s[i + 1]) for i in np.nonzero(edges == -1)[0]]
            starts_in_air = bool(up[0])
        else:
            src = "whole_log"
    else:
        src = "whole_log"
    if src == "whole_log":
        return src, [(t0, t1)], [], [], sorted(touch)
    # A switch to a landing mode (a pilot's or a failsafe's) ends the flight too.
    prev_land = False
    for e in (e for e in log.events if e.kind == "mode"):
        is_land = e.text == "land"
        if is_land and not prev_land and not any(0.0 <= e.t_s - x <= 2.0 for x in ld):
            ld.append(e.t_s)
        prev_land = is_land
    starts = sorted(tk)
    if starts_in_air:
        starts = [t0, *starts]
    intervals: list[tuple[float, float]] = []
    for i, a in enumerate(starts):
        nxt = starts[i + 1] if i + 1 < len(starts) else t1
        ends = [x for x in ld if a < x <= nxt]
        intervals.append((a, min(ends) if ends else nxt))
    return src, intervals, sorted(tk), sorted(ld), sorted(touch)


def _segments(log: FlightLog, air: list[tuple[float, float]], takeoffs: list[float],
              settle_s: float) -> tuple[list[tuple[float, float, str]], list[float]]:
    """Hover windows (start, end, began_by) inside the airborne intervals; step times."""
    out: list[tuple[float, float, str]] = []
    steps: list[float] = []
    sp = log.setpoint
    for a, b in air:
        began = "takeoff" if any(abs(a - t) < 1e-9 for t in takeoffs) else "log_start"
        if a <= log.t_begin_s + 1e-9 and began != "takeoff":
            began = "log_start"
        bounds: list[tuple[float, str]] = [(a, began)]
        if sp is not None and len(sp) > 1:
            v = sp.v
            nan = np.isnan(v).any(axis=1)
            diff = np.abs(np.nan_to_num(v[1:]) - np.nan_to_num(v[:-1])).max(axis=1)
            change = (diff > SETPOINT_TOL_M) | (nan[1:] != nan[:-1])
            for i in np.nonzero(change)[0]:
                t_prev, t_new = float(sp.t_s[i]), float(sp.t_s[i + 1])
                if not (nan[i] or nan[i + 1]) and diff[i] >= STEP_MIN_M:
                    steps.append(t_new)
                if not a < t_new < b:
                    continue
                # The step was caused by the latest command or setpoint received since the
                # previous sample (the take-off command for the take-off step).
                inp = log.setpoint_inputs_s
                k = inp[(inp > t_prev) & (inp <= t_new)]
                ts = float(k[-1]) if k.size else t_new
                if ts - a < 1.0 and bounds[-1][1] == "takeoff":
                    continue  # the take-off's own setpoint step
                bounds.append((ts, "setpoint_step"))
        bounds.append((b, "end"))
        for (s, why), (e, _) in zip(bounds[:-1], bounds[1:], strict=True):
            if sp is not None and len(sp):
                mid = sp.at(np.array([min(e - 1e-6, s + settle_s + 1e-6)]))[0]
                if np.isnan(mid).any():
                    continue  # no setpoint: not a position hold
            hs = s if why == "log_start" else s + settle_s
            if e - hs >= MIN_HOVER_S:
                out.append((hs, e, why))
    return out, sorted(set(steps))


def _disturbances(t: np.ndarray, err: np.ndarray, a_s: float, b_s: float
                  ) -> list[tuple[float, float, int]]:
    """Onset, force end estimate and axis of each excursion inside [a_s, b_s)."""
    m = (t >= a_s) & (t < b_s) & np.isfinite(err).all(axis=1)
    if m.sum() < 10:
        return []
    tt, ee = t[m], err[m]
    med = np.median(ee, axis=0)
    sig = 1.4826 * np.median(np.abs(ee - med), axis=0)
    thr = np.maximum(DETECT_MIN_M, DETECT_SIGMA * sig)
    dev = np.abs(ee - med) / thr  # > 1: outside
    out_any = (dev > 1.0).any(axis=1)
    if not out_any.any():
        return []
    idx = np.nonzero(out_any)[0]
    # Runs of samples outside the band, each with the axis and sign of its largest excursion.
    spans: list[list[int]] = [[int(idx[0]), int(idx[0])]]
    for i in idx[1:]:
        if tt[i] - tt[spans[-1][1]] <= CHATTER_S:  # one excursion chattering at the band
            spans[-1][1] = int(i)
        else:
            spans.append([int(i), int(i)])
    runs: list[tuple[int, int, int, int]] = []  # first, last sample, axis, sign
    for i0, i1 in spans:
        seg = dev[i0:i1 + 1]
        k, ax = np.unravel_index(int(np.argmax(seg)), seg.shape)
        runs.append((i0, i1, int(ax), 1 if ee[i0 + k, ax] >= med[ax] else -1))
    # The return swing of a held force (its release) is the same disturbance: a run on the
    # same axis, of the other sign, less than RECOVERY_S after the last one.
    groups: list[list[tuple[int, int, int, int]]] = [[runs[0]]]
    for r in runs[1:]:
        last = groups[-1][-1]
        if (tt[r[0]] - tt[last[1]] < RECOVERY_S and r[2] == groups[-1][0][2]
                and r[3] != last[3]):
            groups[-1].append(r)
        else:
            groups.append([r])
    # Acceleration (backward second difference) of the error: a push shows there first.
    acc = np.zeros_like(ee)
    dt2 = np.diff(tt)[1:, None] * np.diff(tt)[:-1, None]
    acc[2:] = (ee[2:] - 2.0 * ee[1:-1] + ee[:-2]) / np.where(dt2 > 0, dt2, np.inf)
    acc_med = np.median(acc, axis=0)
    acc_sig = 1.4826 * np.median(np.abs(acc - acc_med), axis=0)
    out: list[tuple[float, float, int]] = []
    for g in groups:
        axis = g[0][2]
        quiet = np.abs(ee[:, axis] - med[axis]) <= max(ONSET_SIGMA * sig[axis], 1e-4)
        calm = np.abs(acc[:, axis] - acc_med[axis]) <= ONSET_ACC_SIGMA * acc_sig[axis]

        def onset_before(i: int, q: np.ndarray = quiet, c: np.ndarray = calm) -> int:
            # The last sample within the hover jitter, then back over the samples whose
            # acceleration is already out of the ordinary (at most ONSET_BACK_S).
            jq = np.nonzero(q[:i])[0]
            j = int(jq[-1]) if jq.size else 0
            while j > 0 and not c[j] and tt[i] - tt[j - 1] <= ONSET_BACK_S:
                j -= 1
            return j

        onset = float(tt[onset_before(g[0][0])])
        force_end = max(onset, float(tt[onset_before(g[-1][0])])) if len(g) > 1 else onset
        out.append((onset, force_end, axis))
    return out


# -- vision and EKF -----------------------------------------------------------------------
def _vision(log: FlightLog) -> dict[str, Any]:
    v = log.vision
    out: dict[str, Any] = {"present": v is not None}
    if v is not None:
        out["source"] = v.source
    if v is not None and len(v.t_s) >= 2:
        dt = np.diff(v.t_s)
        period = float(np.median(dt))
        span = float(v.t_s[-1] - v.t_s[0])
        thr = GAP_FACTOR * period
        gi = np.nonzero(dt > thr)[0]
        out.update({
            "count": int(len(v.t_s)),
            "rate_hz": (len(v.t_s) - 1) / span if span > 0 else float("nan"),
            "period_s": period,
            "gaps": {"threshold_s": thr, "count": int(gi.size),
                     "longest_s": float(dt[gi].max()) if gi.size else 0.0,
                     "list_s": [[float(v.t_s[i]), float(dt[i])] for i in gi[:50]]},
        })
        delay = v.t_s - v.stamp_s
        med = float(np.median(delay))
        if -0.5 < med < 10.0:
            out["delay_ms"] = {"median": med * 1e3, "mean": float(delay.mean()) * 1e3,
                               "p95": float(np.percentile(delay, 95)) * 1e3,
                               "min": float(delay.min()) * 1e3, "max": float(delay.max()) * 1e3,
                               "jitter_std": float(np.std(delay)) * 1e3}
        else:
            out["delay_ms"] = None
            out["delay_note"] = ("the message stamps are not on the autopilot's clock "
                                 f"(median difference {med:.1f} s)")
        rc = v.reset_counter
        ch = np.nonzero(np.diff(rc) != 0)[0] + 1
        out["resets"] = {"count": int(ch.size), "t_s": [float(v.t_s[i]) for i in ch],
                         "final_counter": int(rc[-1])}
    st = log.named.get("VS_STATE")
    if st is not None:
        s = np.round(st.v[:, 0]).astype(int)
        lost_in = np.nonzero((s[1:] == 3) & (s[:-1] != 3))[0] + 1
        if s[0] == 3:
            lost_in = np.r_[0, lost_in]
        lost_time = 0.0
        for i in lost_in:
            back = np.nonzero(s[i:] != 3)[0]
            end = st.t_s[i + back[0]] if back.size else st.t_s[-1]
            lost_time += float(end - st.t_s[i])
        out["tracking"] = {"losses": int(lost_in.size),
                           "lost_t_s": [float(st.t_s[i]) for i in lost_in],
                           "lost_time_s": lost_time,
                           "final_state": int(s[-1])}
    q = log.named.get("VS_QUAL")
    if q is not None and len(q) > 1:
        qs = np.round(q.v[:, 0]).astype(int)
        dt = np.diff(q.t_s)
        out["quality_time_s"] = {name: float(dt[qs[:-1] == code].sum())
                                 for name, code in (("good", 0), ("poor", 1), ("lost", 2))}
        if "tracking" not in out:
            lost_in = np.nonzero((qs[1:] == 2) & (qs[:-1] != 2))[0] + 1
            out["tracking"] = {"losses": int(lost_in.size),
                               "lost_t_s": [float(q.t_s[i]) for i in lost_in],
                               "lost_time_s": out["quality_time_s"]["lost"]}
    r = log.named.get("VS_RESETS")
    if r is not None:
        ch = np.nonzero(np.diff(r.v[:, 0]) != 0)[0] + 1
        out["vs_resets"] = {"count": int(ch.size), "t_s": [float(r.t_s[i]) for i in ch]}
    return out


def _ekf(log: FlightLog, windows: list[tuple[float, float, str]]) -> dict[str, Any]:
    """The scale EKF's NAMED_VALUE_FLOATs: final values, convergence and the scale error
    over the hover ``windows`` (start [s], end [s], began_by) (see the module docstring)."""
    names = {"EKF_SCALE": "scale", "EKF_SVAR": "scale_var", "EKF_BIAS": "bias_m",
             "EKF_BVAR": "bias_var_m2", "EKF_HGT": "height_m", "EKF_CONV": "converged"}
    have = {k: log.named[k] for k in names if k in log.named}
    out: dict[str, Any] = {"present": bool(have)}
    if not have:
        return out
    out["final"] = {names[k]: float(s.v[-1, 0]) for k, s in have.items()}
    conv = have.get("EKF_CONV")
    starts: list[float] = [min(float(s.t_s[0]) for s in have.values())]
    resets = log.named.get("VS_RESETS")
    if resets is not None:
        ch = np.nonzero(np.diff(resets.v[:, 0]) != 0)[0] + 1
        starts += [float(resets.t_s[i]) for i in ch]
    runs: list[dict[str, Any]] = []
    if conv is not None:
        c = conv.v[:, 0] >= 0.5
        drop = np.nonzero(c[:-1] & ~c[1:])[0] + 1  # converged -> not: a restart
        starts += [float(conv.t_s[i]) for i in drop]
        starts = sorted(set(starts))
        for i, a in enumerate(starts):
            b = starts[i + 1] if i + 1 < len(starts) else math.inf
            m = (conv.t_s >= a) & (conv.t_s < b) & c
            at = float(conv.t_s[m][0]) if m.any() else float("nan")
            runs.append({"start_s": a, "converged_at_s": at,
                         "time_to_converge_s": at - a if m.any() else float("nan")})
        out["convergence"] = runs
        first = next((r for r in runs if math.isfinite(r["time_to_converge_s"])), None)
        out["time_to_converge_s"] = first["time_to_converge_s"] if first else float("nan")
    sc, hg = have.get("EKF_SCALE"), have.get("EKF_HGT")
    if sc is None or hg is None or log.truth is None:
        out["true_scale_note"] = "no ground truth, EKF_SCALE and EKF_HGT to derive it from"
        return out
    t = sc.t_s
    in_hover = np.zeros(len(t), bool)
    for a, b, _ in windows:
        in_hover |= window_mask(t, a, b)
    if not in_hover.any():
        out["true_scale_note"] = "no scale sample in a hover phase"
        return out
    lam = sc.v[:, 0]
    arm = log.camera_arm_frd_m or (0.0, 0.0, 0.0)
    q = at_or_after(log.truth_q.t_s, log.truth_q.v, t) if log.truth_q is not None else None
    h_true = camera_height_up_m(at_or_after(log.truth.t_s, log.truth.v, t), q, arm)
    map_height = lam * hg.at(t)[:, 0]
    lam_true = true_scale(map_height, h_true, in_hover)
    est = last_in(lam, np.isfinite(lam) & in_hover)
    out["true_scale"] = lam_true
    out["true_scale_method"] = ("median over the hover of the EKF's map height "
                                "(EKF_SCALE x EKF_HGT) over the camera's true height")
    out["camera_lever_arm_frd_m"] = (list(log.camera_arm_frd_m)
                                     if log.camera_arm_frd_m is not None else None)
    out["scale_estimate"] = est
    out["scale_error_pct"] = scale_error_pct(est, lam_true)
    return out


def _registration(log: FlightLog, windows: list[tuple[float, float, str]]) -> np.ndarray | None:
    """The VSLAM frame's registration (truth minus vision [m, NED], (3,)) over the vision
    positions of the hover windows; None when there is no truth, no VSLAM or no vision
    position in a hover window."""
    v, truth = log.vision, log.truth
    if v is None or truth is None or not ("VS_STATE" in log.named or "EKF_SCALE" in log.named):
        return None
    m = np.zeros(len(v.stamp_s), bool)
    for a, b, _ in windows:
        m |= window_mask(v.stamp_s, a, b)
    if not m.any():
        return None
    return frame_registration_m(at_or_after(truth.t_s, truth.v, v.stamp_s), v.pos_m, m)


# -- the analysis -------------------------------------------------------------------------
def analyze(log: FlightLog, settle_s: float = DEFAULT_SETTLE_S, reference: str = "auto",
            position: str = "auto") -> Analysis:
    """Hover phases, Table I, disturbances, vision and EKF figures of one flight.

    ``reference``: "auto" (setpoint if logged, else hover mean), "setpoint" or "mean".
    ``position``: "auto" (truth if logged, else LOCAL_POSITION_NED), "truth", "estimate".
    The truth of a VSLAM flight is expressed in the VSLAM's frame (see the module
    docstring); ``Analysis.frame_offset_m`` is the registration taken out.
    """
    notes: list[str] = []
    if position == "truth" and log.truth is None:
        raise ValueError("the log has no ground truth (HIL_STATE_QUATERNION)")
    if position == "estimate" and log.position is None:
        raise ValueError("the log has no LOCAL_POSITION_NED")
    if reference == "setpoint" and log.setpoint is None:
        raise ValueError("the log has no POSITION_TARGET_LOCAL_NED")
    pos: Series | None
    if position in ("auto", "truth") and log.truth is not None:
        pos, pos_src = log.truth, "truth"
    elif log.position is not None:
        pos, pos_src = log.position, "estimate"
    else:
        pos, pos_src = None, "none"
    ref = ("setpoint" if log.setpoint is not None else "hover_mean") \
        if reference == "auto" else ("hover_mean" if reference == "mean" else reference)
    src, air, tk, ld, touch = _airborne(log, pos if pos is not None else log.position)
    windows, steps = _segments(log, air, tk, settle_s)
    empty = np.zeros(0)
    if pos is None:
        notes.append("no position in the log (HIL_STATE_QUATERNION or LOCAL_POSITION_NED)")
        return Analysis(pos_src, "none", settle_s, src, tuple(tk), tuple(ld), tuple(touch),
                        (), dict.fromkeys((*AXES, "xy"), float("nan")), 0, float("nan"),
                        empty, np.zeros((0, 3)), empty.astype(bool), tuple(steps),
                        _vision(log), _ekf(log, windows), tuple(notes))
    offset = _registration(log, windows) if pos_src == "truth" else None
    if offset is not None:
        pos = Series(pos.t_s, pos.v - offset)
    t = pos.t_s
    if ref == "setpoint":
        assert log.setpoint is not None
        err = pos.v - log.setpoint.at(t)
    else:
        err = np.full_like(pos.v, np.nan)
        for a, b, _ in windows:
            m = (t >= a) & (t < b)
            if m.any():
                err[m] = pos.v[m] - pos.v[m].mean(axis=0)
    # Ground level for the height: the position at the first take-off (else the lowest).
    if tk:
        ground_z = float(pos.at(np.array([tk[0]]))[0, 2])
        if not math.isfinite(ground_z):
            ground_z = float(pos.v[0, 2])
    else:
        ground_z = float(np.nanmax(pos.v[:, 2])) if src != "whole_log" else 0.0
    phases: list[HoverPhase] = []
    mask_all = np.zeros(len(t), bool)
    for a, b, why in windows:
        dists: list[Disturbance] = []
        excluded: list[tuple[float, float]] = []
        found = _disturbances(t, err, a, b)
        for i, (onset, fend, axis) in enumerate(found):
            t_end = min(fend + RECOVERY_S + 2.0, b)
            if i + 1 < len(found):
                t_end = min(t_end, found[i + 1][0])
            r = disturbance_response(t, err, onset, t_end, axis)
            excl = (onset, fend + RECOVERY_S)
            excluded.append(excl)
            if r is None:
                continue
            dists.append(Disturbance(
                t_s=onset, t_from_hover_start_s=onset - a, axis=AXES[axis], sign=r.sign,
                peak_deviation_m=r.peak_deviation_m, max_deviation_m=r.max_deviation_m,
                settle_time_s=r.settle_time_s, overshoot_m=r.overshoot_m,
                overshoot_ratio=r.overshoot_ratio, window_s=(onset, t_end),
                excluded_s=excl))
        m = window_mask(t, a, b, excluded)
        rms = hover_rms_m(err, m)
        mean = pos.v[m].mean(axis=0) if m.any() else np.full(3, np.nan)
        phases.append(HoverPhase(
            start_s=a, end_s=b, began_by=why, samples=int(m.sum()), rms_m=rms,
            height_m=float(ground_z - mean[2]),
            mean_pos_m=(float(mean[0]), float(mean[1]), float(mean[2])),
            disturbances=tuple(dists)))
        mask_all |= m
    hover = hover_rms_m(err, mask_all)
    height = float(ground_z - np.mean(pos.v[mask_all, 2])) if mask_all.any() else float("nan")
    if not windows and air:
        notes.append("no hover phase found (constant setpoint for settle_s + "
                     f"{MIN_HOVER_S:.0f} s while airborne)")
    if src == "whole_log":
        notes.append("no take-off or landing in the log: the whole log is taken as airborne")
    elif not air:
        notes.append(f"the vehicle never left the ground (from {src.replace('_', ' ')})")
    return Analysis(
        position_source=pos_src, reference=ref, settle_s=settle_s, phase_source=src,
        takeoffs_s=tuple(tk), landings_s=tuple(ld), touchdowns_s=tuple(touch),
        phases=tuple(phases), hover_rms_m=hover, hover_samples=int(mask_all.sum()),
        height_m=height, err_t_s=t, err_m=err, hover_mask=mask_all, steps_s=tuple(steps),
        vision=_vision(log), ekf=_ekf(log, windows), notes=tuple(notes),
        frame_offset_m=(None if offset is None
                        else (float(offset[0]), float(offset[1]), float(offset[2]))))
