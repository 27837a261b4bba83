"""``sitl faults``: fault injection flights, each case with its expected behaviour asserted.

``sitl faults --out DIR`` flies every case below in SITL (lockstep, so a seed gives the
same flight every time), checks what happened against what is expected, and writes
``DIR/faults.md`` (the table: each case, the expected behaviour, pass/fail and the measured
figures) and ``DIR/faults.json`` (the same, every check). ``--short`` flies the CI form
(shorter observation windows, same faults); ``--case NAME`` picks cases; ``--soak`` flies
the 30-minute camera waypoint flight instead (resident memory of every process, the map's
keyframes and points, the tlog read to its end).

How each fault is made (scenario timeline events validated by the scenario schema, or
actions of the fault driver, a ground station woken by the sim at exact sim times):

============================  ========================================================
vision dropout (2 s, 10 s)    timeline ``vision_dropout``: the sim gives the mocap no truth
textureless region            scenario ``poor_regions``: a ``uniform`` ground under a leg
companion killed, restarted   driver: SIGKILL, the sim drops its sync client; a new one
                              joins (``accept``), then ``vslam init`` from the ground
20 % loss, +100 ms latency    :mod:`sitl.link_proxy` between the mocap and the autopilot
pressure step of 2 m          timeline ``baro_step``: the sensor reads 2 m higher
GCS link lost                 driver: no HEARTBEAT, no command for a while
offboard stream stopped       driver: a 20 Hz setpoint stream on the GCS link, then none
VSLAM reset on a leg          driver: ``vslam reset`` while the companion flies a leg
============================  ========================================================

Every case also asserts: nothing crashed (every process exited cleanly, no traceback in
its log; tilt under 60 degrees; every touchdown slower than 1 m/s from the truth) and the
tlog reads to its last packet with nothing skipped (:func:`wire.tlog.read_tlog`).
Times in the case definitions count from the hover phase's start, as the timeline's do.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs_cli.metrics import (
    at_or_after,
    largest_step_m,
    last_in,
    scale_error_pct,
    time_in_s,
    true_scale,
)
from sim.airframe import autopilot_params, load_airframe
from sim.scenario import Scenario, load_scenario
from sitl.launcher import (
    CAMERA_INIT_S,
    PILOT_AFTER_INIT_S,
    TLOG_BASE_USEC,
    Child,
    LaunchError,
    Ports,
    ScenarioDriver,
    StackOptions,
    free_port,
    home_params,
    start_stack,
)
from sitl.report import build_report
from wire.config import ConfigError
from wire.mav import mavlink
from wire.px4_modes import AutoSubMode, MainMode, mode_name
from wire.vio import MAV_CMD_VSLAM_INIT, MAV_CMD_VSLAM_RESET, MAV_COMP_ID_VIO, VS_QUAL_CODES

PX4_OFFBOARD = MainMode.OFFBOARD
PX4_AUTO, PX4_AUTO_RTL, PX4_AUTO_LAND = MainMode.AUTO, AutoSubMode.RTL, AutoSubMode.LAND
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
TOUCHDOWN_MAX_MPS = 1.0  # a touchdown faster than this (descent, from the truth) is hard
TILT_MAX_DEG = 60.0
OFFBOARD_PERIOD_US = 50_000  # the driver's setpoint stream: 20 Hz
HEARTBEAT_PERIOD_US = 1_000_000  # a ground station's HEARTBEAT: 1 Hz
MAPPER_KEYFRAME_CAP = 12  # vision.mapper.MapperConfig.max_keyframes (the paper's N)
# Legs flown on the camera: gentle. At the autopilot's defaults (3 m/s, 4 m/s^2) a 2 m leg
# reaches ~1.5 m/s with ~35 degree tilts, the tracker's estimate goes wrong before it says
# "poor" and the vehicle runs away (seen in vslam_reset_waypoint_leg and textureless_region).
CAMERA_LEG_PARAMS = {"MPC_XY_VEL_MAX": 0.5, "MPC_ACC_HOR_MAX": 1.0}
# position-only SET_POSITION_TARGET_LOCAL_NED (velocity, acceleration, yaw, yaw rate ignored)
POS_ONLY_MASK = (0b111 << 3) | (0b111 << 6) | (1 << 10) | (1 << 11)


# ------------------------------------------------------------------------------- cases
@dataclass(frozen=True)
class Action:
    """Something the fault driver does at ``t_s`` [s into the hover phase].

    Kinds: ``kill`` (args: process name), ``restart`` (process name), ``vslam_init``,
    ``vslam_reset``, ``mission`` (component, items as (north, east, down [m], hold [s]))
    uploads and starts a mission, ``mission_start`` (component), ``offboard_stream``
    (north, east, down [m]): a 20 Hz setpoint stream on the GCS link, ``offboard_mode``,
    ``offboard_stop``, ``gcs_heartbeat`` (1 Hz from now), ``gcs_silence`` (duration [s]):
    the ground station sends nothing, ``arm``, ``takeoff``.
    """

    t_s: float
    kind: str
    args: tuple[Any, ...] = ()


@dataclass(frozen=True)
class Check:
    """One asserted expectation: what, the measured value, the rule, and whether it held."""

    what: str
    value: float | str
    rule: str
    ok: bool

    def as_dict(self) -> dict[str, Any]:
        """JSON form (NaN as null)."""
        v = self.value
        if isinstance(v, float) and not math.isfinite(v):
            v = None  # type: ignore[assignment]
        return {"what": self.what, "value": v, "rule": self.rule, "ok": self.ok}


def _fmt(v: float | str) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, bool):
        return str(v)
    if not math.isfinite(v):
        return "n/a"
    return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"


def at_most(what: str, value: float, limit: float, unit: str = "") -> Check:
    """``value <= limit`` (NaN fails)."""
    return Check(what, float(value), f"<= {_fmt(limit)}{(' ' + unit) if unit else ''}",
                 bool(value <= limit))


def at_least(what: str, value: float, limit: float, unit: str = "") -> Check:
    """``value >= limit`` (NaN fails)."""
    return Check(what, float(value), f">= {_fmt(limit)}{(' ' + unit) if unit else ''}",
                 bool(value >= limit))


def within(what: str, value: float, lo: float, hi: float, unit: str = "") -> Check:
    """``lo <= value <= hi`` (NaN fails)."""
    return Check(what, float(value), f"in [{_fmt(lo)}, {_fmt(hi)}]{(' ' + unit) if unit else ''}",
                 bool(lo <= value <= hi))


def holds(what: str, ok: bool, detail: str = "") -> Check:
    """A yes/no expectation; ``detail`` says what was seen."""
    return Check(what, detail or ("yes" if ok else "no"), "yes", bool(ok))


@dataclass(frozen=True)
class FaultCase:
    """One fault flight: how it is made, what is expected, and the checks of it.

    ``scenario``: the scenario document (validated by the scenario schema before the
    flight); ``params``: autopilot parameters on top of the airframe's; ``proxy``: (loss,
    latency [s]) of a :mod:`sitl.link_proxy` between the mocap and the autopilot, or None;
    ``check``: the case's own checks on the flown :class:`Flight`.
    """

    name: str
    fault: str
    expected: str
    vision: str
    scenario: dict[str, Any]
    actions: tuple[Action, ...] = ()
    params: dict[str, float] = field(default_factory=dict)
    proxy: tuple[float, float] | None = None
    failsafe_landing: bool = False  # a landing before the ground's land command is expected
    sim_extra: tuple[str, ...] = ()  # more arguments for the sim
    killed: tuple[str, ...] = ()  # processes the fault kills (their exit is expected)
    check: Callable[[Flight], list[Check]] | None = None


# ------------------------------------------------------------------------------ driver
class ProcessControl:
    """Kill and restart the stack's processes for the driver (by name, own process groups)."""

    def __init__(self, children: list[Child], out: Path) -> None:
        self.children = children
        self.out = out
        self.killed: list[Child] = []
        self.restarts = 0

    def _find(self, name: str) -> Child:
        for c in reversed(self.children):
            if c.name == name and c.proc.poll() is None:
                return c
        raise LaunchError(f"no running process {name!r} to act on")

    def kill(self, name: str) -> int:
        """SIGKILL the process (and its group) and wait for it; returns its pid."""
        c = self._find(name)
        try:
            os.killpg(c.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        c.proc.wait(10)
        self.killed.append(c)
        return int(c.proc.pid)

    def restart(self, name: str, timeout_s: float = 90.0) -> Child:
        """Start the process again with the same command line (its ``--record`` file gets a
        number) and wait until it says it is ready."""
        old = next(c for c in reversed(self.children) if c.name == name)
        self.restarts += 1
        argv = [str(a) for a in old.proc.args]  # type: ignore[union-attr]
        if "--record" in argv:
            i = argv.index("--record") + 1
            p = Path(argv[i])
            argv[i] = str(p.with_name(f"{p.stem}{self.restarts + 1}{p.suffix}"))
        c = Child(name, argv, self.out / f"{name}{self.restarts + 1}.log")
        self.children.append(c)
        c.wait_line(f"{name}: ready", timeout_s)
        return c


class FaultDriver(ScenarioDriver):
    """The scenario's ground station plus the case's actions (see :class:`Action`)."""

    def __init__(self, sc: Scenario, ports: Ports, actions: Sequence[Action], camera: bool,
                 procs: ProcessControl | None = None, sampler: Callable[[float], None] | None
                 = None, sample_period_s: float = 10.0) -> None:
        super().__init__(sc, ports, camera=camera)
        self.procs = procs
        self._actions = sorted(((int(round((sc.hover_start_s + a.t_s) * 1e6)), i, a)
                                for i, a in enumerate(actions)), key=lambda x: (x[0], x[1]))
        self.log: list[dict[str, Any]] = []  # what the driver did, with results
        self._stream: tuple[float, float, float] | None = None
        self._stream_next_us = -1
        self._hb_next_us = -1
        self._silent_until_us = -1
        self._sampler = sampler
        self._sample_period_us = int(sample_period_s * 1e6)
        self._sample_next_us = int(sc.arm_at_s * 1e6) if sampler is not None else -1
        self._requested: set[int] = set()
        self._pilot_windows: list[tuple[float, float]] = []
        self.setpoints_sent = 0
        self._last_setpoint_us = -1
        self.heartbeats_sent = 0

    # -- ground-station plumbing ------------------------------------------------------
    def _note(self, t_s: float, kind: str, **kw: Any) -> None:
        self.log.append({"t_s": round(t_s, 3), "action": kind, **kw})

    def upload_mission(self, t_s: float, component: int,
                       items: Sequence[tuple[float, float, float, float]]) -> int:
        """Upload local-NED waypoints (north, east, down [m], hold [s]) to ``component``
        with the INT mission protocol; returns the MISSION_ACK type."""
        self._drain()
        self.udp.sendto(self.enc.pack(mavlink.MAVLink_mission_count_message(
            1, component, len(items), mavlink.MAV_MISSION_TYPE_MISSION)), self.target)
        while True:
            m = self._wait(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST",
                                                      "MISSION_ACK")
                           and m.get_srcComponent() == component, "mission upload")
            if m.get_type() == "MISSION_ACK":
                self._note(t_s, "mission_upload", component=component, items=len(items),
                           result=int(m.type))
                return int(m.type)
            n, e, d, hold = items[int(m.seq)]
            self.udp.sendto(self.enc.pack(mavlink.MAVLink_mission_item_int_message(
                1, component, int(m.seq), mavlink.MAV_FRAME_LOCAL_NED,
                mavlink.MAV_CMD_NAV_WAYPOINT, int(m.seq == 0), 1, hold, 0.0, 0.0, math.nan,
                int(round(n * 1e4)), int(round(e * 1e4)), d,
                mavlink.MAV_MISSION_TYPE_MISSION)), self.target)

    def _command(self, t_s: float, kind: str, cmd: int, *params: float,
                 component: int = 1) -> int:
        res = self.command(t_s, cmd, *params, component=component)
        self._note(t_s, kind, result=res)
        return res

    def _setpoint(self, t_us: int) -> None:
        assert self._stream is not None
        n, e, d = self._stream
        self.udp.sendto(self.enc.pack(mavlink.MAVLink_set_position_target_local_ned_message(
            (t_us // 1000) & 0xFFFFFFFF, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, POS_ONLY_MASK,
            n, e, d, 0, 0, 0, 0, 0, 0, 0, 0)), self.target)
        self.setpoints_sent += 1
        self._last_setpoint_us = t_us

    def _heartbeat(self) -> None:
        self.udp.sendto(self.enc.pack(mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
            mavlink.MAV_STATE_ACTIVE, 3)), self.target)
        self.heartbeats_sent += 1

    # -- actions -----------------------------------------------------------------------
    def _do(self, t_s: float, a: Action, reply: dict[str, Any]) -> None:
        k = a.kind
        us = int(round(t_s * 1e6))
        if us < self._silent_until_us and k not in ("kill", "restart"):
            raise LaunchError(f"action {k} at t={t_s:.2f} s falls in the GCS silence")
        if k == "kill":
            assert self.procs is not None
            pid = self.procs.kill(a.args[0])
            reply["drop"] = a.args[0]
            self._note(t_s, k, process=a.args[0], pid=pid)
        elif k == "restart":
            assert self.procs is not None
            w0 = time.monotonic()
            c = self.procs.restart(a.args[0])
            reply["accept"] = 1
            self._note(t_s, k, process=a.args[0], pid=c.proc.pid,
                       ready_after_wall_s=round(time.monotonic() - w0, 2))
        elif k == "vslam_init":
            self._command(t_s, k, MAV_CMD_VSLAM_INIT, math.nan, self.sc.takeoff_alt_m,
                          component=MAV_COMP_ID_VIO)
            self._pilot_window(t_s)
        elif k == "vslam_reset":
            self._command(t_s, k, MAV_CMD_VSLAM_RESET, component=MAV_COMP_ID_VIO)
            self._pilot_window(t_s)
        elif k == "mission":
            comp, items = a.args
            res = self.upload_mission(t_s, comp, items)
            if res != mavlink.MAV_MISSION_ACCEPTED:
                raise LaunchError(f"mission upload to component {comp} refused ({res})")
            self._command(t_s, "mission_start", mavlink.MAV_CMD_MISSION_START, 0, 0,
                          component=comp)
        elif k == "mission_start":
            self._command(t_s, k, mavlink.MAV_CMD_MISSION_START, -1, 0, component=a.args[0])
        elif k == "offboard_stream":
            self._stream = (float(a.args[0]), float(a.args[1]), float(a.args[2]))
            self._stream_next_us = us
            self._note(t_s, k, target_ned_m=list(self._stream))
        elif k == "offboard_mode":
            self._command(t_s, k, mavlink.MAV_CMD_DO_SET_MODE,
                          MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_OFFBOARD)
        elif k == "offboard_stop":
            self._stream = None
            self._stream_next_us = -1
            self._note(t_s, k, setpoints_sent=self.setpoints_sent,
                       last_setpoint_t_s=self._last_setpoint_us * 1e-6)
        elif k == "gcs_heartbeat":
            self._hb_next_us = us
            self._note(t_s, k)
        elif k == "gcs_silence":
            self._silent_until_us = us + int(round(float(a.args[0]) * 1e6))
            self._note(t_s, k, until_s=self._silent_until_us * 1e-6)
        elif k == "arm":
            self._command(t_s, k, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        elif k == "takeoff":
            self._command(t_s, k, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan,
                          math.nan, self.sc.home.alt_m + self.sc.takeoff_alt_m)
        else:
            raise LaunchError(f"unknown fault action {k!r}")

    def _pilot_window(self, t_s: float) -> None:
        """A VSLAM (re-)initialisation from the ground: the safety pilot holds the vehicle
        where it is until VSLAM has taken over, as for the first one (ScenarioDriver)."""
        if self.camera:
            self._pilot_windows.append((t_s, t_s + PILOT_AFTER_INIT_S))
            self._pilot_home = None  # latch the position at the next stick input

    def _pilot_on(self, t_s: float) -> bool:
        return super()._pilot_on(t_s) or any(a <= t_s <= b for a, b in self._pilot_windows)

    def wake(self, t_s: float) -> dict[str, Any]:
        """The flight plan's step; the land step also copes with a vehicle that a failsafe
        has landed already (armed until its auto-disarm, or disarmed)."""
        if self.stage == "land":
            us = int(round(t_s * 1e6))
            res = self.command(t_s, mavlink.MAV_CMD_NAV_LAND)
            self._note(t_s, "land", result=res)
            if res != mavlink.MAV_RESULT_ACCEPTED and not self.armed():
                return {"done": True, "stop": True,
                        "reason": "the vehicle had landed and disarmed before the land "
                                  "command (failsafe)"}
            self.landing_from_s = t_s
            self.stage = "landed?"
            return {"done": True, "wake_us": [us + 500_000]}
        return super().wake(t_s)

    def on_wake(self, t_s: float, truth: dict[str, Any] | None) -> dict[str, Any]:
        """Actions and periodic duties due now, then the scenario's own step."""
        us = int(round(t_s * 1e6))
        self._requested = {w for w in self._requested if w > us}
        extra: dict[str, Any] = {}
        wakes: list[int] = []
        while self._actions and self._actions[0][0] <= us:
            _, _, a = self._actions.pop(0)
            self._do(t_s, a, extra)
        if self._actions:
            wakes.append(self._actions[0][0])
        silent = us < self._silent_until_us
        if self._stream is not None and self._stream_next_us >= 0:
            if us >= self._stream_next_us:
                if not silent:
                    self._setpoint(us)
                self._stream_next_us = us + OFFBOARD_PERIOD_US
            wakes.append(self._stream_next_us)
        if self._hb_next_us >= 0:
            if us >= self._hb_next_us:
                if not silent:
                    self._heartbeat()
                self._hb_next_us = us + HEARTBEAT_PERIOD_US
            wakes.append(self._hb_next_us)
        if self._sampler is not None and self._sample_next_us >= 0:
            if us >= self._sample_next_us:
                self._sampler(t_s)
                self._sample_next_us = us + self._sample_period_us
            wakes.append(self._sample_next_us)
        if silent:
            wakes.append(self._silent_until_us)
        reply = super().on_wake(t_s, truth)
        reply.update(extra)
        new = sorted({w for w in list(reply.get("wake_us", [])) + wakes
                      if w > us and w not in self._requested})
        self._requested.update(new)
        reply["wake_us"] = new
        return reply


# ------------------------------------------------------------------------------ flight
@dataclass
class Flight:
    """What one fault flight left behind, on the sim clock [s]: the truth (200 Hz), the
    tlog's messages, the companion's records, the driver's log, the processes' exits."""

    case: FaultCase
    sc: Scenario
    params: dict[str, float]
    out: Path
    report: dict[str, Any]
    error: str
    driver_log: list[dict[str, Any]]
    exits: dict[str, int | None]
    tracebacks: list[str]
    t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    vel: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    q: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    on_ground: np.ndarray = field(default_factory=lambda: np.zeros(0))
    texts: list[tuple[float, int, str]] = field(default_factory=list)
    modes: list[tuple[float, int, bool]] = field(default_factory=list)
    lpos_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    lpos: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    vpe_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    vpe_capture_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    vpe_pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    sp197_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    reached: list[tuple[float, int, int]] = field(default_factory=list)
    tlog: dict[str, Any] = field(default_factory=dict)
    records: list[dict[str, np.ndarray]] = field(default_factory=list)
    proxy_stats: dict[str, Any] | None = None

    # -- times ------------------------------------------------------------------------
    def hover_t(self, t_s: float) -> float:
        """Sim time [s] of ``t_s`` into the hover phase."""
        return self.sc.hover_start_s + t_s

    def text_times(self, pattern: str, src: int | None = 1, after_s: float = -math.inf
                   ) -> list[float]:
        """Times of STATUSTEXTs matching the regular expression (from component ``src``)."""
        rx = re.compile(pattern)
        return [t for t, c, s in self.texts
                if t >= after_s and (src is None or c == src) and rx.search(s)]

    def first_text(self, pattern: str, src: int | None = 1, after_s: float = -math.inf
                   ) -> float:
        """Time of the first matching STATUSTEXT at or after ``after_s`` (NaN: none)."""
        ts = self.text_times(pattern, src, after_s)
        return ts[0] if ts else math.nan

    def action_time(self, kind: str, nth: int = 0) -> float:
        """Sim time of the driver's ``nth`` action of this kind (NaN: none)."""
        ts = [e["t_s"] for e in self.driver_log if e["action"] == kind]
        return float(ts[nth]) if len(ts) > nth else math.nan

    def action_results(self, kind: str) -> list[int]:
        """The MAVLink results of the driver's actions of this kind."""
        return [int(e["result"]) for e in self.driver_log
                if e["action"] == kind and "result" in e]

    # -- truth ------------------------------------------------------------------------
    def window(self, t0: float, t1: float) -> np.ndarray:
        """Mask of truth samples in [t0, t1)."""
        return (self.t >= t0) & (self.t < t1)

    def tilt_deg(self) -> np.ndarray:
        """True tilt [deg] of every truth sample."""
        q = self.q
        c = np.clip(1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2), -1.0, 1.0)
        return np.degrees(np.arccos(c))

    def touchdowns(self) -> list[tuple[float, float]]:
        """(time [s], descent speed [m/s] just before) of every ground contact after the
        take-off: the largest true downward speed over the 0.1 s before the contact."""
        g = self.on_ground > 0.5
        onset = np.flatnonzero(~g[:-1] & g[1:]) + 1
        out = []
        for k in onset:
            if self.t[k] < self.sc.takeoff_at_s:
                continue
            m = (self.t >= self.t[k] - 0.1) & (self.t <= self.t[k])
            out.append((float(self.t[k]), float(np.max(self.vel[m, 2]))))
        return out

    def airborne_at(self, t_s: float) -> bool:
        """True if the vehicle is off the ground at ``t_s``."""
        k = int(np.clip(np.searchsorted(self.t, t_s), 0, len(self.t) - 1))
        return bool(self.on_ground[k] < 0.5)

    def truth_at(self, t_s: np.ndarray) -> np.ndarray:
        """True position [m, NED] at times ``t_s`` (linear interpolation)."""
        return np.column_stack([np.interp(t_s, self.t, self.pos[:, i]) for i in range(3)])

    def estimate_error(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        """Times and (N, 3) errors of the autopilot's LOCAL_POSITION_NED against the truth
        over [t0, t1)."""
        m = (self.lpos_t >= t0) & (self.lpos_t < t1)
        t = self.lpos_t[m]
        return t, self.lpos[m] - self.truth_at(t)

    def vision_received(self, t0: float, t1: float) -> int:
        """VISION_POSITION_ESTIMATEs the autopilot took in over [t0, t1)."""
        return int(np.sum((self.vpe_t >= t0) & (self.vpe_t < t1)))

    def mode_changes(self, t0: float, t1: float) -> list[tuple[float, int]]:
        """(time, custom_mode) of each change of the autopilot's HEARTBEAT mode in [t0, t1)."""
        out: list[tuple[float, int]] = []
        last = None
        for t, mode, _ in self.modes:
            if mode != last:
                if t0 <= t < t1:
                    out.append((t, mode))
                last = mode
        return out

    def mode_at(self, t_s: float) -> int:
        """The autopilot's custom_mode in its last HEARTBEAT at or before ``t_s``."""
        mode = -1
        for t, m, _ in self.modes:
            if t > t_s:
                break
            mode = m
        return mode


def _load_record(path: Path) -> dict[str, np.ndarray] | None:
    if not path.exists():
        return None
    z = np.load(path)
    cols = [str(c) for c in z["columns"]]
    d = z["data"]
    return {c: d[:, i] for i, c in enumerate(cols)} if d.size else {c: np.zeros(0) for c in cols}


def load_flight(flight: Flight) -> None:
    """Fill ``flight`` from the run's files (truth, tlog, companion records, proxy)."""
    out = flight.out
    tz = out / "truth.npz"
    if tz.exists():
        z = np.load(tz)
        d = z["data"]
        if d.ndim == 2 and len(d) > 1:  # a run that never started leaves no samples
            flight.t, flight.pos, flight.vel = d[:, 0], d[:, 1:4], d[:, 4:7]
            flight.q, flight.on_ground = d[:, 7:11], d[:, 11]
    tlog = out / "flight.tlog"
    if tlog.exists():
        from wire.tlog import read_tlog

        data = read_tlog(tlog, types={"STATUSTEXT", "HEARTBEAT", "LOCAL_POSITION_NED",
                                      "VISION_POSITION_ESTIMATE", "MISSION_ITEM_REACHED",
                                      "SET_POSITION_TARGET_LOCAL_NED"})
        st = data.stats
        lp_t: list[float] = []
        lp: list[tuple[float, float, float]] = []
        vt: list[float] = []
        vc: list[float] = []
        vp: list[tuple[float, float, float]] = []
        spt: list[float] = []
        last_t = math.nan
        for r in data.records:
            t = (r.time_usec - TLOG_BASE_USEC) * 1e-6
            last_t = t
            m = r.msg
            name = m.get_type()
            comp = m.get_srcComponent()
            if name == "STATUSTEXT":
                flight.texts.append((t, comp, str(m.text)))
            elif name == "HEARTBEAT" and comp == 1 and m.autopilot != 8:
                flight.modes.append((t, int(m.custom_mode),
                                     bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)))
            elif name == "LOCAL_POSITION_NED" and comp == 1:
                lp_t.append(t)
                lp.append((m.x, m.y, m.z))
            elif name == "VISION_POSITION_ESTIMATE":
                vt.append(t)
                vc.append(m.usec * 1e-6)
                vp.append((m.x, m.y, m.z))
            elif name == "MISSION_ITEM_REACHED":
                flight.reached.append((t, int(m.seq), comp))
            elif name == "SET_POSITION_TARGET_LOCAL_NED" and comp == MAV_COMP_ID_VIO:
                spt.append(t)
        order = np.argsort(np.array(lp_t), kind="stable")
        flight.lpos_t = np.array(lp_t)[order]
        flight.lpos = np.array(lp).reshape(-1, 3)[order]
        flight.vpe_t, flight.vpe_capture_t = np.array(vt), np.array(vc)
        flight.vpe_pos = np.array(vp).reshape(-1, 3)
        flight.sp197_t = np.array(spt)
        # the last record's time: every record decoded up to the end of the file
        flight.tlog = {"bytes": st.bytes_total, "file_bytes": tlog.stat().st_size,
                       "packets": st.packets_ok, "skipped_packets": st.packets_skipped,
                       "skipped": {k: v for k, v in st.skipped_packets.items() if v},
                       "last_packet_t_s": last_t}
    for p in sorted(out.glob("companion*.npz")):
        rec = _load_record(p)
        if rec is not None:
            flight.records.append(rec)
    ps = out / "link_proxy.json"
    if ps.exists():
        flight.proxy_stats = json.loads(ps.read_text())


