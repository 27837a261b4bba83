"""``python -m companion``: the onboard computer's daemon (the shell around :mod:`companion.core`).

Links:

- MAVLink over UDP with the autopilot's onboard link (``--bind``, default 127.0.0.1:14540,
  the port PX4 SITL sends its onboard stream to; ``--autopilot``, default 127.0.0.1:14580).
  In: HIGHRES_IMU, ATTITUDE_QUATERNION, SCALED_PRESSURE, LOCAL_POSITION_NED, HEARTBEAT,
  commands and missions for component 197 (:mod:`wire.vio`), TIMESYNC.
  Out: VISION_POSITION_ESTIMATE and/or ODOMETRY (``--vision-msg vpe|odometry|both``,
  :mod:`companion.odometry`), SET_POSITION_TARGET_LOCAL_NED, the OFFBOARD mode request,
  COMMAND_ACK, STATUSTEXT, NAMED_VALUE_FLOAT status, HEARTBEAT (component 197), the mission
  protocol's answers (:mod:`companion.mission_server`) and MISSION_ITEM_REACHED.
- Camera frames: the sim's Zenoh camera (``--camera zenoh``, key ``--camera-key``) or
  OpenCV VideoCapture (``--camera video:SOURCE``).
- Zenoh telemetry under ``fleet/<sysid>/...`` (:mod:`wire.zenoh_keys`), with the VSLAM and
  waypoint commands as queryables.
- ``--sync HOST:PORT`` (SITL at ``--speed 0``): the sim's sync port. The companion is then a
  sync client woken ``--latency`` after each frame's exposure; it answers only when the
  frame's outputs are in the autopilot (a TIMESYNC round trip after them), so a seed gives
  the same flight on any machine. The mapper then runs inline (repeatable) rather than in
  its thread. Without ``--sync`` everything runs free on the wall clock.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import queue
import select
import signal
import socket
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from companion.alignment import quat_to_rot, rot_to_euler
from companion.core import (
    CommandOutcome,
    CompanionCore,
    CompanionParams,
    FrameOutput,
)
from companion.frames import FrameSource, VideoCaptureSource, ZenohFrameSource
from companion.init_procedure import InitParams
from companion.mission_server import MissionServer, reached_msg
from companion.navigator import Setpoint, Waypoint
from companion.odometry import vision_messages
from companion.timesync import TimeSync
from vision.camera import CalibrationError, CameraModel, default_calibration_path
from wire import zenoh_keys as keys
from wire.mav import Encoder, Parser
from wire.px4_modes import MainMode, mode_name
from wire.vio import (
    MAV_CMD_VSLAM_INIT,
    MAV_CMD_VSLAM_RESET,
    MAV_COMP_ID_VIO,
    STATUS_RATE_HZ,
    VISION_MSG_CHOICES,
    VS_QUAL_CODES,
    VS_STATE_CODES,
)

log = logging.getLogger("companion")

#: Columns of the per-frame record written by ``--record`` (one row per processed frame).
RECORD_COLUMNS = (
    "time_usec", "vs_state", "vs_qual", "map_x", "map_y", "map_z", "scale", "scale_var",
    "bias_m", "bias_var", "converged", "keyframes", "map_points", "track_s", "resets",
    "baro_alt_m", "vision_sent", "vpe_x", "vpe_y", "vpe_z", "h_v")

# SET_POSITION_TARGET_LOCAL_NED type_mask: position only (+ yaw when set)
#: the lockstep loop's longest wait [s wall] for the sync socket or a datagram before it
#: looks for a frame ready to track (frames come on a Zenoh thread, which wakes no select).
#: The autopilot's 100 Hz IMU stream wakes it sooner whenever the sim runs, and a frame not
#: yet tracked at its wake-up is tracked then, so this changes no output, only how often an
#: idle companion wakes up (2 ms: 500 wake-ups per second of wall time, ~1 CPU-s a flight)
LOCKSTEP_POLL_S = 0.02
_IGNORE_VEL = 0b111 << 3
_IGNORE_ACC = 0b111 << 6
_IGNORE_YAW = 1 << 10
_IGNORE_YAW_RATE = 1 << 11
_IGNORE_XY = 0b011


class _Mav:
    """MAVLink encoder for component 197 plus a tolerant parser (bad packets counted).

    The parser is :class:`wire.mav.Parser` (frames cut by their header, CRC checked at C
    speed, a struct-speed or pymavlink's decode), one datagram at a time: the autopilot
    streams about 400 messages a second to the companion, and pymavlink's byte-by-byte
    ``parse_buffer`` cost several times as much for the same messages."""

    def __init__(self, sysid: int) -> None:
        self.enc = Encoder(sysid, MAV_COMP_ID_VIO)
        self.mav = self.enc.mav
        self.parser = Parser()

    @property
    def bad(self) -> int:
        """Bad packets and unknown message ids dropped so far."""
        return self.parser.bad_packets

    def pack(self, m: mavlink.MAVLink_message) -> bytes:
        """``m``'s frame, advancing the link's sequence number as ``MAVLink.send`` does (a
        receiver counts a gap in it as lost packets): :meth:`wire.mav.Encoder.pack`, at
        struct speed for a message without char fields (VISION_POSITION_ESTIMATE,
        TIMESYNC, the setpoints)."""
        return self.enc.pack(m)

    def parse(self, data: bytes) -> list[mavlink.MAVLink_message]:
        """The valid messages of one datagram (a frame cut short at its end is bad)."""
        return self.parser.feed_datagram(data)


def _hostport(s: str) -> tuple[str, int]:
    host, _, port = s.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"{s!r} is not HOST:PORT")
    return host, int(port)


#: ``--scale-states 6``: the accelerometer's figures the sixth state needs. The rest mean's
#: error (one second at the MPU-6000's noise), the bias's wander since at the IMU's
#: published bias instability (RotorS / PX4 gazebo_imu_plugin ADIS16448 figure, 0.006
#: m/s^2/sqrt(s)) and the MPU-6000's accelerometer sensitivity tolerance (+-3 %, datasheet)
#: taken as one sigma of the scale error (ScaleEkf's module docstring, the sixth state).
SIX_STATE_IMU_FIGURES: dict[str, float] = {
    "accel_bias_std_mps2": 0.004, "accel_bias_random_walk_mps2_per_sqrts": 0.006,
    "accel_scale_std": 0.03}


def companion_params(args: argparse.Namespace) -> CompanionParams:
    """The core's parameters from the command line (``--climb``, ``--scale-mode``,
    ``--scale-states``: 4 is the paper's filter, without the accelerometer-bias state)."""
    params = CompanionParams(init=InitParams(climb_m=args.climb), scale_mode=args.scale_mode,
                             accel_bias_prior_since_rest=args.accel_bias_prior == "since-rest",
                             time_offset_est=args.time_offset_est == "on",
                             ground_clearance_m=args.ground_clearance_m,
                             ground_clearance_std_m=args.ground_clearance_std_m)
    if args.scale_states == 4:
        params = dataclasses.replace(params, ekf=dataclasses.replace(
            params.ekf, accel_bias_std_mps2=0.0, accel_bias_random_walk_mps2_per_sqrts=0.0,
            accel_scale_std=0.0))
    elif args.scale_states == 6:
        params = dataclasses.replace(params, ekf=dataclasses.replace(
            params.ekf, accel_bias_std_mps2=SIX_STATE_IMU_FIGURES["accel_bias_std_mps2"],
            accel_bias_random_walk_mps2_per_sqrts=SIX_STATE_IMU_FIGURES[
                "accel_bias_random_walk_mps2_per_sqrts"],
            accel_scale_std=SIX_STATE_IMU_FIGURES["accel_scale_std"]))
    overrides = {name: value for name, value in (
        ("accel_bias_random_walk_mps2_per_sqrts", args.accel_bias_walk),
        ("accel_bias_std_mps2", args.accel_bias_std)) if value is not None}
    if overrides:
        if args.scale_states == 4:
            raise ValueError("--accel-bias-walk / --accel-bias-std need the bias state "
                             "(--scale-states 5 or 6)")
        params = dataclasses.replace(params, ekf=dataclasses.replace(params.ekf, **overrides))
    return params


class CompanionDaemon:
    """Sockets, timers and Zenoh around :class:`CompanionCore` (see module docstring)."""

    def __init__(self, args: argparse.Namespace, camera: CameraModel) -> None:
        self.args = args
        self.sysid = args.sysid
        self.lockstep = bool(args.sync)
        self.core = CompanionCore(camera, companion_params(args),
                                  threaded_mapper=not self.lockstep, seed=args.seed)
        self.mav = _Mav(self.sysid)
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind(_hostport(args.bind))
        self.udp.setblocking(False)
        self.target = _hostport(args.autopilot)
        self.timesync = TimeSync()
        self._ts_seq = 0
        self._ts_answered = 0
        self._t_status_usec = 0
        self._t_hb_usec = 0
        self._last_ap_usec = 0
        self._imu_usec = -1
        self._commands: queue.Queue[tuple[str, dict[str, Any], queue.Queue[dict[str, Any]]]] = (
            queue.Queue())
        self.tele: Any = None
        self.session: Any = None
        self.frames: FrameSource | None = None
        self._state_cache: dict[str, Any] = {"battery": None, "landed": "unknown"}
        self.vision_msg: str = getattr(args, "vision_msg", "vpe")
        if self.vision_msg not in VISION_MSG_CHOICES:
            raise ValueError(f"--vision-msg {self.vision_msg!r}: use "
                             f"{', '.join(VISION_MSG_CHOICES)}")
        # vision_sent: estimates (frames) sent; vpe_sent / odometry_sent: messages of each kind
        self.stats = {"vision_sent": 0, "vpe_sent": 0, "odometry_sent": 0, "setpoints_sent": 0,
                      "frames": 0, "frames_missed": 0, "frames_dropped": 0,
                      "frames_skipped": 0, "frames_off_period": 0, "confirm_retries": 0}
        self._refine_skip = 0  # frames still to skip for the map's refinement
        self.missions = MissionServer(self.sysid, MAV_COMP_ID_VIO,
                                      lambda: self.core.nav.waypoints, self._store_waypoints)
        self.records: list[list[float]] = []
        self._last_setpoint: Setpoint | None = None  # the last one sent (Zenoh "setpoint")
        self._vision_pub_usec = -1  # the last vision estimate put on Zenoh [us]

    def record(self, out: FrameOutput) -> None:
        """One row of the per-frame record (``--record``)."""
        if not self.args.record:
            return
        tr, st, v = out.track, self.core.ekf_state(), out.vision
        baro = self.core._baro.at(out.time_usec)
        vp = v.pos_ned_m if v is not None else (math.nan,) * 3
        # the scale the vision position used: the EKF's, or the height ratio's (--scale-mode)
        scale, scale_var = ((st.scale, st.scale_var) if self.core.p.scale_mode == "ekf"
                            else self.core.ratio_scale)
        # plain floats: numpy scalars and ints would cost more per row than the soak's
        # allowance for this recorder (sitl.faults.record_mib_per_min) and hide a leak
        self.records.append([float(x) for x in (
            out.time_usec, VS_STATE_CODES[tr.state.value], VS_QUAL_CODES[tr.quality.value],
            *tr.position_map, scale, scale_var, st.bias_m, st.bias_var,
            float(st.converged), tr.n_keyframes, tr.n_map_points, tr.processing_time_s,
            self.core.reset_counter, math.nan if baro is None else float(baro),  # type: ignore[arg-type]
            float(v is not None), *vp, self.core.last_h_v)])

    def save_record(self) -> None:
        """Write the per-frame record to ``--record`` (npz: ``columns``, ``data``)."""
        if not self.args.record:
            return
        import numpy as np

        np.savez_compressed(self.args.record, columns=np.array(RECORD_COLUMNS),
                            data=np.array(self.records, dtype=np.float64).reshape(
                                -1, len(RECORD_COLUMNS)))

    # ------------------------------------------------------------------ set-up
    def open(self) -> None:
        """Open Zenoh (telemetry and, with ``--camera zenoh``, frames)."""
        a = self.args
        cfg = keys.zenoh_config_from_args(a)
        from companion.zenoh_link import ZenohTelemetry

        self.tele = ZenohTelemetry(cfg, self.sysid, clock=lambda: self._last_ap_usec * 1e-6)
        for kind in ("vslam", "waypoints"):
            self.tele.on_command(kind, lambda payload, k=kind: self._zenoh_command(k, payload))
        if a.camera == "zenoh":
            import zenoh

            fcfg = keys.zenoh_config(mode=a.zenoh_mode, listen=[], connect=a.zenoh_connect,
                                     multicast_scouting=a.zenoh_scouting,
                                     config_file=a.zenoh_config)
            self.session = zenoh.open(fcfg)
            cam = self.core.tracker.camera
            self.frames = ZenohFrameSource(self.session, f"sim/camera/{a.camera_key}/frame",
                                           shape=(cam.height, cam.width))
        elif a.camera.startswith("video:"):
            self.frames = VideoCaptureSource(
                a.camera[len("video:"):],
                lambda t: self.timesync.to_autopilot_usec(int(t * 1e9)), fps=a.video_fps)
        else:
            raise ValueError(f"--camera {a.camera!r}: use 'zenoh' or 'video:SOURCE'")

    def close(self) -> None:
        """Close everything (idempotent)."""
        for obj in (self.frames, self.tele):
            if obj is not None:
                try:
                    obj.close()
                except Exception:  # noqa: BLE001 - closing on the way out
                    pass
        if self.session is not None:
            self.session.close()
        self.core.close()
        self.udp.close()

    # ------------------------------------------------------------------ MAVLink in
    def poll(self, timeout_s: float = 0.0) -> int:
        """Read and handle every datagram waiting (waiting up to ``timeout_s`` for the
        first); returns how many were read."""
        n = 0
        if timeout_s > 0:
            select.select([self.udp], [], [], timeout_s)
        while True:
            try:
                data, _ = self.udp.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            n += 1
            for m in self.mav.parse(data):
                self.handle(m)
        for r in self.missions.update(time.monotonic()):
            self.send(r)
        self._drain_zenoh_commands()
        return n

    def handle(self, m: mavlink.MAVLink_message) -> None:
        """One message from the autopilot's link."""
        mid = m.get_msgId()
        core = self.core
        if mid == mavlink.MAVLINK_MSG_ID_HIGHRES_IMU:
            t = int(m.time_usec)
            self._last_ap_usec = max(self._last_ap_usec, t)
            if t > self._imu_usec:
                self._imu_usec = t
                core.on_imu(t, (m.xacc, m.yacc, m.zacc), (m.xgyro, m.ygyro, m.zgyro))
        elif mid == mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            core.on_attitude(int(m.time_boot_ms) * 1000, (m.q1, m.q2, m.q3, m.q4))
        elif mid == mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE:
            core.on_pressure(int(m.time_boot_ms) * 1000, float(m.press_abs))
        elif mid == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            core.on_local_position(int(m.time_boot_ms) * 1000, (m.x, m.y, m.z),
                                   (m.vx, m.vy, m.vz))
        elif mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            if m.get_srcComponent() == 1 and m.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
                core.on_heartbeat(bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
                                  int(m.custom_mode))
        elif mid == mavlink.MAVLINK_MSG_ID_BATTERY_STATUS:
            # the pack: the sum of the cells present (or cell 0 alone when it holds the total)
            cells_mv = [v for v in m.voltages if v != 0xFFFF]
            self._state_cache["battery"] = (sum(cells_mv) * 1e-3, int(m.battery_remaining))
        elif mid == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            self._state_cache["landed"] = {1: "on_ground", 2: "in_air", 3: "taking_off",
                                           4: "landing"}.get(int(m.landed_state), "unknown")
        elif mid == mavlink.MAVLINK_MSG_ID_TIMESYNC:
            if m.tc1 != 0 and m.get_srcSystem() == self.sysid:
                self._ts_answered = max(self._ts_answered, int(m.ts1))
                if not self.lockstep:
                    self.timesync.add(int(m.ts1), int(m.tc1), time.monotonic_ns())
        elif mid == mavlink.MAVLINK_MSG_ID_COMMAND_LONG:
            if m.target_system == self.sysid and m.target_component == MAV_COMP_ID_VIO:
                self._command(m)
        else:  # the mission protocol to component 197 (companion.mission_server)
            for r in self.missions.handle(m, time.monotonic()):
                self.send(r)

    def _store_waypoints(self, wps: list[Waypoint]) -> str:
        """A MAVLink mission upload or clear: into the navigator; "" or why not."""
        out = self.core.command_waypoints(wps)
        self.text(out.text, mavlink.MAV_SEVERITY_INFO if out.ok else mavlink.MAV_SEVERITY_WARNING)
        return "" if out.ok else out.text

    def _command(self, m: mavlink.MAVLink_message) -> None:
        c = int(m.command)
        core = self.core
        if c == MAV_CMD_VSLAM_INIT:
            out = core.command_init(float(m.param1) if m.param1 else math.nan,
                                    float(m.param2) if m.param2 else math.nan)
        elif c == MAV_CMD_VSLAM_RESET:
            out = core.command_reset()
        elif c == mavlink.MAV_CMD_MISSION_START:
            out = core.command_start()
        elif c == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
            out = core.command_stop()
        else:
            out = CommandOutcome(mavlink.MAV_RESULT_UNSUPPORTED, f"command {c} not supported")
        self.send(mavlink.MAVLink_command_ack_message(
            c, out.result, 0, 0, m.get_srcSystem(), m.get_srcComponent()))
        self.text(out.text, mavlink.MAV_SEVERITY_INFO if out.ok else mavlink.MAV_SEVERITY_WARNING)

    def _zenoh_command(self, kind: str, payload: dict[str, Any]) -> dict[str, Any]:
        """Runs on a Zenoh thread: hand the command to the main loop and wait for it."""
        reply: queue.Queue[dict[str, Any]] = queue.Queue(maxsize=1)
        self._commands.put((kind, payload, reply))
        try:
            return reply.get(timeout=5.0)
        except queue.Empty:
            return {"result": "failed", "message": "the companion did not answer in 5 s"}

    def _drain_zenoh_commands(self) -> None:
        while True:
            try:
                kind, payload, reply = self._commands.get_nowait()
            except queue.Empty:
                return
            reply.put(self._run_zenoh_command(kind, payload))

    def _run_zenoh_command(self, kind: str, payload: dict[str, Any]) -> dict[str, Any]:
        core = self.core
        action = payload.get("action")
        if kind == "vslam":
            if action == "status":
                return {"result": "accepted", "message": "", "status": core.named_values()}
            out = (core.command_init(float(payload.get("climb_m", math.nan)),
                                     float(payload.get("hold_alt_m", math.nan)))
                   if action == "init" else core.command_reset())
        else:
            if action == "upload":
                try:
                    wps = [Waypoint((float(w[0]), float(w[1]), float(w[2])),
                                    float(w[3]) if len(w) > 3 else 0.0)
                           for w in payload.get("waypoints", [])]
                except (TypeError, ValueError, IndexError) as exc:
                    return {"result": "denied", "message": f"waypoints: {exc}"}
                out = core.command_waypoints(wps)
            elif action == "start":
                out = core.command_start()
            elif action == "stop":
                out = core.command_stop()
            else:
                nav = core.nav
                return {"result": "accepted", "message": "", "index": nav.index,
                        "count": len(nav.waypoints), "active": nav.active}
        return {"result": "accepted" if out.ok else "denied", "message": out.text}

    # ------------------------------------------------------------------ MAVLink out
    def send(self, m: mavlink.MAVLink_message) -> None:
        """Pack and send one message to the autopilot."""
        try:
            self.udp.sendto(self.mav.pack(m), self.target)
        except OSError as exc:
            log.warning("send to the autopilot failed: %s", exc)

    def text(self, s: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        """STATUSTEXT (the vehicle says why), also logged."""
        if not s:
            return
        log.info("%s", s)
        self.send(mavlink.MAVLink_statustext_message(severity, s[:50].encode()))

    def send_outputs(self, out: FrameOutput) -> None:
        """The frame's estimate, setpoint, mode request and messages."""
        for t in out.texts:
            self.text(t)
        v = out.vision
        if v is not None:
            for msg in vision_messages(v, self.vision_msg):
                self.send(msg)
                self.stats["odometry_sent" if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_ODOMETRY
                           else "vpe_sent"] += 1
            self.stats["vision_sent"] += 1
        if out.setpoint is not None:
            self._send_setpoint(out.time_usec, out.setpoint)
        reached = self.core.nav.reached
        for seq in reached:
            self.send(reached_msg(seq))
        reached.clear()
        if out.request_offboard:
            self.send(mavlink.MAVLink_command_long_message(
                self.sysid, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MainMode.OFFBOARD, 0, 0, 0, 0, 0))
        self._status(out.time_usec)

    def _send_setpoint(self, t_usec: int, sp: Setpoint) -> None:
        mask = _IGNORE_VEL | _IGNORE_ACC | _IGNORE_YAW_RATE
        if math.isnan(sp.yaw_rad):
            mask |= _IGNORE_YAW
        if sp.height_only:
            mask |= _IGNORE_XY
        x, y, z = (0.0 if math.isnan(c) else c for c in sp.pos_ned_m)
        self.send(mavlink.MAVLink_set_position_target_local_ned_message(
            t_usec // 1000 & 0xFFFFFFFF, self.sysid, 1, mavlink.MAV_FRAME_LOCAL_NED, mask,
            x, y, z, 0, 0, 0, 0, 0, 0, 0.0 if math.isnan(sp.yaw_rad) else sp.yaw_rad, 0))
        self.stats["setpoints_sent"] += 1
        self._last_setpoint = sp

    def _status(self, t_usec: int) -> None:
        """NAMED_VALUE_FLOAT at STATUS_RATE_HZ, HEARTBEAT at 1 Hz, Zenoh telemetry."""
        if t_usec - self._t_hb_usec >= 1_000_000:
            self._t_hb_usec = t_usec
            self.send(mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                mavlink.MAV_STATE_ACTIVE, 3))
        if t_usec - self._t_status_usec < 1e6 / STATUS_RATE_HZ:
            return
        self._t_status_usec = t_usec
        ms = t_usec // 1000 & 0xFFFFFFFF
        vals = self.core.named_values()
        for name, value in vals.items():
            self.send(mavlink.MAVLink_named_value_float_message(ms, name.encode(), value))
        if self.tele is not None:
            self._publish_zenoh(t_usec, vals)

    def _publish_zenoh(self, t_usec: int, vals: dict[str, float]) -> None:
        core = self.core
        now = t_usec * 1e-6
        st = core.ekf_state()
        tr = core.last_track
        local = core._local.at(t_usec)
        pubs: list[tuple[str, dict[str, Any]]] = [
            ("vslam", {"state": core.tracker.state.value,
                       "quality": None if tr is None else tr.quality.value,
                       "features": int(vals["VS_FEAT"]), "keyframes": int(vals["VS_KF"]),
                       "map_points": int(vals["VS_PTS"]), "rate_hz": vals["VS_RATE"],
                       "resets": core.reset_counter}),
            ("ekf", {"scale": st.scale, "scale_var": st.scale_var, "bias_m": st.bias_m,
                     "bias_var": st.bias_var, "height_m": st.height_m,
                     "converged": bool(st.converged)}),
        ]
        if local is not None:
            pos_v: Any = local
            pubs.append(("pose", {"pos_ned_m": list(pos_v[0]), "vel_ned_mps": list(pos_v[1]),
                                  "frame": "local_ned"}))
        q = core._att.at(t_usec)
        if q is not None:
            r, pi, y = rot_to_euler(quat_to_rot(q))  # type: ignore[arg-type]
            pubs.append(("attitude", {"q_wxyz": list(q), "roll_rad": r,  # type: ignore[call-overload]
                                      "pitch_rad": pi, "yaw_rad": y}))
        pubs.append(("status", {"mode": mode_name(core.custom_mode), "armed": core.armed,
                                "landed_state": self._state_cache["landed"]}))
        bat = self._state_cache["battery"]
        if bat is not None:
            pubs.append(("battery", {"voltage_v": bat[0], "remaining_pct": bat[1]}))
        pubs += self._scene_payloads(now)
        for topic, payload in pubs:
            try:
                self.tele.publish(topic, {**payload, "time_usec": t_usec}, now_s=now)
            except (ValueError, keys.PayloadError) as exc:
                log.warning("zenoh %s not published: %s", topic, exc)

    def _scene_payloads(self, now_s: float) -> list[tuple[str, dict[str, Any]]]:
        """The scene keys (:data:`keys.SCENE_TOPICS`) due at ``now_s``: the last setpoint,
        the waypoints, a vision estimate newer than the last one put, the map (built only
        when due, bounded by :data:`keys.MAP_POINTS_MAX` / :data:`keys.MAP_KEYFRAMES_MAX`)
        and the scale EKF's innovations."""
        core, tele = self.core, self.tele
        out: list[tuple[str, dict[str, Any]]] = []
        sp = self._last_setpoint
        if sp is not None and tele.is_due("setpoint", now_s):
            pos = [math.nan, math.nan, sp.pos_ned_m[2]] if sp.height_only else list(sp.pos_ned_m)
            out.append(("setpoint", {"pos_ned_m": pos, "yaw_rad": sp.yaw_rad,
                                     "height_only": bool(sp.height_only)}))
        if tele.is_due("waypoints", now_s):
            nav = core.nav
            wps = nav.waypoints[:keys.WAYPOINTS_MAX]
            out.append(("waypoints", {
                "waypoints": [[*w.pos_ned_m, w.hold_s] for w in wps],
                "index": int(nav.index), "active": bool(nav.active)}))
        v = core.last_vision
        if v is not None and v.time_usec > self._vision_pub_usec and tele.is_due("vision",
                                                                                   now_s):
            self._vision_pub_usec = v.time_usec
            out.append(("vision", {"pos_ned_m": list(v.pos_ned_m), "q_wxyz": list(v.q_wxyz),
                                   "reset_counter": int(v.reset_counter),
                                   "quality": int(v.quality),
                                   "exposure_usec": int(v.time_usec)}))
        if tele.is_due("map", now_s):
            m = core.map_ned(keys.MAP_POINTS_MAX, keys.MAP_KEYFRAMES_MAX)
            if m is not None:
                pts, kfs, n, scale = m
                out.append(("map", {
                    "points_ned_m": np.round(pts, 3).tolist(), "map_points": int(n),
                    "keyframes": [{"pos_ned_m": np.round(p, 3).tolist(),
                                   "q_wxyz": [round(float(c), 5) for c in q]}
                                  for p, q in kfs],
                    "epoch": int(core.reset_counter), "scale": scale}))
        if tele.is_due("innovations", now_s):
            out.append(("innovations", dict(core.innovations)))
        return out

    # ------------------------------------------------------------------ loops
    #: a confirmation's TIMESYNC is sent again after this long without its answer [s, wall]
    CONFIRM_RETRY_S = 0.05

    def confirm(self, timeout_s: float = 20.0) -> bool:
        """A TIMESYNC round trip after this frame's outputs: they are in the autopilot.

        UDP can lose the request or the answer (a flooded link, a full buffer), so the
        request is repeated every ``CONFIRM_RETRY_S`` until an answer with its sequence
        number arrives; an echo changes nothing in the autopilot, so a repeat leaves the
        run's numbers alone. ``stats["confirm_retries"]`` counts the repeats."""
        self._ts_seq += 1
        seq = self._ts_seq
        now = time.monotonic()
        deadline, resend = now + timeout_s, now + self.CONFIRM_RETRY_S
        self.send(mavlink.MAVLink_timesync_message(0, seq))
        while self._ts_answered < seq:
            now = time.monotonic()
            if now > deadline:
                return False
            if now >= resend:
                self.stats["confirm_retries"] += 1
                self.send(mavlink.MAVLink_timesync_message(0, seq))
                resend = now + self.CONFIRM_RETRY_S
            self.poll(0.01)
        return True

    def _wait_imu(self, t_usec: int, timeout_s: float = 20.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while self._imu_usec < t_usec:
            if time.monotonic() > deadline:
                return False
            self.poll(0.01)
        return True

    def run_lockstep(self) -> int:
        """Sync-client loop (see module docstring).

        Pipelined: frame ``kP`` is tracked as soon as it and the autopilot's inputs up to
        it are in (while the sim runs on to ``kP + latency``); at the wake-up its outputs
        are sent and confirmed. Commands are carried out at wake-ups only, so their effect
        does not depend on when the wall clock let them in.
        """
        a = self.args
        assert self.frames is not None
        period_us = self._period_us
        delay_us = int(round(a.latency * 1e6))
        host, port = _hostport(a.sync)
        sync = socket.create_connection((host, port), timeout=30)
        sync.settimeout(None)
        sync.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        hello = {"hello": "companion", "period_us": period_us, "delay_us": delay_us,
                 "phase_us": 0, "pid": os.getpid()}
        sync.sendall((json.dumps(hello) + "\n").encode())
        # say hello to the autopilot so that it streams the onboard link to us
        self.send(mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
            mavlink.MAV_STATE_ACTIVE, 3))
        ready: dict[int, FrameOutput | None] = {}  # None: the camera dropped the frame
        # One line at a time: the sim waits for each reply, so nothing is left buffered in
        # ``f`` after a readline and select on the socket sees the next one.
        f = sync.makefile("rb")
        while True:
            self._track_ready(ready)
            r, _, _ = select.select([sync, self.udp], [], [], LOCKSTEP_POLL_S)
            if self.udp in r:
                self.poll()
            if sync not in r:
                continue
            line = f.readline()
            if not line:
                return 0
            wake_us = int(json.loads(line)["t_us"])
            t_frame = wake_us - delay_us
            if t_frame >= 0:
                out = ready.pop(t_frame) if t_frame in ready else self._track_now(t_frame)
                for stale_us in [k for k in ready if k < t_frame]:
                    del ready[stale_us]  # a wake-up the sim skipped (late at --speed > 0)
                if out is not None:
                    self.send_outputs(out)
                    self.record(out)
                if not self.confirm():
                    print("companion: error: the autopilot did not answer within 20 s",
                          file=sys.stderr)
                    return 1
            for t in self.core.apply_commands(wake_us):
                self.text(t)
            sync.sendall(b'{"done": true}\n')

    # the inputs up to a frame are all in once the IMU is one sample (10 ms) past it
    _INPUT_MARGIN_US = 10_000

    @property
    def _period_us(self) -> int:
        """The lockstep period [us]: the companion is woken for the frames exposed at its
        multiples (``--rate-hz``)."""
        return int(round(1e6 / self.args.rate_hz))

    def _track_ready(self, ready: dict[int, FrameOutput | None]) -> None:
        """Track the frames whose inputs are all in, ahead of their wake-ups.

        Only the frames on the period are tracked: a camera faster than ``--rate-hz``
        (the sim renders 20 Hz by default) has frames between the wake-ups, whose outputs
        no wake-up would send; tracking them doubled the work, and at ``--speed 1`` on a
        loaded machine made every answer late (issue 18). They are dropped untracked and
        counted (``frames_off_period``)."""
        assert self.frames is not None
        period_us = self._period_us
        while True:
            frame = self.frames.pop_ready(self._imu_usec - self._INPUT_MARGIN_US)
            if frame is None:
                return
            if frame.time_usec % period_us:
                self.stats["frames_off_period"] += 1
                continue
            if frame.dropped:
                ready[frame.time_usec] = None
                self.stats["frames_dropped"] += 1
                continue
            ready[frame.time_usec] = self._process(frame.time_usec, frame.image)

    def _track_now(self, t_frame: int) -> FrameOutput | None:
        assert self.frames is not None
        frame = self.frames.wait_for(t_frame, 20.0)
        if frame is None:
            self.stats["frames_missed"] += 1
            log.warning("no camera frame for t=%d us", t_frame)
            return None
        if frame.dropped:
            self.stats["frames_dropped"] += 1
            return None
        if not self._wait_imu(t_frame + self._INPUT_MARGIN_US):
            raise OSError("no IMU stream from the autopilot")
        return self._process(t_frame, frame.image)

    def _process(self, t_frame: int, image: np.ndarray) -> FrameOutput | None:
        """Track a frame in lockstep, or skip it while the map is being refined
        (``--refine-skip-frames`` frames after each new keyframe: the paper's VSLAM dropped
        to about 5 Hz then). A skipped frame sends nothing, as a late one would not."""
        if self._refine_skip > 0:
            self._refine_skip -= 1
            self.stats["frames_skipped"] += 1
            return None
        kf = self.core.tracker.mapper.stats["keyframes_added"]
        out = self.core.process_frame(t_frame, image)
        self.stats["frames"] += 1
        if self.core.tracker.mapper.stats["keyframes_added"] > kf:
            self._refine_skip = int(getattr(self.args, "refine_skip_frames", 0))
        return out

    def run_free(self) -> int:
        """Wall-clock loop: frames as they come, telemetry as it comes."""
        assert self.frames is not None
        last_ts = 0.0
        while True:
            self.poll()
            now = time.monotonic()
            if now - last_ts > 1.0:
                last_ts = now
                self.send(mavlink.MAVLink_timesync_message(0, time.monotonic_ns()))
            frame = self.frames.next(0.01)
            if frame is None:
                if isinstance(self.frames, VideoCaptureSource) and self.frames.ended.is_set():
                    log.info("video ended")
                    return 0
                continue
            self.poll()
            if frame.dropped:
                self.stats["frames_dropped"] += 1
                continue
            for t in self.core.apply_commands(frame.time_usec):
                self.text(t)
            out = self.core.process_frame(frame.time_usec, frame.image)
            self.stats["frames"] += 1
            self.send_outputs(out)
            self.record(out)


def _non_negative_float(text: str) -> float:
    """A finite number >= 0 (argparse type)."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(x) or x < 0:
        raise argparse.ArgumentTypeError(f"{text} is not a finite number >= 0")
    return x


def _non_negative_int(text: str) -> int:
    """A whole number >= 0 (argparse type)."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"{n} is negative")
    return n


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``python -m companion``."""
    p = argparse.ArgumentParser(prog="python -m companion", description=__doc__.split("\n")[0])
    p.add_argument("--sysid", type=int, default=1, help="the vehicle's MAVLink system id")
    p.add_argument("--autopilot", default="127.0.0.1:14580",
                   help="the autopilot's onboard-link address HOST:PORT")
    p.add_argument("--bind", default="127.0.0.1:14540",
                   help="local UDP address HOST:PORT (PX4 SITL's onboard stream goes to 14540)")
    p.add_argument("--calib", default=str(default_calibration_path()),
                   help="camera calibration JSON")
    p.add_argument("--camera", default="zenoh",
                   help="'zenoh' (the sim's camera) or 'video:SOURCE' (device index or file)")
    p.add_argument("--camera-key", default="down", help="sim camera name (Zenoh key)")
    p.add_argument("--video-fps", type=float, default=0.0, help="pace a video file [Hz]")
    p.add_argument("--sync", default="", help="the sim's sync address HOST:PORT (lockstep)")
    p.add_argument("--rate-hz", type=float, default=10.0,
                   help="frame rate in lockstep [Hz] (the paper's VSLAM ran at 10 Hz)")
    p.add_argument("--refine-skip-frames", type=_non_negative_int, default=0, metavar="N",
                   help="lockstep: frames not tracked after each new keyframe, as the map's "
                        "refinement holds the onboard computer (the paper: the VSLAM rate "
                        "dropped to about 5 Hz then, i.e. 1 at 10 Hz; default 0)")
    p.add_argument("--latency", type=float, default=0.05,
                   help="modelled frame-to-estimate latency in lockstep [s]")
    p.add_argument("--climb", type=float, default=InitParams.climb_m,
                   help=f"VSLAM init climb, at least [m] (default {InitParams.climb_m:g}; "
                        f"{InitParams.climb_per_height:g} x the height above)")
    p.add_argument("--ground-clearance-m", type=_non_negative_float,
                   default=CompanionParams.ground_clearance_m, metavar="M",
                   help="the camera's height above the ground with the vehicle on its landing "
                        "gear at the arming point [m] (measured on the vehicle; default "
                        "%(default)s): the first height pair of the scale is taken from it")
    p.add_argument("--ground-clearance-std-m", type=_non_negative_float,
                   default=CompanionParams.ground_clearance_std_m, metavar="M",
                   help="that measurement's uncertainty (1 sigma) [m] (default %(default)s)")
    p.add_argument("--scale-states", type=int, default=5, choices=[4, 5, 6],
                   help="scale EKF states: 5 (p_z, v_z, lambda, b and the residual vertical "
                        "accelerometer bias, default), 6 (and the accelerometer's scale error, "
                        "with the MPU-6000's figures) or 4 (the paper's, Sec. IV-C)")
    p.add_argument("--accel-bias-prior", default="since-rest", choices=["since-rest", "fixed"],
                   help="the accelerometer bias's prior at the map: grown by its random walk "
                        "since the rest mean was read (default) or the EKF's fixed prior")
    p.add_argument("--time-offset-est", default="on", choices=["on", "off"],
                   help="find the camera's time offset in flight (the tracker's attitude "
                        "against HIGHRES_IMU's gyro) and fuse each frame into the scale EKF at "
                        "its stamp minus it (on, default), or take the stamps as exposure times "
                        "(off, the paper's); the VISION_POSITION_ESTIMATE stamps are sent as given "
                        "either way (the autopilot's OBS_EV_DELAY / OBS_EV_DLY_EST apply)")
    p.add_argument("--accel-bias-walk", type=float, default=None, metavar="MPS2_PER_SQRTS",
                   help="random walk of the accelerometer-bias state [m/s^2/sqrt(s)] "
                        "(default: the EKF's; the IMU's published bias figure for another "
                        "part)")
    p.add_argument("--accel-bias-std", type=float, default=None, metavar="MPS2",
                   help="prior std of the accelerometer-bias state at the map [m/s^2] "
                        "(default: the EKF's)")
    p.add_argument("--scale-mode", default="ekf", choices=["ekf", "ratio"],
                   help="the map scale: the scale EKF (default, the paper's) or, for "
                        "comparison, the plain ratio of map height to pressure height per "
                        "frame")
    p.add_argument("--vision-msg", default="vpe", choices=list(VISION_MSG_CHOICES),
                   help="the vision estimate as VISION_POSITION_ESTIMATE (vpe, the default), "
                        "ODOMETRY (odometry: PX4 EKF2's preferred input, with quality and "
                        "reset counter) or both")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--record", default="", metavar="FILE.npz",
                   help="write a per-frame record of the tracker and the EKF on exit")
    p.add_argument("--log-level", default="INFO")
    keys.add_zenoh_args(p)
    return p


def _stop_on_sigterm(signum: int, frame: object) -> None:
    raise KeyboardInterrupt  # docker stop, the launcher: leave as on Ctrl-C (record saved)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m companion``."""
    args = build_parser().parse_args(argv)
    signal.signal(signal.SIGTERM, _stop_on_sigterm)
    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr,
                        format="%(asctime)s companion %(levelname)s %(message)s")
    if not (0 < args.rate_hz <= 200) or args.latency < 0 or not (0.05 <= args.climb <= 3.0):
        print("companion: error: --rate-hz in (0, 200], --latency >= 0, --climb in "
              "[0.05, 3] m", file=sys.stderr)
        return 2
    try:
        camera = CameraModel.load(Path(args.calib))
    except (CalibrationError, OSError, ValueError) as exc:
        print(f"companion: error: {exc}", file=sys.stderr)
        return 2
    try:
        d = CompanionDaemon(args, camera)
    except (OSError, ValueError) as exc:
        print(f"companion: error: {exc}", file=sys.stderr)
        return 1
    try:
        d.open()
        print("companion: ready", flush=True)
        return d.run_lockstep() if d.lockstep else d.run_free()
    except (keys.ZenohConfigError, ValueError, OSError) as exc:
        print(f"companion: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 0
    finally:
        d.save_record()
        d.close()
        log.info("stats %s, bad packets %d", d.stats, d.mav.bad)
