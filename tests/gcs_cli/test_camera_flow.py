"""`gcs` alone flies a camera SITL with the real companion (`sitl up --vision camera`).

GIVEN one `sitl up --vision camera --isolated --speed 0` for the module: the sim renders the
     downward camera, the autopilot flies, `python -m companion` tracks (in frame lockstep);
     `gcs --connect udpin://127.0.0.1:<GCS port> --json ...` run in-process
WHEN gcs tunes the flight (MPC_TILTMAX_AIR, MPC_ACC_HOR_MAX, MPC_XY_VEL_MAX,
     RTL_RETURN_ALT), switches to ALTCTL, arms, takes off to 1.4 m on height alone, starts
     the VSLAM (the companion climbs, makes the map and switches to OFFBOARD), uploads a
     four-waypoint QGroundControl .plan to the companion (component 197) and flies it,
     resets the VSLAM in flight, returns to launch (AUTO.RTL) and lands;
     `gcs dashboard --once --json` reads the companion's Zenoh telemetry in flight
THEN every command exits 0 with the state it waited for, and the sim's truth
     (HIL_STATE_QUATERNION in the autopilot's tlog, read while it is written) shows each
     step: on the ground, 1.4 m up, hovering on vision, each waypoint reached within the
     new limits (reference speed, tilt), within 0.3 m of its place through the reset (the
     old map holds it while the new one is made) and hovering on the
     new map (vision back with the next reset counter), back over the take-off point at no
     more than RTL_RETURN_ALT, landed and disarmed there. Afterwards: the autopilot's
     LOCAL_POSITION_NED never stepped by 0.1 m through the reset.

The steps share one flight, but each brings it to the stage it needs first
(``ensure(fl, stage)``: fresh on the ground, airborne on height, hovering on vision, back
over home, landed), by flying the steps before it, or by a new `sitl up` when the flight
is past that stage, was stopped or broke in a failed step; so each test runs alone
(``pytest -k``) and in any order (pytest-randomly), and in file order it is one flight.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from companion.init_procedure import InitParams  # noqa: E402
from gcs_cli import cli, plan  # noqa: E402
from tests.sitl import sitl_up  # noqa: E402
from wire.px4_modes import mode_name  # noqa: E402

HOVER_M = 1.4  # take-off height [m] (the VSLAM init holds it afterwards)
INIT_CLIMB_M = InitParams.climb_m  # the companion's VSLAM init climb (its --climb default)
SQUARE_M = 0.5  # side of the waypoint square [m]
VEL_MAX_MPS = 0.3  # MPC_XY_VEL_MAX set by gcs before the mission
ACC_MAX_MPS2 = 0.5  # MPC_ACC_HOR_MAX: gentle manoeuvres
# MPC_TILTMAX_AIR: the tracker (no gyro-aided prediction) loses the map in fast attitude
# changes; the default 35 deg let the correction after the first vision fix tilt 35 deg
TILT_MAX_DEG = 6.0
RTL_ALT_M = 1.6  # RTL_RETURN_ALT: stay where the map was made
MAV_FRAME_LOCAL_NED = 1


# -- the sim's truth and the autopilot's estimate, from the tlog as it is written ---------
class TlogTail:
    """Reads the autopilot's .tlog while it grows; keeps the truth (HIL_STATE_QUATERNION),
    the estimate (LOCAL_POSITION_NED), the vision (VISION_POSITION_ESTIMATE) and the modes
    (HEARTBEAT of component 1) and the reference model's velocity (POSITION_TARGET_LOCAL_NED),
    all on the sim clock [s]."""

    WANTED = {mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION,
              mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
              mavlink.MAVLINK_MSG_ID_VISION_POSITION_ESTIMATE,
              mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
              mavlink.MAVLINK_MSG_ID_HEARTBEAT}

    def __init__(self, path: Path) -> None:
        self.path = path
        self._f: Any = None
        self._buf = b""
        self._mav = mavlink.MAVLink(None)
        self.origin: tuple[float, float, float] | None = None  # start: lat, lon, alt
        # t, north, east, up [m], vn, ve [m/s], tilt [deg]
        self.truth: list[tuple[float, ...]] = []
        self.est: list[tuple[float, ...]] = []  # t, x, y, z [m, NED]
        self.vision: list[tuple[float, ...]] = []  # t, x, y, z, reset_counter
        self.reference: list[tuple[float, ...]] = []  # t, vx, vy [m/s]: the reference model
        self.modes: list[tuple[float, str, bool]] = []  # t, PX4 mode, armed
        self.now_s = 0.0  # the newest record's sim time

    def poll(self) -> None:
        """Read what was appended since the last call."""
        if self._f is None:
            if not self.path.exists():
                return
            self._f = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        buf = self._buf + self._f.read()
        i, n = 0, len(buf)
        while n - i >= 8 + 10:
            magic = buf[i + 8]
            if magic == 0xFD:
                size = 12 + buf[i + 9] + (13 if buf[i + 10] & 1 else 0)
                msgid = buf[i + 15] | buf[i + 16] << 8 | buf[i + 17] << 16
            elif magic == 0xFE:
                size, msgid = 8 + buf[i + 9], buf[i + 13]
            else:
                raise AssertionError(f"{self.path}: not a tlog record at byte {i}")
            if n - i < 8 + size:
                break
            if msgid in self.WANTED:
                try:
                    m = self._mav.decode(bytearray(buf[i + 8:i + 8 + size]))
                except mavlink.MAVError:
                    m = None
                if m is not None:
                    self._note(m)
            i += 8 + size
        self._buf = buf[i:]

    def _note(self, m: Any) -> None:
        t = m.get_type()
        if t == "HIL_STATE_QUATERNION":
            lat, lon, alt = m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3
            if self.origin is None:
                self.origin = (lat, lon, alt)
            n, e = plan.local_of(lat, lon, self.origin)
            ts = m.time_usec * 1e-6
            _, qx, qy, _ = m.attitude_quaternion
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (qx * qx + qy * qy)))))
            self.truth.append((ts, n, e, alt - self.origin[2], m.vx * 0.01, m.vy * 0.01, tilt))
            self.now_s = max(self.now_s, ts)
        elif m.get_srcComponent() != 1 and t != "VISION_POSITION_ESTIMATE":
            return
        elif t == "LOCAL_POSITION_NED":
            self.est.append((m.time_boot_ms * 1e-3, m.x, m.y, m.z))
        elif t == "VISION_POSITION_ESTIMATE":
            self.vision.append((m.usec * 1e-6, m.x, m.y, m.z, m.reset_counter))
        elif t == "POSITION_TARGET_LOCAL_NED":
            self.reference.append((m.time_boot_ms * 1e-3, m.vx, m.vy))
        elif t == "HEARTBEAT":
            self.modes.append((self.now_s, mode_name(m.custom_mode),
                               bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)))

    def advance(self, dt_s: float = 0.6, timeout_s: float = 20.0) -> float:
        """Read until the log has moved ``dt_s`` of sim time on; returns its time [s]."""
        self.poll()
        until = self.now_s + dt_s
        deadline = time.monotonic() + timeout_s
        while self.now_s < until:
            assert time.monotonic() < deadline, f"the tlog stopped at t={self.now_s:.1f} s"
            time.sleep(0.1)
            self.poll()
        return self.now_s

    def truth_between(self, t0_s: float, t1_s: float = math.inf) -> np.ndarray:
        """Truth rows (t, n, e, up, vn, ve, tilt) with t0 <= t <= t1."""
        a = np.array(self.truth)
        return a[(a[:, 0] >= t0_s) & (a[:, 0] <= t1_s)]

    def est_between(self, t0_s: float, t1_s: float = math.inf) -> np.ndarray:
        """LOCAL_POSITION_NED rows (t, x, y, z) with t0 <= t <= t1."""
        a = np.array(self.est)
        return a[(a[:, 0] >= t0_s) & (a[:, 0] <= t1_s)]

    def offset_ne(self, t0_s: float, t1_s: float) -> tuple[np.ndarray, float]:
        """Mean truth-minus-estimate north/east [m] over a window (the VSLAM frame's origin
        in the truth frame) and the spread of that difference [m]."""
        tr = self.truth_between(t0_s, t1_s)
        es = self.est_between(t0_s - 0.1, t1_s + 0.1)
        assert len(tr) > 10 and len(es) > 5, "no truth or estimate in the window"
        idx = np.clip(np.searchsorted(es[:, 0], tr[:, 0]), 0, len(es) - 1)
        d = tr[:, 1:3] - es[idx, 1:3]
        return d.mean(axis=0), float(np.max(np.linalg.norm(d - d.mean(axis=0), axis=1)))

    def close(self) -> None:
        if self._f is not None:
            self._f.close()


# -- the flight ---------------------------------------------------------------------------
#: The flight's stages, in the order one flight passes them; a stage is left only forward.
STAGES = ("fresh", "airborne", "vision", "home", "landed")


class Flight:
    """The module's `sitl up` (started again when a test needs a stage the running flight
    is past) and what its steps learnt: ``stage`` (one of STAGES, or "broken" after a step
    failed, "stopped" after the SITL was stopped) and ``notes``."""

    def __init__(self, tmp_path_factory: pytest.TempPathFactory) -> None:
        self._factory = tmp_path_factory
        self.proc: subprocess.Popen[bytes] | None = None
        self.out = Path()
        self.gcs_remote = self.zenoh = 0
        self.tail = TlogTail(Path("/nonexistent"))
        self.stage = "stopped"
        self.notes: dict[str, Any] = {}

    def start(self) -> None:
        """A new `sitl up --vision camera --isolated --speed 0` (the old one stopped)."""
        self.stop()
        self.out = self._factory.mktemp("camera_flow")
        self.proc, ports = sitl_up.start_up_logged(self.out, "--vision", "camera", "--speed",
                                                   "0")
        assert ports.zenoh is not None, "sitl up --vision camera printed no Zenoh port"
        self.gcs_remote, self.zenoh = ports.gcs_remote, ports.zenoh
        self.tail = TlogTail(self.out / "flight.tlog")
        self.stage, self.notes = "fresh", {}

    def stop(self) -> int | None:
        """Ctrl-C the running `sitl up`; its exit status (None if none ran)."""
        self.tail.close()
        if self.proc is None:
            return None
        rc = sitl_up.stop_up(self.proc)
        self.proc, self.stage = None, "stopped"
        return rc

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None


@pytest.fixture(scope="module")
def fl(tmp_path_factory):
    flight = Flight(tmp_path_factory)
    yield flight
    flight.stop()


@contextlib.contextmanager
def flying(fl: Flight):
    """A step that moves the vehicle: if it fails, the flight is in no known stage."""
    try:
        yield
    except BaseException:
        fl.stage = "broken"
        raise


def ensure_running(fl: Flight) -> None:
    """A SITL in a known stage (a new one after a stop or a broken step)."""
    if not fl.running or fl.stage not in STAGES:
        fl.start()


def ensure(fl: Flight, stage: str) -> None:
    """Bring the shared flight to ``stage``: fly the steps from where it is; a new SITL
    (from "fresh") when it is past ``stage``, stopped or broken. Idempotent."""
    ensure_running(fl)
    if STAGES.index(fl.stage) > STAGES.index(stage):
        fl.start()
    while fl.stage != stage:
        nxt = STAGES[STAGES.index(fl.stage) + 1]
        with flying(fl):
            STEPS[nxt](fl)
        fl.stage = nxt


def ok(fl: Flight, *args: str) -> dict[str, Any]:
    """`gcs --connect udpin://127.0.0.1:<GCS port> --json ARGS` in this process; must
    succeed."""
    return sitl_up.gcs_ok(fl.gcs_remote, *args)


def wait_status(fl: Flight, cond: Callable[[dict[str, Any]], bool], what: str,
                timeout_s: float) -> dict[str, Any]:
    """Poll `gcs status` until ``cond(status)`` (fails with the companion's log)."""
    return sitl_up.wait_status(fl.gcs_remote, cond, what, timeout_s, fl.out)


def settle(fl: Flight, timeout_s: float = 30.0, speed_mps: float = 0.1) -> float:
    """Wait until the truth has been slower than ``speed_mps`` for a second (a correction
    at the tilt limit takes a few seconds); the sim time then [s]."""
    deadline = time.monotonic() + timeout_s
    while True:
        t = fl.tail.advance(0.5)
        tr = fl.tail.truth_between(t - 1.0, t)
        if np.hypot(tr[:, 4], tr[:, 5]).max() < speed_mps:
            return t
        assert time.monotonic() < deadline, (
            f"still moving at {np.hypot(tr[:, 4], tr[:, 5]).max():.2f} m/s")


def hover_check(fl: Flight, t0_s: float, t1_s: float, height_m: float,
                band_m: float = 0.25) -> np.ndarray:
    """The truth over [t0, t1]: slow (< 0.2 m/s) and at ``height_m`` (within ``band_m``)."""
    tr = fl.tail.truth_between(t0_s, t1_s)
    assert len(tr) > 10
    speed = np.hypot(tr[:, 4], tr[:, 5])
    assert speed.max() < 0.2, f"not hovering: horizontal speed up to {speed.max():.2f} m/s"
    assert np.all(np.abs(tr[:, 3] - height_m) < band_m), (
        f"height {tr[:, 3].min():.2f}..{tr[:, 3].max():.2f} m, wanted {height_m} m")
    return tr


# -- the steps: each checks what it did; ensure() flies them to reach a stage --------------
TUNING = (("MPC_TILTMAX_AIR", TILT_MAX_DEG), ("MPC_ACC_HOR_MAX", ACC_MAX_MPS2),
          ("MPC_XY_VEL_MAX", VEL_MAX_MPS), ("RTL_RETURN_ALT", RTL_ALT_M))


def tune(fl: Flight) -> None:
    """The paper's online tuning (idempotent): limits whose effect the truth shows in the
    later steps."""
    for name, value in TUNING:
        assert ok(fl, "param", "set", name, str(value))["value"] == pytest.approx(value)


def takeoff_on_height_alone(fl: Flight) -> None:
    """fresh -> airborne: tuned, ALTCTL, armed, 1.4 m up on the barometer."""
    wait_status(fl, lambda s: s["health"]["attitude_ok"], "attitude estimate", 60)
    tune(fl)
    assert ok(fl, "mode", "ALTCTL")["mode"] == "ALTCTL"
    out = ok(fl, "arm")
    assert out["armed"] and out["mode"] == "ALTCTL"
    # the ground's height estimate is not 0: the barometer drifts (a random walk) while the
    # vehicle waits on the ground, for as long as the machine takes to get here
    ground_d = out["position_ned_m"][2]
    t = fl.tail.advance()
    tr = fl.tail.truth_between(t - 0.5)
    assert np.all(np.abs(tr[:, 3]) < 0.05) and np.hypot(tr[:, 4], tr[:, 5]).max() < 0.05
    fl.notes["takeoff_s"] = t
    out = ok(fl, "takeoff", "--alt", str(HOVER_M), "--timeout", "30")
    # gcs is done within its 0.05 m of the autopilot's target, 1.4 m over the ground it
    # read when it armed (about the arm's sample): 0.05 m plus a sample's noise
    # gcs is done within its 0.05 m of the autopilot's own target (the latest position it
    # reports may be a sample further on: 0.03 m more)
    target_d = out["target_ned_m"][2]
    assert out["position_ned_m"][2] == pytest.approx(target_d, abs=0.08)
    # that target is 1.4 m over the ground the autopilot read when it armed; the ground
    # estimate on the barometer alone wanders by centimetres between its samples (the
    # realistic world's MS5611: 2.4 cm RMS on the ground), so the arm's reported ground is
    # another sample of it
    assert target_d == pytest.approx(ground_d - HOVER_M, abs=0.12)
    # the take-off hands back to ALTCTL (on height alone): gcs reports the mode of the last
    # HEARTBEAT (1 Hz), which may still be the take-off's when gcs is done first
    if out["mode"] != "ALTCTL":
        assert out["mode"] == "AUTO.TAKEOFF", out
        wait_status(fl, lambda s: s["mode"] == "ALTCTL", "ALTCTL after the take-off", 10)
    t = fl.tail.advance()
    tr = fl.tail.truth_between(t - 0.5)
    assert np.all(np.abs(tr[:, 3] - HOVER_M) < 0.15), tr[:, 3]


def vslam_init_then_hover(fl: Flight) -> None:
    """airborne -> vision: the VSLAM init climbs, makes the map, OFFBOARD; hovering."""
    out = ok(fl, "vslam", "init")  # at once: without x/y position the vehicle drifts
    assert out["status"]["state"] in ("initialising", "tracking")
    t_init = fl.tail.advance(0.0)
    st = wait_status(fl, lambda s: s["vslam"]["state"] == "tracking"
                     and s["vslam"]["quality"] == "good" and s["mode"] == "OFFBOARD"
                     and s["health"]["local_position_ok"], "VSLAM tracking and OFFBOARD", 60)
    vs = ok(fl, "vslam", "status")
    assert vs["state"] == "tracking" and vs["keyframes"] >= 2 and vs["points"] > 50
    assert 0 < vs["scale"] and vs["converged"] is not None
    t0 = settle(fl)
    t1 = fl.tail.advance(2.0)
    hover_check(fl, t0, t1, HOVER_M)
    off, spread = fl.tail.offset_ne(t0, t1)
    assert spread < 0.05, f"estimate and truth disagree by {spread:.3f} m while hovering"
    fl.notes.update(offset=off, init_s=t_init, hover_est=st["position_ned_m"])
    tr = fl.tail.truth_between(t_init, t1)
    assert tr[:, 3].max() - HOVER_M > 0.2  # the init climbed (0.3 m) between the views
    assert tr[:, 6].max() < TILT_MAX_DEG + 2.0  # MPC_TILTMAX_AIR held


def rtl_over_the_take_off_point(fl: Flight) -> None:
    """vision -> home: AUTO.RTL brings the vehicle back over home, no higher than
    RTL_RETURN_ALT."""
    tail = fl.tail
    t0 = tail.advance(0.0)
    assert ok(fl, "mode", "AUTO.RTL")["mode"] == "AUTO.RTL"
    deadline = time.monotonic() + 60
    while True:  # home is the local origin: the truth minus the VSLAM frame's offset
        t = tail.advance(0.3)
        now = tail.truth_between(t - 0.2)[-1]
        home_err = np.hypot(*(now[1:3] - fl.notes["offset"]))
        if home_err < 0.15 and math.hypot(now[4], now[5]) < 0.1:
            break
        assert time.monotonic() < deadline, f"not back over home: {home_err:.2f} m off"
    tr = tail.truth_between(t0, t)
    # up to the first truth sample back over home (the tail is read behind the sim: by the
    # time it shows home, a vehicle that was already there, whose RTL went straight to its
    # landing, has descended for a while), no higher than RTL_RETURN_ALT as set by gcs (the
    # default would climb to 3 m) and no lower than 0.8 m
    home = ((np.hypot(tr[:, 1] - fl.notes["offset"][0], tr[:, 2] - fl.notes["offset"][1])
             < 0.15) & (np.hypot(tr[:, 4], tr[:, 5]) < 0.1))
    back = tr[: int(np.argmax(home)) + 1]
    assert back[:, 3].max() < RTL_ALT_M + 0.2 and back[:, 3].min() > 0.8, back[:, 3]
    assert [m for m in tail.modes if m[0] >= t0 - 1][-1][1] in ("AUTO.RTL", "AUTO.LAND")


def land_and_disarm(fl: Flight) -> None:
    """home -> landed: on the ground at home, disarmed."""
    tail = fl.tail
    out = ok(fl, "land", "--timeout", "60")
    assert out["summary"] == "landed and disarmed" and not out["armed"]
    t = tail.advance()
    now = tail.truth_between(t - 0.3)
    assert np.all(np.abs(now[:, 3]) < 0.05), "not on the ground"
    assert np.hypot(*(now[-1, 1:3] - fl.notes["offset"])) < 0.3  # at home
    assert tail.modes[-1][2] is False


STEPS: dict[str, Callable[[Flight], None]] = {
    "airborne": takeoff_on_height_alone, "vision": vslam_init_then_hover,
    "home": rtl_over_the_take_off_point, "landed": land_and_disarm}


def vslam_reset_in_flight(fl: Flight) -> None:
    """At the vision stage: a VSLAM reset; the vehicle holds and hovers on the new map.
    Notes the reset's figures (``notes["reset"]``) and the new map's frame."""
    tail = fl.tail
    t_cmd = tail.advance(0.0)
    resets0 = max((v[4] for v in tail.vision), default=0)
    out = ok(fl, "vslam", "reset")
    assert out["status"]["state"] in ("not_initialised", "initialising")
    st = wait_status(fl, lambda s: s["vslam"]["state"] == "tracking"
                     and s["vslam"]["quality"] == "good" and s["vslam"]["resets"] == resets0 + 1
                     and s["health"]["local_position_ok"], "VSLAM back after the reset", 60)
    assert st["mode"] == "OFFBOARD"
    t_back = tail.advance(2.0)
    # vision came back, with the next reset counter
    new = [v for v in tail.vision if v[0] > t_cmd and v[4] == resets0 + 1]
    assert len(new) > 10, "no VISION_POSITION_ESTIMATE with the new reset counter"
    # the vehicle stayed in the air at the hover height (plus the init climb), held x/y
    # within 0.3 m (the old map keeps the estimates going until the new one is made), and
    # hovers on the new map
    tr = tail.truth_between(t_cmd, t_back)
    # heights over the one at the reset command (the truth's is the CG over the ground, a
    # few cm above the take-off's estimate): no lower than 0.25 m below it, no higher than
    # the re-initialisation's climb (INIT_CLIMB_M) and 0.1 m above it
    h0 = tr[0, 3]
    assert tr[:, 3].min() > h0 - 0.25 and tr[:, 3].max() < h0 + INIT_CLIMB_M + 0.1, (
        h0, tr[:, 3].min(), tr[:, 3].max())
    assert np.hypot(tr[:, 4], tr[:, 5]).max() < 0.3 and tr[:, 6].max() < TILT_MAX_DEG + 2.0
    assert np.max(np.hypot(tr[:, 1] - tr[0, 1], tr[:, 2] - tr[0, 2])) < 0.3
    t_still = settle(fl)
    t1 = tail.advance(2.0)
    hover_check(fl, t_still, t1, HOVER_M)
    off, spread = tail.offset_ne(t_still, t1)
    assert spread < 0.05
    # checked by test_the_vslam_reset_kept_the_estimate_continuous
    es = tail.est_between(t_cmd - 0.5, new[0][0] + 2.0)
    jumps = np.linalg.norm(np.diff(es[:, 1:4], axis=0), axis=1)
    fl.notes["reset"] = {"jump_m": float(jumps.max()), "vision_gap_s": new[0][0] - t_cmd,
                         "excursion_m": float(np.max(np.hypot(tr[:, 1] - tr[0, 1],
                                                              tr[:, 2] - tr[0, 2]))),
                         "frame_shift_m": float(np.hypot(*(off - fl.notes["offset"])))}
    fl.notes["offset"] = off  # the new map's frame in the truth, for the return home


def fly_the_square(fl: Flight, tmp_path: Path) -> None:
    """At the vision stage: a QGroundControl .plan of four waypoints to the companion,
    flown within the tuned limits; the vehicle ends over its first position."""
    st = ok(fl, "status")
    n0, e0, _ = st["position_ned_m"]
    # a QGroundControl plan drawn around where the vehicle hovers (relative altitude); the
    # home position as QGroundControl has it: in the .plan gcs writes on a download
    got = tmp_path / "autopilot.plan"
    assert ok(fl, "waypoints", "download", str(got))["count"] == 0  # the autopilot's: empty
    home = plan.load(got).home
    assert home is not None, "the downloaded .plan has no home position"
    corners = [(n0 + SQUARE_M, e0), (n0 + SQUARE_M, e0 + SQUARE_M), (n0, e0 + SQUARE_M),
               (n0, e0)]
    items = []
    for n, e in corners:
        lat, lon = plan.global_of(n, e, home)
        items.append(plan.Item(plan.MAV_CMD_NAV_WAYPOINT, plan.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                               0.5, 0.15, 0.0, math.nan, lat, lon, HOVER_M))
    src = tmp_path / "square.plan"
    plan.save(src, plan.Plan(tuple(items), home))
    assert ok(fl, "waypoints", "upload", "--companion", str(src))["count"] == 4
    down = ok(fl, "waypoints", "download", "--companion")["items"]
    assert [(it["frame"], it["command"]) for it in down] == [(MAV_FRAME_LOCAL_NED, 16)] * 4
    for it, (n, e) in zip(down, corners, strict=True):
        assert (it["x"], it["y"], it["z"], it["param1"]) == pytest.approx(
            (n, e, -HOVER_M, 0.5), abs=2e-4)
    assert ok(fl, "waypoints", "download")["count"] == 0  # the autopilot's: still empty
    t0 = fl.tail.advance(0.0)
    out = ok(fl, "waypoints", "start", "--companion", "--wait", "--timeout", "90")
    assert out["reached"][-4:] == [0, 1, 2, 3] and out["count"] == 4
    assert out["mode"] == "OFFBOARD"
    t1 = fl.tail.advance()
    tr = fl.tail.truth_between(t0, t1)
    flown = tr[:, 1:3] - fl.notes["offset"]  # the truth in the VSLAM frame
    for n, e in corners:
        miss = np.min(np.hypot(flown[:, 0] - n, flown[:, 1] - e))
        assert miss < 0.2, f"waypoint N {n:.2f} E {e:.2f}: the vehicle passed {miss:.2f} m off"
    # MPC_XY_VEL_MAX bounds the reference; the vehicle follows it (0.5 m legs at the default
    # limit and MPC_ACC_HOR_MAX would peak at 0.5 m/s)
    ref = np.array([r for r in fl.tail.reference if t0 <= r[0] <= t1])
    assert np.nanmax(np.hypot(ref[:, 1], ref[:, 2])) <= VEL_MAX_MPS + 0.02
    speed = np.hypot(tr[:, 4], tr[:, 5])
    assert 0.5 * VEL_MAX_MPS < speed.max() < 1.5 * VEL_MAX_MPS, f"{speed.max():.2f} m/s"
    assert np.all(np.abs(tr[:, 3] - HOVER_M) < 0.25)
    assert tr[:, 6].max() < TILT_MAX_DEG + 2.0


# -- the tests ----------------------------------------------------------------------------
def test_on_the_ground_the_companion_talks(fl):
    ensure(fl, "fresh")
    st = wait_status(fl, lambda s: s["health"]["attitude_ok"], "attitude estimate", 60)
    assert (st["mode"], st["armed"], st["landed"]) == ("POSCTL", False, "on ground")
    assert st["vslam"]["state"] == "not_initialised"  # the real companion answers
    assert not st["health"]["local_position_ok"]  # no vision before VSLAM init
    vs = ok(fl, "vslam", "status")
    assert vs["state"] == "not_initialised" and 5.0 < vs["rate_hz"] < 12.0  # frames come


def test_param_changes_tune_the_flight(fl):
    """The paper's online tuning: limits whose effect the truth shows in the other tests
    (each flight sets them again before its take-off: setting them is idempotent)."""
    ensure_running(fl)
    tune(fl)
    for name, value in TUNING:
        assert ok(fl, "param", "get", name)["value"] == pytest.approx(value)


def test_altctl_arm_and_takeoff_on_height_alone(fl):
    ensure(fl, "fresh")
    ensure(fl, "airborne")  # takeoff_on_height_alone


def test_vslam_init_then_hover_on_vision(fl):
    ensure(fl, "airborne")
    ensure(fl, "vision")  # vslam_init_then_hover


def test_dashboard_lists_the_vehicle_with_live_values(fl):
    ensure(fl, "vision")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = cli.main(["dashboard", "--once", "--json", "--wait", "4", "--zenoh-connect",
                       f"tcp/127.0.0.1:{fl.zenoh}"])
    snap = json.loads(buf.getvalue())
    assert rc == 0, snap
    (v,) = [v for v in snap["vehicles"] if v["sysid"] == 1]
    assert v["alive"] is True and not v["stale"]
    assert (v["status"]["mode"], v["status"]["armed"]) == ("OFFBOARD", True)
    assert v["status"]["landed_state"] == "in_air"
    assert (v["vslam"]["state"], v["vslam"]["quality"]) == ("tracking", "good")
    assert v["vslam"]["features"] > 50 and v["vslam"]["vslam_rate_hz"] > 5  # frames/s
    assert 0 < v["ekf"]["scale"] < 10 and v["ekf"]["scale_var"] > 0
    for topic in ("pose", "attitude", "status", "vslam", "ekf"):
        assert v[topic]["rate_hz"] > 0 and not v[topic]["stale"], (topic, v[topic])
    # the pose is the autopilot's estimate of now: the truth minus the VSLAM frame's offset
    fl.tail.advance(0.0)
    now = fl.tail.truth_between(fl.tail.now_s - 0.3)[-1]
    pos = np.array(v["pose"]["pos_ned_m"])
    assert np.linalg.norm(pos[:2] + fl.notes["offset"] - now[1:3]) < 0.15
    assert pos[2] == pytest.approx(-now[3], abs=0.15)
    assert abs(v["attitude"]["roll_deg"]) < TILT_MAX_DEG and abs(
        v["attitude"]["pitch_deg"]) < TILT_MAX_DEG
    assert 14.0 < v["battery"]["voltage_v"] < 17.0  # the pack (4 cells), not one cell


def test_four_waypoints_from_a_plan_on_the_companion(fl, tmp_path):
    ensure(fl, "vision")
    with flying(fl):
        fly_the_square(fl, tmp_path)


def test_vslam_reset_in_flight(fl):
    ensure(fl, "vision")
    with flying(fl):
        vslam_reset_in_flight(fl)


def test_rtl_returns_over_the_take_off_point(fl):
    ensure(fl, "vision")
    ensure(fl, "home")  # rtl_over_the_take_off_point


def test_land_and_disarm(fl):
    ensure(fl, "home")
    ensure(fl, "landed")  # land_and_disarm


def test_the_vslam_reset_kept_the_estimate_continuous(fl):
    """The reset's figures from the flight: the autopilot's LOCAL_POSITION_NED never
    stepped by 0.1 m between two samples (the new map continues the old frame)."""
    if "reset" not in fl.notes:  # this flight has not been reset yet: reset it now
        ensure(fl, "vision")
        with flying(fl):
            vslam_reset_in_flight(fl)
    r = fl.notes["reset"]
    print(f"VSLAM reset: {r}")
    assert r["jump_m"] < 0.1, r


def test_sitl_stops_cleanly(fl):
    """Ctrl-C stops the flight at whatever stage it is (the next test starts a new one)."""
    ensure_running(fl)
    out = fl.out
    assert fl.stop() == 0
    assert (out / "companion.npz").exists()  # the companion saved its record on the way