def common_checks(f: Flight) -> list[Check]:
    """What every case asserts: no crash, processes clean, tlog complete."""
    checks: list[Check] = []
    checks.append(holds("flight ran to its end", not f.error, f.error.splitlines()[0]
                        if f.error else "yes"))
    bad = {n: rc for n, rc in f.exits.items() if rc not in (0,)}
    checks.append(holds("every process exited cleanly (fault-killed ones excepted)",
                        not bad, ", ".join(f"{n} exit {rc}" for n, rc in bad.items())))
    checks.append(holds("no traceback in any process log", not f.tracebacks,
                        ", ".join(f.tracebacks)))
    if f.t.size:
        checks.append(at_most("max tilt [deg]", float(np.max(f.tilt_deg())), TILT_MAX_DEG))
        td = f.touchdowns()
        checks.append(at_most("fastest touchdown, descent from the truth [m/s]",
                              max((v for _, v in td), default=0.0), TOUCHDOWN_MAX_MPS))
        land_cmd = f.action_time("land")
        early = [t for t, _ in td if not (t >= land_cmd)]
        if f.case.failsafe_landing:
            checks.append(holds("landed by the failsafe before the land command",
                                bool(early), f"touchdown at {early[0]:.2f} s" if early
                                else "no touchdown before the land command"))
        else:
            checks.append(holds("no touchdown before the land command", not early,
                                f"touchdown at {early[0]:.2f} s" if early else "none"))
    else:
        checks.append(holds("truth recorded", False, "no truth.npz"))
    tl = f.tlog
    if tl:
        checks.append(holds("tlog read to its end, nothing skipped",
                            tl["skipped_packets"] == 0 and tl["bytes"] == tl["file_bytes"],
                            f"{tl['packets']} packets, skipped {tl['skipped_packets']} "
                            f"{tl['skipped'] or ''}".strip()))
        end = float(f.t[-1]) if f.t.size else math.nan
        checks.append(at_most("tlog's last packet before the sim's end [s]",
                              end - tl["last_packet_t_s"], 0.1))
    else:
        checks.append(holds("tlog written", False, "no flight.tlog"))
    return checks


# ------------------------------------------------------------------------------ helpers
def _hold_excursion(f: Flight, t0: float, t1: float, ref_t: float) -> tuple[float, float]:
    """Largest true horizontal and vertical distance [m] over [t0, t1) from the mean
    position over the second before ``ref_t``."""
    pre = f.window(ref_t - 1.0, ref_t)
    w = f.window(t0, t1)
    if not pre.any() or not w.any():
        return math.nan, math.nan
    p0 = f.pos[pre].mean(axis=0)
    d = f.pos[w] - p0
    return float(np.max(np.hypot(d[:, 0], d[:, 1]))), float(np.max(np.abs(d[:, 2])))


def _reconverge_s(f: Flight, t_back: float, tol_m: float, window_s: float = 6.0) -> float:
    """Seconds after ``t_back`` until the autopilot's horizontal estimate error stays under
    ``tol_m`` to the end of the window (NaN: never)."""
    t, e = f.estimate_error(t_back, t_back + window_s)
    if t.size == 0:
        return math.nan
    err = np.hypot(e[:, 0], e[:, 1])
    bad = np.flatnonzero(err >= tol_m)
    if bad.size == 0:
        return 0.0
    if bad[-1] == len(err) - 1:
        return math.nan
    return float(t[bad[-1] + 1] - t_back)


def _offset_spread(f: Flight, t0: float, t1: float) -> float:
    """Largest horizontal distance [m] of (estimate - truth) from its mean over [t0, t1): the
    camera's frame is anchored where VSLAM was initialised, so a re-converged estimate is
    the truth plus a constant offset."""
    _, e = f.estimate_error(t0, t1)
    if len(e) < 2:
        return math.nan
    d = e[:, :2] - e[:, :2].mean(axis=0)
    return float(np.max(np.hypot(d[:, 0], d[:, 1])))


def _position_jump(f: Flight, t0: float, t1: float) -> float:
    """Largest step [m] between consecutive LOCAL_POSITION_NED samples in [t0, t1)
    (:func:`gcs_cli.metrics.largest_step_m`, the report's ``vslam_reset.position_jump_m``)."""
    m = (f.lpos_t >= t0) & (f.lpos_t < t1)
    return largest_step_m(f.lpos[m])


def new_map_scale_error_pct(f: Flight, rec: dict[str, np.ndarray], mask: np.ndarray) -> float:
    """The scale error [%] of a companion record ``rec`` (e.g. the restarted companion's
    new map) over the frames ``mask``, as the report defines it (:mod:`gcs_cli.metrics`):
    each frame against the truth sample at or after its exposure time, the true scale the
    median of ``h_v`` over the true height, the estimate the last finite scale in ``mask``."""
    t = rec["time_usec"] * 1e-6
    h_true = -at_or_after(f.t, f.pos, t)[:, 2]
    lam = true_scale(rec["h_v"], h_true, mask)
    est = last_in(rec["scale"], mask & np.isfinite(rec["scale"]))
    return scale_error_pct(est, lam)


def _base_doc(name: str, hover_s: float, settle_s: float = 8.0, **kw: Any) -> dict[str, Any]:
    doc: dict[str, Any] = {
        "name": name, "description": f"sitl faults: {name}", "seed": 1,
        "airframe": "airframes/pelican.json", "world": "indoor", "takeoff_alt_m": 1.4,
        "settle_s": settle_s, "hover_s": hover_s, "land_timeout_s": 30.0}
    doc.update(kw)
    return doc


# ------------------------------------------------------------------------------ the cases
def case_vision_dropout(duration_s: float, short: bool) -> FaultCase:
    """Mocap dropout of ``duration_s``: coast (and say so), dead reckoning for OBS_DR_TOUT,
    then level on the baro height; past COM_POS_LAND_T land; re-converge when it returns."""
    t0 = 3.0
    long_ = duration_s > 5.0
    # The timing is the case's own (not the autopilot's defaults, which move): the short
    # dropout is dead-reckoned throughout (PX4's 5 s EKF2_NOAID_TOUT); the long one goes
    # through every stage within its 10 s (2 s dead reckoning, level, land 5 s after loss).
    timeout, dr, pos_land_t = 0.5, (2.0 if long_ else 5.0), 5.0
    params = {"OBS_TIMEOUT": timeout, "OBS_DR_TOUT": dr, "COM_POS_LAND_T": pos_land_t}
    after = 8.0 if short else 20.0
    actions: tuple[Action, ...] = ()
    resume = t0 + duration_s + 4.0  # the vehicle landed and disarmed: fly again
    if long_:
        actions = (Action(resume, "arm"), Action(resume + 0.5, "takeoff"))
        after = 4.0 + (8.0 if short else 20.0)
    name = f"vision_dropout_{duration_s:g}s"
    doc = _base_doc(name, t0 + duration_s + after, settle_s=6.0, timeline=[
        {"t_s": t0, "type": "vision_dropout", "duration_s": duration_s}])

    def check(f: Flight) -> list[Check]:
        ts, te = f.hover_t(t0), f.hover_t(t0 + duration_s)
        c = [at_most("autopilot says position lost (STATUSTEXT) after the dropout [s]",
                     f.first_text(r"^Position lost", after_s=ts) - ts, timeout + 0.2),
             at_most("vision taken in during the dropout", f.vision_received(ts + 0.1, te), 0)]
        exc_xy, exc_z = _hold_excursion(f, ts, min(te, ts + timeout + dr), ts)
        c.append(at_most("true drift while dead reckoning (OBS_DR_TOUT) [m]", exc_xy, 0.25))
        if not long_:
            exc_xy, exc_z = _hold_excursion(f, ts, te + 1.0, ts)
            c += [at_most("true drift over the whole dropout [m]", exc_xy, 0.3),
                  at_most("true height change over the dropout [m]", exc_z, 0.1),
                  holds("no failsafe landing",
                        math.isnan(f.first_text(r"landing", after_s=ts))
                        or f.first_text(r"landing", after_s=ts) >= f.action_time("land")),
                  at_most("position regained after vision returned [s]",
                          f.first_text(r"^Position regained", after_s=te - 0.01) - te, 0.5)]
        else:
            land_t = f.first_text(r"^Position lost: landing", after_s=ts)
            lost_t = f.first_text(r"^Position lost", after_s=ts)
            c.append(within("failsafe landing after the position loss [s]", land_t - lost_t,
                            pos_land_t - 0.1, pos_land_t + 0.1))
            lvl = f.window(ts + timeout + dr + 0.5, land_t)
            if lvl.any():
                pre = f.window(ts - 1.0, ts)
                z0 = float(np.mean(f.pos[pre, 2]))
                c.append(at_most("level on the baro height: true height change [m]",
                                 float(np.max(np.abs(f.pos[lvl, 2] - z0))), 0.3))
                c.append(at_most("level on the baro height: max tilt [deg]",
                                 float(np.max(f.tilt_deg()[lvl])), 10.0))
            c.append(holds("disarmed after the failsafe landing",
                           bool(f.text_times(r"^Disarmed after landing", after_s=ts))))
            arm = f.action_results("arm")
            tk = f.action_results("takeoff")
            c.append(holds("mission can resume: arm and take-off accepted after vision "
                           "returned", arm == [0] and tk == [0], f"arm {arm}, take-off {tk}"))
            up = f.window(f.hover_t(resume + 0.5), f.hover_t(resume + 6.0))
            h = f.pos[0, 2] - f.pos[up, 2] if up.any() else np.zeros(1)
            c.append(within("true height above the ground 5.5 s after the new take-off [m]",
                            float(h[-1]), 1.3, 1.5))
        c.append(at_most("estimate re-converged (xy error < 5 cm) after vision returned [s]",
                         _reconverge_s(f, te, 0.05), 2.0))
        return c

    exp = (f"the observer coasts after OBS_TIMEOUT ({timeout:g} s) and the autopilot says so "
           f"(STATUSTEXT); x/y on IMU dead reckoning for OBS_DR_TOUT ({dr:g} s)"
           + (", then level on the baro height; " if long_ else " (the whole gap); ")
           + (f"past COM_POS_LAND_T ({pos_land_t:g} s) it lands softly and disarms; vision "
              f"back: the estimate re-converges and the vehicle flies again (arm, take-off)"
              if long_ else "no landing; vision back: position regained, the estimate "
                            "re-converges, the hover goes on"))
    return FaultCase(name, f"mocap vision dropout of {duration_s:g} s at {t0:g} s",
                     exp, "mocap", doc, actions, params, failsafe_landing=long_, check=check)


def case_textureless(short: bool) -> FaultCase:
    """A leg flown (by the companion's navigator) into a uniform region of the ground."""
    target = (9.0, 0.0, -1.4)
    n0, n1, e0, e1 = 3.0, 15.0, -6.0, 6.0  # the uniform ground [m]
    region = {"kind": "uniform", "north_min_m": n0, "north_max_m": n1,
              "east_min_m": e0, "east_max_m": e1}
    pos_land_t = 4.0
    doc = _base_doc("textureless_region", 30.0 if short else 40.0, poor_regions=[region])
    t_leg = 2.0

    def check(f: Flight) -> list[Check]:
        t_start = f.hover_t(t_leg)
        c: list[Check] = []
        rec = f.records[0] if f.records else None
        t_lost = math.nan
        if rec is not None and rec["time_usec"].size:
            tr = rec["time_usec"] * 1e-6
            lost = np.flatnonzero((tr > t_start) & (rec["vs_qual"] >= 2))
            if lost.size:
                t_lost = float(tr[lost[0]])
        c.append(holds("tracker reported lost over the uniform ground",
                       math.isfinite(t_lost), f"at {t_lost:.2f} s" if math.isfinite(t_lost)
                       else "never"))
        if math.isfinite(t_lost):
            n_lost = float(f.truth_at(np.array([t_lost]))[0, 0])
            c.append(at_least("true north where tracking was lost [m]", n_lost,
                              n0 - 3.0))
        c.append(holds("companion says so (STATUSTEXT)",
                       bool(f.text_times(r"VSLAM tracking (poor|lost)", MAV_COMP_ID_VIO,
                                         t_start))))
        last_v = float(f.vpe_t[f.vpe_t < f.action_time("land")].max()) if f.vpe_t.size \
            else math.nan
        c.append(at_most("vision sent after the loss, to the end", f.vision_received(
            t_lost + 0.2, math.inf) if math.isfinite(t_lost) else math.nan, 0))
        stop_t = f.first_text(r"setpoint stream stopped", MAV_COMP_ID_VIO, t_start)
        c.append(within("companion stopped its setpoints after the loss [s]",
                        stop_t - t_lost, 1.8, 2.3))
        c.append(at_most("setpoints from the companion after it stopped them",
                         float(np.sum(f.sp197_t > stop_t + 0.2)), 0))
        lost_t = f.first_text(r"^Position lost", after_s=t_start)
        c.append(at_most("autopilot says position lost after the last vision [s]",
                         lost_t - last_v, 0.7))
        c.append(holds("offboard loss seen",
                       bool(f.text_times(r"^Offboard lost", after_s=t_start))))
        land_t = f.first_text(r"^(Position|Offboard) lost: landing", after_s=t_start)
        c.append(within("failsafe landing after the position loss [s]", land_t - lost_t,
                        pos_land_t - 0.1, pos_land_t + 0.1))
        td = [t for t, _ in f.touchdowns() if t > t_start]
        if td and math.isfinite(t_lost):
            # reported, not asserted: what the vehicle did between the loss and the ground
            p, p_lost = f.truth_at(np.array([td[0], t_lost]))
            on_region = n0 <= p[0] <= n1 and e0 <= p[1] <= e1
            c.append(Check("touchdown point (true north, east) [m]",
                           f"{p[0]:.1f}, {p[1]:.1f} ({'on' if on_region else 'off'} the "
                           f"uniform ground), {math.dist(p[:2], p_lost[:2]):.1f} m from where "
                           "tracking was lost", "reported", True))
            w = f.window(t_lost, td[0])
            c.append(Check("largest true horizontal speed between the loss and touchdown "
                           "[m/s]", float(np.max(np.hypot(f.vel[w, 0], f.vel[w, 1]))),
                           "reported", True))
        return c

    return FaultCase(
        "textureless_region", "camera: a leg to 9 m north into a uniform ground "
        "(north 3..15 m, east -6..6 m)",
        "the tracker reports poor, then lost; the companion sends no vision and, 2 s later, "
        "no setpoints; the autopilot coasts and says so, holds level on the baro height and "
        f"lands after COM_POS_LAND_T ({pos_land_t:g} s); no crash", "camera", doc,
        (Action(t_leg, "mission", (MAV_COMP_ID_VIO, ((*target, 0.0),))),),
        {"COM_POS_LAND_T": pos_land_t, **CAMERA_LEG_PARAMS}, failsafe_landing=True,
        check=check)


def case_companion_restart(short: bool) -> FaultCase:
    """The companion killed in flight, started again, re-initialised by ``vslam init``."""
    t_kill, t_restart, t_init = 2.0, 3.0, 5.0
    doc = _base_doc("companion_restart", 24.0 if short else 36.0)

    def check(f: Flight) -> list[Check]:
        tk, tr, ti = f.hover_t(t_kill), f.hover_t(t_restart), f.hover_t(t_init)
        c = [at_most("vision taken in while the companion was down",
                     f.vision_received(tk + 0.1, tr), 0),
             within("autopilot: offboard lost after the kill [s]",
                    f.first_text(r"^Offboard lost", after_s=tk) - tk, 0.9, 1.2),
             at_most("autopilot: position lost after the kill [s]",
                     f.first_text(r"^Position lost", after_s=tk) - tk, 0.7),
             holds("companion started again and ready",
                   any(e["action"] == "restart" for e in f.driver_log),
                   next((f"ready after {e['ready_after_wall_s']} s wall" for e in f.driver_log
                         if e["action"] == "restart"), "no"))]
        init = f.action_results("vslam_init")
        c.append(holds("vslam init accepted by the new companion", init == [0], str(init)))
        t_ok = f.first_text(r"^VSLAM initialised", MAV_COMP_ID_VIO, ti)
        c.append(at_most("re-initialised after the command [s]", t_ok - ti, 8.0))
        back = float(f.vpe_t[f.vpe_t > tr].min()) if np.any(f.vpe_t > tr) else math.nan
        c.append(at_most("vision back after the command [s]", back - ti, 8.0))
        # the estimate coasted on the IMU while there was no vision: it jumps back by
        # what it drifted since the new map's first keyframe
        c.append(at_most("autopilot position jump when vision returned [m]",
                         _position_jump(f, back - 0.5, back + 3.0), 0.25))
        c.append(at_most("estimate re-converged: spread of estimate - truth, 1..5 s after "
                         "vision returned [m]", _offset_spread(f, back + 1.0, back + 5.0), 0.05))
        xy, z = _hold_excursion(f, tk, back + 4.0, tk)
        c.append(at_most("true horizontal excursion from the kill to 4 s after re-init [m]",
                         xy, 1.0))
        if len(f.records) >= 2:
            r2 = f.records[1]
            ok = (r2["vs_state"] == 2) & (r2["time_usec"] * 1e-6 > back + 2.0)
            if ok.any():
                c.append(at_most("new map's scale error at the end [%]",
                                 new_map_scale_error_pct(f, r2, ok), 5.0))
        c.append(holds("flight went on to the planned landing",
                       f.report.get("stop_reason", "").endswith("landed and disarmed")))
        return c

    return FaultCase(
        "companion_restart", f"camera: companion SIGKILLed at {t_kill:g} s, started again "
        f"at {t_restart:g} s, vslam init at {t_init:g} s",
        "the autopilot notices (offboard lost after COM_OF_LOSS_T, position lost after "
        "OBS_TIMEOUT), holds level on the baro height; the new companion accepts vslam init, "
        "re-initialises, vision returns without a position jump, the flight goes on",
        "camera", doc,
        (Action(t_kill, "kill", ("companion",)), Action(t_restart, "restart", ("companion",)),
         Action(t_init, "vslam_init")), killed=("companion",), check=check)


def case_link(short: bool) -> FaultCase:
    """20 % datagram loss and 100 ms more latency on the mocap's onboard link."""
    loss, latency = 0.2, 0.1
    doc = _base_doc("link_loss_latency", 15.0 if short else 30.0, settle_s=6.0)

    def check(f: Flight) -> list[Check]:
        c: list[Check] = []
        ps = f.proxy_stats or {}
        up = ps.get("to_autopilot", {})
        c.append(within("measured loss to the autopilot", float(up.get("loss_ratio", math.nan)),
                        0.14, 0.26))
        c.append(holds("vision taken in = delivered by the link",
                       abs(f.vpe_t.size - int(up.get("delivered", -1))) <= 1,
                       f"{f.vpe_t.size} in the tlog, {up.get('delivered')} delivered"))
        delay = f.vpe_t - f.vpe_capture_t
        c.append(within("vision delay capture -> autopilot, median [s]",
                        float(np.median(delay)) if delay.size else math.nan, 0.145, 0.16))
        rms = f.report.get("hover_rms_m", {})
        c.append(at_most("hover RMS x/y [m] (paper indoor 0.069)", rms.get("xy", math.nan),
                         0.069))
        c.append(at_most("hover RMS z [m]", rms.get("z", math.nan), 0.02))
        c.append(holds("no failsafe landing", not f.text_times(r"landing$", after_s=0)
                       or f.first_text(r"landing$", after_s=0) >= f.action_time("land")))
        c.append(Check("coasting episodes (position lost)",
                       float(len(f.text_times(r"^Position lost"))), "reported", True))
        return c

    return FaultCase(
        "link_loss_latency", f"{loss:.0%} datagram loss and {latency * 1e3:.0f} ms extra "
        "latency (sim time) on the onboard link (sitl.link_proxy, seeded)",
        "the observer's delay compensation takes the late samples, gaps are coasted; the "
        "hover stays inside the paper's indoor row; no failsafe", "mocap", doc,
        proxy=(loss, latency), check=check)


def case_baro_step(short: bool) -> FaultCase:
    """A 2 m step in the pressure sensor's reading while hovering on the camera."""
    t0, step = 4.0, 2.0
    doc = _base_doc("baro_step_2m", 16.0 if short else 30.0, timeline=[
        {"t_s": t0, "type": "baro_step", "offset_m": step}])

    def check(f: Flight) -> list[Check]:
        ts = f.hover_t(t0)
        xy, z = _hold_excursion(f, ts, f.sc.land_at_s, ts)
        c = [at_most("true height change after the step [m]", z, 0.1),
             at_most("true horizontal drift after the step [m]", xy, 0.1)]
        rec = f.records[0] if f.records else None
        if rec is not None and rec["time_usec"].size:
            tr = rec["time_usec"] * 1e-6
            pre = (tr > ts - 2) & (tr < ts)
            end = (tr > f.sc.land_at_s - 2) & (tr < f.sc.land_at_s)
            db = float(np.nanmean(rec["bias_m"][end]) - np.nanmean(rec["bias_m"][pre]))
            c.append(within("scale EKF's pressure bias took the step [m]", db, step - 0.3,
                            step + 0.3))
        s = f.report.get("scale", {})
        c.append(at_most("scale error at the end [%]", s.get("error_pct", math.nan), 3.0))
        # until the land command: the camera loses the floor in the last decimetres down
        c.append(holds("no failsafe, no tracking loss until the land command",
                       not [t for t in f.text_times(r"lost", src=None, after_s=ts)
                            if t < f.sc.land_at_s]))
        return c

    return FaultCase(
        "baro_step_2m", f"pressure sensor reads {step:g} m higher from {t0:g} s (camera)",
        "the vision height holds the vehicle; the scale EKF takes the step into its pressure "
        "bias (the vehicle does not move, the scale stays right)", "camera", doc, check=check)


def case_gcs_lost(short: bool) -> FaultCase:
    """The ground station goes silent while the autopilot flies its mission."""
    t_mission, t_silent, silent_s = 1.0, 2.0, 12.0
    items = ((1.5, 0.0, -1.4, 1.0), (1.5, 1.5, -1.4, 1.0), (0.0, 1.5, -1.4, 1.0),
             (0.0, 0.0, -1.4, 1.0))
    doc = _base_doc("gcs_link_lost", t_silent + silent_s + (4.0 if short else 10.0),
                    settle_s=6.0)

    def check(f: Flight) -> list[Check]:
        t0, t1 = f.hover_t(t_silent), f.hover_t(t_silent + silent_s)
        modes = f.mode_changes(t0, t1)
        bad = [mode_name(m) for _, m in modes
               if (m >> 16) & 0xFF == PX4_AUTO and (m >> 24) in (PX4_AUTO_RTL, PX4_AUTO_LAND)]
        reached_in = [s for t, s, comp in f.reached if t0 <= t < t1 and comp == 1]
        reached = sorted({s for _, s, comp in f.reached if comp == 1})
        seen = f"{mode_name(f.mode_at(t0))} at the start" + "".join(
            f", {mode_name(m)} at {t:.1f} s" for t, m in modes)
        return [
            holds("mode kept during the silence (no RTL, no land)", not bad, seen),
            at_least("waypoints reached during the silence", len(reached_in), 2),
            holds("whole mission flown", reached == list(range(len(items))), str(reached)),
            holds("commands accepted after the link returned", f.action_results("land") == [0],
                  str(f.action_results("land"))),
        ]

    return FaultCase(
        "gcs_link_lost", f"ground station silent (no HEARTBEAT, no command) for "
        f"{silent_s:g} s during a mission (mocap)",
        "as PX4 with NAV_DLL_ACT = 0 (its default): the vehicle keeps flying its mode, the "
        "mission goes on; commands work again when the link returns", "mocap", doc,
        (Action(0.0, "gcs_heartbeat"), Action(t_mission, "mission", (1, items)),
         Action(t_silent, "gcs_silence", (silent_s,))), check=check)


def case_offboard_stopped(short: bool) -> FaultCase:
    """The ground's offboard setpoint stream stops: hold, then land after COM_OF_LAND_T."""
    t_stream, t_mode, t_stop = 0.0, 0.5, 5.0
    target = (1.0, 0.0, -1.4)
    of_loss, of_land = 1.0, 4.0
    doc = _base_doc("offboard_stream_stopped", 16.0 if short else 24.0, settle_s=6.0)

    def check(f: Flight) -> list[Check]:
        ts = f.hover_t(t_stop)
        last_sp = next((e["last_setpoint_t_s"] for e in f.driver_log
                        if e["action"] == "offboard_stop"), math.nan)
        lost = f.first_text(r"^Offboard lost: holding", after_s=ts)
        land = f.first_text(r"^Offboard lost: landing", after_s=ts)
        pre = f.window(ts - 0.5, ts)
        p = f.pos[pre].mean(axis=0) if pre.any() else np.full(3, math.nan)
        c = [holds("offboard accepted", f.action_results("offboard_mode") == [0]),
             at_most("at the setpoint when the stream stopped [m]",
                     float(np.linalg.norm(p - np.array(target))), 0.1),
             within("hold after COM_OF_LOSS_T from the last setpoint [s]", lost - last_sp,
                    of_loss, of_loss + 0.05),
             within("land after COM_OF_LAND_T of holding [s]", land - lost, of_land - 0.05,
                    of_land + 0.05)]
        xy, z = _hold_excursion(f, lost, land, ts)
        c.append(at_most("true drift while holding [m]", max(xy, z), 0.1))
        c.append(holds("disarmed after landing", bool(f.text_times(r"^Disarmed after landing",
                                                                   after_s=ts))))
        return c

    return FaultCase(
        "offboard_stream_stopped", f"ground's 20 Hz offboard setpoint stream (1 m north) "
        f"stops at {t_stop:g} s (mocap)",
        f"after COM_OF_LOSS_T ({of_loss:g} s) the autopilot holds where it is (AUTO.LOITER), "
        f"after COM_OF_LAND_T ({of_land:g} s) it lands softly and disarms", "mocap", doc,
        (Action(t_stream, "offboard_stream", target), Action(t_mode, "offboard_mode"),
         Action(t_stop, "offboard_stop")),
        {"COM_OF_LOSS_T": of_loss, "COM_OF_LAND_T": of_land}, failsafe_landing=True,
        check=check)


def case_vslam_reset_leg(short: bool) -> FaultCase:
    """A VSLAM reset while the companion flies a leg; then the mission is started again."""
    t_mission, t_reset, t_resume = 1.0, 2.5, 12.0
    items = ((2.0, 0.0, -1.4, 1.0), (0.0, 0.0, -1.4, 1.0))
    doc = _base_doc("vslam_reset_waypoint_leg", t_resume + (14.0 if short else 24.0))

    def check(f: Flight) -> list[Check]:
        tr, tres = f.hover_t(t_reset), f.hover_t(t_resume)
        c = [holds("reset accepted", f.action_results("vslam_reset") == [0])]
        v = np.hypot(f.vel[:, 0], f.vel[:, 1])
        k = int(np.clip(np.searchsorted(f.t, tr), 0, len(f.t) - 1))
        c.append(at_least("true speed at the reset (on the leg) [m/s]", float(v[k]), 0.2))
        t_ok = f.first_text(r"^VSLAM initialised", MAV_COMP_ID_VIO, tr)
        c.append(at_most("re-initialised after the reset [s]", t_ok - tr, 8.0))
        back = float(f.vpe_t[f.vpe_t > tr + 0.2].min()) if np.any(f.vpe_t > tr + 0.2) \
            else math.nan
        # the estimate dead-reckoned on the IMU while the map was rebuilt (OBS_DR_TOUT 5 s:
        # 7 cm; with the former 2 s and level flight after it, 0.8 m): it jumps back by what
        # it drifted since the new map's first keyframe
        c.append(at_most("autopilot position jump when vision returned (dead-reckoned "
                         "meanwhile) [m]", _position_jump(f, back - 0.5, back + 3.0), 0.25))
        c.append(at_most("estimate re-converged: spread of estimate - truth, 1..5 s after "
                         "vision returned [m]", _offset_spread(f, back + 1.0, back + 5.0), 0.05))
        xy, _ = _hold_excursion(f, tr, back + 2.0, tr)
        c.append(at_most("true excursion from the reset point to 2 s after vision [m]", xy,
                         2.0))
        res = f.action_results("mission_start")
        c.append(holds("mission started again", res[-1:] == [0], str(res)))
        reached = sorted({s for t, s, comp in f.reached if t > tres and comp == MAV_COMP_ID_VIO})
        c.append(holds("whole mission flown after the restart", reached == [0, 1],
                       str(reached)))
        return c

    return FaultCase(
        "vslam_reset_waypoint_leg", f"camera: vslam reset {t_reset - t_mission:g} s into a "
        "2 m leg flown by the companion",
        "the companion drops the map and re-initialises at once (the autopilot flies level on "
        "the baro height meanwhile); vision returns without a position jump; the mission can "
        "be started again and is flown", "camera", doc,
        (Action(t_mission, "mission", (MAV_COMP_ID_VIO, items)), Action(t_reset, "vslam_reset"),
         Action(t_resume, "mission", (MAV_COMP_ID_VIO, items))),
        dict(CAMERA_LEG_PARAMS), check=check)


def all_cases(short: bool) -> list[FaultCase]:
    """Every fault case, in the order of the table."""
    return [case_vision_dropout(2.0, short), case_vision_dropout(10.0, short),
            case_textureless(short), case_companion_restart(short), case_link(short),
            case_baro_step(short), case_gcs_lost(short), case_offboard_stopped(short),
            case_vslam_reset_leg(short)]


# ------------------------------------------------------------------------------ running
def _scan_tracebacks(out: Path) -> list[str]:
    bad = []
    for p in sorted(out.glob("*.log")):
        try:
            if "Traceback (most recent call last)" in p.read_text(errors="replace"):
                bad.append(p.name)
        except OSError:
            pass
    return bad


def fly_case(case: FaultCase, out: Path, sampler_period_s: float = 0.0,
             on_sample: Callable[[float, list[Child]], None] | None = None) -> Flight:
    """Fly one case into ``out`` and load what it left behind (no checks yet)."""
    out.mkdir(parents=True, exist_ok=True)
    scen = out / "scenario.json"
    scen.write_text(json.dumps(case.scenario, indent=1))
    sc = load_scenario(scen)
    camera = case.vision == "camera"
    if camera:
        sc = sc.with_overrides(init_s=CAMERA_INIT_S)
    af = load_airframe(sc.airframe)
    params = autopilot_params(af)
    params.update({"MIS_TAKEOFF_ALT": sc.takeoff_alt_m, **home_params(sc), **case.params})
    ports = Ports.isolated()
    proxy_port = free_port(socket.SOCK_DGRAM) if case.proxy else 0
    opt = StackOptions(
        speed=0.0, sync_clients=2 + (1 if case.proxy else 0),
        sim_extra=("--scenario", str(scen)) + (("--camera-rate-hz", "10") if camera else ())
        + case.sim_extra,
        autopilot_extra=("--tlog-base-usec", str(TLOG_BASE_USEC)),
        mocap_extra=("--rate-hz", "10", "--noise-m", "0.01", "--latency", "0.05")
        + (("--autopilot", f"127.0.0.1:{proxy_port}") if case.proxy else ()),
        vision=case.vision, companion_extra=("--latency", "0.05", "--rate-hz", "10"))
    children: list[Child] = []
    procs = ProcessControl(children, out)
    error = ""
    wall0 = time.monotonic()
    driver: FaultDriver | None = None
    exits: dict[str, int | None] = {}
    try:
        start_stack(sc, params, ports, out, opt, children)
        if case.proxy:
            loss, lat = case.proxy
            px = Child("link_proxy", [
                sys.executable, "-m", "sitl.link_proxy", "--listen", f"127.0.0.1:{proxy_port}",
                "--autopilot", f"127.0.0.1:{ports.onboard_bind}", "--sync",
                f"127.0.0.1:{ports.sync}", "--loss", str(loss), "--latency", str(lat),
                "--seed", str(sc.seed + 104729), "--stats-out", str(out / "link_proxy.json")],
                out / "link_proxy.log")
            children.append(px)
            px.wait_line("link_proxy: ready", 60)
        sampler = (lambda t: on_sample(t, children)) if on_sample is not None else None
        driver = FaultDriver(sc, ports, case.actions, camera, procs, sampler,
                             sampler_period_s or 10.0)
        print(f"sitl faults: {case.name}: flying (logs in {out})", file=sys.stderr, flush=True)
        driver.serve(ports.sync)
        children[0].proc.wait(timeout=120)
    except (LaunchError, OSError, subprocess.TimeoutExpired) as exc:
        failed = [c for c in children if c.proc.poll() not in (None, 0)
                  and c not in procs.killed]
        error = str(exc) + "".join(f"\n{c.name} failed (exit {c.proc.returncode}):\n{c.tail()}"
                                   for c in failed)
    except KeyboardInterrupt:
        for c in reversed(children):
            c.stop()
        raise
    except Exception as exc:  # noqa: BLE001 - a broken case fails its row, not the table
        error = f"{type(exc).__name__}: {exc}"
    finally:
        deadline = time.monotonic() + 15.0
        for c in children:
            if c in procs.killed:
                continue
            try:
                c.proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
            key = c.name if c.name not in exits else f"{c.name} (restarted)"
            exits[key] = c.proc.poll()
        for c in reversed(children):
            c.stop()
    wall = time.monotonic() - wall0
    report: dict[str, Any] = {}
    if (out / "truth.npz").exists() and (out / "flight.tlog").exists():
        try:
            report = build_report(sc, out / "truth.npz", out / "flight.tlog", case.vision, wall,
                                  out / "companion.npz" if camera else None)
        except (ValueError, KeyError, IndexError, OSError) as exc:
            error = error or f"report: {exc}"
    report["wall_time_s"] = wall
    (out / "report.json").write_text(json.dumps(report, indent=2, default=str))
    f = Flight(case, sc, params, out, report, error, driver.log if driver else [], exits,
               _scan_tracebacks(out))
    load_flight(f)
    return f


@dataclass(frozen=True)
class CaseResult:
    """A flown case and its checks."""

    case: FaultCase
    checks: tuple[Check, ...]
    sim_time_s: float
    wall_time_s: float

    @property
    def passed(self) -> bool:
        """Every check held."""
        return all(c.ok for c in self.checks)

    def as_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {"name": self.case.name, "fault": self.case.fault,
                "expected": self.case.expected, "vision": self.case.vision,
                "passed": self.passed, "sim_time_s": self.sim_time_s,
                "wall_time_s": round(self.wall_time_s, 1),
                "checks": [c.as_dict() for c in self.checks]}


def evaluate(f: Flight) -> CaseResult:
    """The case's own checks, then the common ones."""
    checks: list[Check] = []
    if f.case.check is not None and f.t.size:
        try:
            checks += f.case.check(f)
        except (ValueError, IndexError, KeyError) as exc:
            checks.append(holds("case checks could run", False, f"{type(exc).__name__}: {exc}"))
    checks += common_checks(f)
    return CaseResult(f.case, tuple(checks), float(f.t[-1]) if f.t.size else 0.0,
                      float(f.report.get("wall_time_s", 0.0)))


def run_cases(cases: Sequence[FaultCase], out: Path) -> list[CaseResult]:
    """Fly and check each case in ``out/<name>``; writes the table after each one."""
    results: list[CaseResult] = []
    for case in cases:
        res = evaluate(fly_case(case, out / case.name))
        results.append(res)
        print(f"sitl faults: {case.name}: {'pass' if res.passed else 'FAIL'} "
              f"({res.sim_time_s:.0f} s sim, {res.wall_time_s:.0f} s wall)", file=sys.stderr,
              flush=True)
        write_table(results, out)
    return results


def _summary(r: CaseResult, n: int = 4) -> str:
    fails = [c for c in r.checks if not c.ok]
    show = fails if fails else [c for c in r.checks if not c.rule == "yes"][:n]
    return "; ".join(f"{c.what}: {_fmt(c.value)}" + ("" if c.ok else f" (needs {c.rule})")
                     for c in show)


def write_table(results: Sequence[CaseResult], out: Path) -> None:
    """``out/faults.md`` and ``out/faults.json``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "faults.json").write_text(json.dumps(
        {"passed": all(r.passed for r in results), "cases": [r.as_dict() for r in results]},
        indent=1))
    lines = ["# Fault table (`sitl faults`)", "",
             f"{sum(r.passed for r in results)} of {len(results)} cases pass.", "",
             "| case | fault | expected | result | measured |", "|---|---|---|---|---|"]
    for r in results:
        lines.append(f"| `{r.case.name}` | {r.case.fault} | {r.case.expected} | "
                     f"{'pass' if r.passed else '**FAIL**'} | {_summary(r)} |")
    for r in results:
        lines += ["", f"## `{r.case.name}`: {'pass' if r.passed else 'FAIL'}", "",
                  f"{r.case.fault}. Expected: {r.case.expected}. "
                  f"{r.sim_time_s:.1f} s sim, {r.wall_time_s:.0f} s wall, vision "
                  f"{r.case.vision}.", "", "| check | measured | rule | |", "|---|---|---|---|"]
        for c in r.checks:
            lines.append(f"| {c.what} | {_fmt(c.value)} | {c.rule} | "
                         f"{'ok' if c.ok else '**FAIL**'} |")
    (out / "faults.md").write_text("\n".join(lines) + "\n")


# ------------------------------------------------------------------------------ soak
def soak_case(duration_s: float = 1800.0) -> FaultCase:
    """A camera waypoint flight (the companion's navigator) of ``duration_s`` sim time: a
    1.5 m square at 1.4 m, 1 s hold at each corner, as many laps as fit."""
    square = ((1.5, 0.0), (1.5, 1.5), (0.0, 1.5), (0.0, 0.0))
    n_items = min(480, max(4, int(duration_s / 4.0)))
    items = tuple((*square[i % 4], -1.4, 1.0) for i in range(n_items))
    doc = _base_doc("soak", duration_s)
    return FaultCase("soak", f"{duration_s / 60:.0f} min camera waypoint flight",
                     "resident memory of every process flat after the first minutes; "
                     "keyframes within the cap; the tlog readable to its end", "camera", doc,
                     (Action(1.0, "mission", (MAV_COMP_ID_VIO, items)),),
                     dict(CAMERA_LEG_PARAMS),
                     # the truth record is held in memory: 10 Hz keeps it out of the figures
                     sim_extra=("--record-rate-hz", "10"))


def record_mib_per_min(n_floats: int, rate_hz: float, container: type = list) -> float:
    """Memory [MiB per minute] that a recorder keeping one ``container`` of ``n_floats``
    Python floats per sample at ``rate_hz`` grows by (the sim's truth record, the
    companion's ``--record``, both held in memory until the process exits)."""
    row = container(float(i) + 0.5 for i in range(n_floats))
    per_row = sys.getsizeof(row) + n_floats * sys.getsizeof(1.5) + 8  # + the outer list's slot
    return per_row * rate_hz * 60.0 / 2**20


def memory_checks(samples: Sequence[tuple[float, str, float]], t_settle_s: float,
                  t_end_s: float, settle_min: float,
                  allowance_mib_per_min: dict[str, float] | None = None,
                  max_excess_mib_per_10min: float = 2.0) -> list[Check]:
    """Per process, from (sim time [s], name, resident memory [MiB]) samples: the memory at
    ``t_settle_s`` and at the end and the least-squares slope over [t_settle_s, t_end_s]
    (reported), and the slope beyond the process's known recorder growth
    (``allowance_mib_per_min``, by process name) [MiB per 10 min] (asserted)."""
    allow = allowance_mib_per_min or {}
    checks: list[Check] = []
    for name in sorted({n for _, n, _ in samples}):
        ts = np.array([t for t, n, _ in samples if n == name])
        rss = np.array([r for _, n, r in samples if n == name])
        m = (ts >= t_settle_s) & (ts <= t_end_s)
        if m.sum() < 3:
            checks.append(holds(f"{name}: memory sampled after the first minutes", False,
                                f"{int(m.sum())} samples"))
            continue
        slope = float(np.polyfit(ts[m] / 60.0, rss[m], 1)[0])
        a = allow.get(name, 0.0)
        checks.append(Check(f"{name}: resident memory at {settle_min:g} min / at the end [MiB]; "
                            "growth [MiB per 10 min] (of it, its recorder)",
                            f"{rss[m][0]:.1f} / {rss[m][-1]:.1f} (peak {rss.max():.1f}); "
                            f"{10 * slope:.2f} ({10 * a:.2f})", "reported", True))
        checks.append(at_most(f"{name}: growth after {settle_min:g} min beyond its recorder "
                              "[MiB per 10 min]", (slope - a) * 10.0, max_excess_mib_per_10min))
    return checks


def run_soak(out: Path, duration_s: float = 1800.0, settle_min: float = 5.0) -> CaseResult:
    """Fly :func:`soak_case`, sampling every process's resident memory every 10 s of sim
    time; checks: memory growth after ``settle_min`` minutes, keyframes, tlog."""
    import psutil

    samples: list[tuple[float, str, float]] = []

    def sample(t_s: float, children: list[Child]) -> None:
        for c in children:
            if c.proc.poll() is None:
                try:
                    rss = psutil.Process(c.proc.pid).memory_info().rss / 2**20
                except psutil.Error:
                    continue
                samples.append((t_s, c.name, rss))

    case = soak_case(duration_s)
    f = fly_case(case, out / "soak", 10.0, sample)
    (out / "soak" / "memory.json").write_text(json.dumps(samples))
    t_settle = f.sc.hover_start_s + settle_min * 60.0
    t_end = f.sc.land_at_s
    allowance = {"sim": record_mib_per_min(15, 10.0, tuple),
                 "companion": record_mib_per_min(21, 10.0, list)}
    checks = memory_checks(samples, t_settle, t_end, settle_min, allowance)
    rec = f.records[0] if f.records else None
    if rec is not None and rec["time_usec"].size:
        tr = rec["time_usec"] * 1e-6
        kf, pts = rec["keyframes"], rec["map_points"]
        checks.append(at_most("keyframes, max", float(np.max(kf)), MAPPER_KEYFRAME_CAP))
        late = tr >= t_settle
        early = (tr >= f.sc.hover_start_s) & (tr < t_settle)
        if late.any() and early.any():
            checks.append(Check("map points, max first minutes / after",
                                f"{np.max(pts[early]):.0f} / {np.max(pts[late]):.0f}",
                                "reported", True))
            checks.append(at_most("map points after the first minutes over their max before",
                                  float(np.max(pts[late]) / max(1.0, np.max(pts[early]))), 1.2))
        lost = time_in_s(tr, rec["vs_qual"] == VS_QUAL_CODES["lost"], tr >= f.sc.hover_start_s)
        checks.append(Check("tracking lost [s of flight]", lost, "reported", True))
    reached = [s for _, s, comp in f.reached if comp == MAV_COMP_ID_VIO]
    # a 1.5 m leg at 0.5 m/s and a 1 s hold: a waypoint every ~5 s while the mission flies
    checks.append(at_least("waypoints reached (one per 10 s of flight at least)",
                           float(len(reached)), (t_end - f.sc.hover_start_s) / 10.0))
    checks += common_checks(f)
    res = CaseResult(case, tuple(checks), float(f.t[-1]) if f.t.size else 0.0,
                     float(f.report.get("wall_time_s", 0.0)))
    write_table([res], out / "soak")
    return res


# ------------------------------------------------------------------------------ CLI
def add_parser(sub: Any) -> None:
    """The ``sitl faults`` subcommand (``sub``: the launcher's subparsers)."""
    p = sub.add_parser("faults", help="fly the fault cases and write DIR/faults.md")
    p.add_argument("--out", default="out/faults", help="output directory")
    p.add_argument("--short", action="store_true", help="the CI form (shorter windows)")
    p.add_argument("--case", action="append", default=[], metavar="NAME",
                   help="fly only this case (repeatable); --list shows the names")
    p.add_argument("--list", action="store_true", help="list the cases and exit")
    p.add_argument("--soak", action="store_true",
                   help="fly the 30-minute camera waypoint soak instead (10+ min wall)")
    p.add_argument("--soak-minutes", type=float, default=30.0, help="soak length [min, sim]")


def main(args: argparse.Namespace) -> int:
    """``sitl faults``: 0 when every case passed, 1 otherwise, 2 for a usage error."""
    cases = all_cases(args.short)
    if args.list:
        for c in cases:
            print(f"{c.name}: {c.fault}")
        return 0
    out = Path(args.out)
    try:
        if args.soak:
            if not args.soak_minutes > 0:
                print("sitl: error: --soak-minutes must be positive", file=sys.stderr)
                return 2
            res = run_soak(out, args.soak_minutes * 60.0)
            print((out / "soak" / "faults.md").read_text())
            return 0 if res.passed else 1
        names = {c.name for c in cases}
        unknown = [n for n in args.case if n not in names]
        if unknown:
            print(f"sitl: error: unknown case {unknown[0]!r} (sitl faults --list)",
                  file=sys.stderr)
            return 2
        pick = [c for c in cases if not args.case or c.name in args.case]
        results = run_cases(pick, out)
    except ConfigError as exc:
        print(f"sitl: error: {exc}", file=sys.stderr)
        return 2
    print((out / "faults.md").read_text())
    return 0 if all(r.passed for r in results) else 1
