"""Telemetry: the messages a PX4 flight controller streams, built from the flight core.

``Telemetry.build(msgid)`` turns the core's state into one MAVLink message (no I/O);
``StreamSet`` holds one link's message intervals (PX4's per-link default rates,
changed by MAV_CMD_SET_MESSAGE_INTERVAL) and says which streams are due at a time.
``Battery`` is the simulated pack that drains with the motor outputs.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from autopilot_shim.flight import FlightCore
from autopilot_shim.imu_integrator import ImuMark
from autopilot_shim.quat import quat_to_euler
from wire.mav import mavlink

EARTH_RADIUS_M = 6_371_000.0
UINT16_MAX = 65535
M = mavlink

# PX4-like default rates [Hz] per link mode ("normal" for the GCS link, "onboard" for the
# companion/API link; HIGHRES_IMU and SCALED_PRESSURE at 100 Hz feed the scale EKF).
GCS_RATES_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_ALTITUDE: 1.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 10.0,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
}
ONBOARD_RATES_HZ: dict[int, float] = {
    **GCS_RATES_HZ,
    M.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    M.MAVLINK_MSG_ID_ALTITUDE: 10.0,
    M.MAVLINK_MSG_ID_HIGHRES_IMU: 100.0,
    M.MAVLINK_MSG_ID_SCALED_PRESSURE: 100.0,
}


class StreamSet:
    """Message intervals of one link and their next due times [us]."""

    def __init__(self, rates_hz: dict[int, float]) -> None:
        self.defaults_us = {mid: int(round(1e6 / hz)) for mid, hz in rates_hz.items()}
        self.interval_us: dict[int, int] = dict(self.defaults_us)
        self._next: dict[int, int] = {mid: 0 for mid in self.interval_us}
        self.next_due_usec = 0

    def set_interval(self, msgid: int, interval_us: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL semantics: -1 stops, 0 restores the default,
        > 0 sets the interval [us]. False if ``msgid`` cannot be streamed."""
        if interval_us == 0:
            if msgid not in self.defaults_us:
                return False
            self.interval_us[msgid] = self.defaults_us[msgid]
        elif interval_us < 0:
            self.interval_us.pop(msgid, None)
        else:
            self.interval_us[msgid] = max(1000, int(round(interval_us)))
        self._next[msgid] = 0
        self.next_due_usec = 0
        return True

    def due(self, time_usec: int) -> list[int]:
        """The streams due at ``time_usec`` (and schedule their next sample)."""
        if time_usec < self.next_due_usec:
            return []
        out = []
        nxt = self._next
        for mid, iv in self.interval_us.items():
            if time_usec >= nxt.get(mid, 0):
                out.append(mid)
                nxt[mid] = time_usec + iv
        self.next_due_usec = min((nxt[m] for m in self.interval_us), default=2**62)
        return out


@dataclass(frozen=True)
class BatteryParams:
    """4S LiPo: capacity [mAh], cells, full/empty cell voltage [V], internal resistance
    [ohm], idle current [A] and current per motor at full command [A]."""

    capacity_mah: float = 6000.0
    cells: int = 4
    v_full: float = 4.2
    v_empty: float = 3.5
    r_internal_ohm: float = 0.02
    idle_a: float = 0.6
    motor_full_a: float = 12.0


class Battery:
    """A pack that drains with the motor outputs: current ~ u^1.5 per motor."""

    def __init__(self, params: BatteryParams | None = None) -> None:
        self.p = params or BatteryParams()
        self.consumed_mah = 0.0
        self.current_a = 0.0

    def update(self, dt_s: float, motors: tuple[float, ...], armed: bool) -> None:
        """Integrate the current drawn over ``dt_s``."""
        i = self.p.idle_a
        if armed:
            i += sum(self.p.motor_full_a * max(0.0, u) ** 1.5 for u in motors)
        self.current_a = i
        self.consumed_mah += i * dt_s / 3.6

    @property
    def remaining(self) -> float:
        """State of charge in [0, 1]."""
        return max(0.0, 1.0 - self.consumed_mah / self.p.capacity_mah)

    @property
    def voltage_v(self) -> float:
        """Terminal voltage [V]: linear open-circuit curve minus the resistive sag."""
        p = self.p
        cell = p.v_empty + (p.v_full - p.v_empty) * self.remaining
        return p.cells * cell - self.current_a * p.r_internal_ohm


def _int(x: float, limit: int) -> int:
    """``x`` rounded into a field of +-``limit`` (NaN: 0): a diverged estimate (speeds past
    327 m/s do not fit GLOBAL_POSITION_INT's int16 cm/s) must not stop the autopilot."""
    if not math.isfinite(x):
        return 0 if math.isnan(x) else (limit if x > 0 else -limit)
    return max(-limit, min(limit, int(round(x))))


class Telemetry:
    """Builds each streamed message from the flight core (see module docstring)."""

    def __init__(self, core: FlightCore, boot_wall_usec: int = 0) -> None:
        self.core = core
        self.battery = Battery()
        self.boot_wall_usec = boot_wall_usec
        self._imu_marks: dict[str, ImuMark] = {}  # per link: the IMU totals at its last HIGHRES_IMU
        self._baro_marks: dict[str, int] = {}  # per link: the baro sample last sent [us]
        self._builders: dict[int, Callable[[], mavlink.MAVLink_message]] = {
            M.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
            M.MAVLINK_MSG_ID_ATTITUDE: self.attitude,
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self.attitude_quaternion,
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.local_position_ned,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position_int,
            M.MAVLINK_MSG_ID_HOME_POSITION: self.home_position,
            M.MAVLINK_MSG_ID_ALTITUDE: self.altitude,
            M.MAVLINK_MSG_ID_BATTERY_STATUS: self.battery_status,
            M.MAVLINK_MSG_ID_HIGHRES_IMU: self.highres_imu,
            M.MAVLINK_MSG_ID_SCALED_PRESSURE: self.scaled_pressure,
            M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: self.position_target_local_ned,
            M.MAVLINK_MSG_ID_SYSTEM_TIME: self.system_time,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.autopilot_version,
        }

    def can_build(self, msgid: int) -> bool:
        """True if :meth:`build` knows ``msgid``."""
        return msgid in self._builders

    def build(self, msgid: int, link: str | None = None) -> mavlink.MAVLink_message | None:
        """The message ``msgid`` now, or None if this autopilot does not produce it.

        ``link``: the link it is streamed on; HIGHRES_IMU then carries the mean over the
        interval since that link's previous one (see :mod:`autopilot_shim.imu_integrator`),
        without (a one-off request) the latest sample.
        """
        if msgid == M.MAVLINK_MSG_ID_HIGHRES_IMU:
            return self.highres_imu(link)
        if msgid == M.MAVLINK_MSG_ID_SCALED_PRESSURE:
            return self.scaled_pressure(link)
        f = self._builders.get(msgid)
        return f() if f is not None else None

    @property
    def _ms(self) -> int:
        return self.core.time_usec // 1000

    # -- position -------------------------------------------------------------------
    def _home(self) -> tuple[float, float, float]:
        p = self.core.params
        return p["NAV_HOME_LAT"], p["NAV_HOME_LON"], p["NAV_HOME_ALT"]

    def global_of(self, pos_ned_m: tuple[float, float, float]) -> tuple[float, float, float]:
        """Latitude [deg], longitude [deg], altitude AMSL [m] of a local NED position."""
        lat0, lon0, alt0 = self._home()
        lat = lat0 + math.degrees(pos_ned_m[0] / EARTH_RADIUS_M)
        lon = lon0 + math.degrees(pos_ned_m[1] / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        return lat, lon, alt0 - pos_ned_m[2]

    def local_of(self, lat_deg: float, lon_deg: float, alt_m: float
                 ) -> tuple[float, float, float]:
        """Local NED [m] of a global position (NaN stays NaN)."""
        lat0, lon0, alt0 = self._home()
        n = math.radians(lat_deg - lat0) * EARTH_RADIUS_M
        e = math.radians(lon_deg - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
        return n, e, -(alt_m - alt0)

    def local_position_ned(self) -> mavlink.MAVLink_message:
        p, v = self.core.estimate()
        return M.MAVLink_local_position_ned_message(self._ms, p[0], p[1], p[2], v[0], v[1], v[2])

    def global_position_int(self) -> mavlink.MAVLink_message:
        p, v = self.core.estimate()
        lat, lon, alt = self.global_of(p)
        yaw = quat_to_euler(self.core.att.q_wxyz)[2]
        hdg = int(round(math.degrees(yaw) % 360.0 * 100)) % 36000
        return M.MAVLink_global_position_int_message(
            self._ms, _int(lat * 1e7, 2**31 - 1), _int(lon * 1e7, 2**31 - 1),
            _int(alt * 1000, 2**31 - 1), _int(-p[2] * 1000, 2**31 - 1), _int(v[0] * 100, 32767),
            _int(v[1] * 100, 32767), _int(v[2] * 100, 32767), hdg)

    def home_position(self) -> mavlink.MAVLink_message:
        lat, lon, alt = self._home()
        return M.MAVLink_home_position_message(
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
            0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self.core.time_usec)

    def altitude(self) -> mavlink.MAVLink_message:
        z = self.core.estimate()[0][2]
        _, _, alt0 = self._home()
        amsl = alt0 - z
        baro = self.core.pressure_alt_m
        return M.MAVLink_altitude_message(
            self.core.time_usec, baro if math.isfinite(baro) else math.nan, amsl,
            -z, -z, -z, math.nan)

    def position_target_local_ned(self) -> mavlink.MAVLink_message:
        core = self.core
        r = core.last_ref
        pc = core.commander.pos_cmd_ned_m
        nan3 = (math.nan, math.nan, math.nan)
        a = r.acc_ned_mps2 if r else nan3
        v = r.vel_ned_mps if r else nan3
        return M.MAVLink_position_target_local_ned_message(
            self._ms, M.MAV_FRAME_LOCAL_NED, 0b0000_1100_0000_0000, pc[0], pc[1], pc[2],
            v[0], v[1], v[2], a[0], a[1], a[2], core.commander.yaw_sp_rad, 0.0)

    # -- attitude and sensors ---------------------------------------------------------
    def attitude(self) -> mavlink.MAVLink_message:
        att = self.core.att
        r, p, y = quat_to_euler(att.q_wxyz)
        w = att.rates_frd_rad_s
        return M.MAVLink_attitude_message(self._ms, r, p, y, w[0], w[1], w[2])

    def attitude_quaternion(self) -> mavlink.MAVLink_message:
        att = self.core.att
        q = att.q_wxyz
        w = att.rates_frd_rad_s
        return M.MAVLink_attitude_quaternion_message(
            self._ms, q[0], q[1], q[2], q[3], w[0], w[1], w[2], [0.0] * 4)

    def highres_imu(self, link: str | None = None) -> mavlink.MAVLink_message:
        s = self.core.last_sensor
        nan3 = (math.nan,) * 3
        a = s.accel_frd_mps2 if s else nan3
        g = s.gyro_frd_rad_s if s else nan3
        if s is not None and link is not None:
            mean, self._imu_marks[link] = self.core.imu_integrator.mean_since(
                self._imu_marks.get(link))
            if mean.samples:
                a, g = mean.accel_frd_mps2, mean.gyro_frd_rad_s
        mg = s.mag_frd_gauss if s else nan3
        pa = s.abs_pressure_hpa if s else math.nan
        alt = s.pressure_alt_m if s else math.nan
        tc = s.temperature_degc if s else math.nan
        return M.MAVLink_highres_imu_message(
            self.core.time_usec, a[0], a[1], a[2], g[0], g[1], g[2], mg[0], mg[1], mg[2],
            pa, 0.0, alt, tc, 0b1_1110_1111_1111, 0)

    def scaled_pressure(self, link: str | None = None) -> mavlink.MAVLink_message | None:
        """The newest barometer sample, stamped with its own time. On a stream (``link``)
        only a new sample is sent, as PX4 streams a sensor topic when it updates: at the
        stream's 100 Hz and the barometer's 50 Hz every reading went out twice, and a
        receiver fusing each message (the companion's scale EKF) counted it twice. A
        one-off request gets the newest sample whatever was sent."""
        core = self.core
        t_baro = core.baro_time_usec
        if link is not None:
            if t_baro < 0 or self._baro_marks.get(link) == t_baro:
                return None
            self._baro_marks[link] = t_baro
        s = core.last_sensor
        pa = s.abs_pressure_hpa if s else math.nan
        tc = s.temperature_degc if s and math.isfinite(s.temperature_degc) else 0.0
        stamp_ms = (t_baro if t_baro >= 0 else core.time_usec) // 1000
        return M.MAVLink_scaled_pressure_message(stamp_ms, pa, 0.0, int(round(tc * 100)),
                                                 int(round(tc * 100)))

    # -- status ----------------------------------------------------------------------
    def sys_status(self) -> mavlink.MAVLink_message:
        core = self.core
        s = M
        present = (s.MAV_SYS_STATUS_SENSOR_3D_GYRO | s.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | s.MAV_SYS_STATUS_SENSOR_3D_MAG | s.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                   | s.MAV_SYS_STATUS_SENSOR_VISION_POSITION | s.MAV_SYS_STATUS_AHRS
                   | s.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                   | s.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                   | s.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                   | s.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                   | s.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | s.MAV_SYS_STATUS_SENSOR_BATTERY
                   | s.MAV_SYS_STATUS_PREARM_CHECK)
        st = core.status()
        healthy = present
        if not st.attitude_ok:
            healthy &= ~s.MAV_SYS_STATUS_AHRS
        if not st.position_ok:
            healthy &= ~s.MAV_SYS_STATUS_SENSOR_VISION_POSITION
        if not (st.attitude_ok and st.position_ok):
            healthy &= ~s.MAV_SYS_STATUS_PREARM_CHECK
        enabled = present
        b = self.battery
        return M.MAVLink_sys_status_message(
            present, enabled, healthy, 0, int(b.voltage_v * 1000), int(b.current_a * 100),
            int(b.remaining * 100), 0, 0, 0, 0, 0, 0)

    def battery_status(self) -> mavlink.MAVLink_message:
        b = self.battery
        cells = [int(b.voltage_v / b.p.cells * 1000)] * b.p.cells
        cells += [UINT16_MAX] * (10 - len(cells))
        return M.MAVLink_battery_status_message(
            0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 2500, cells,
            int(b.current_a * 100), int(b.consumed_mah), -1, int(b.remaining * 100))

    def system_time(self) -> mavlink.MAVLink_message:
        return M.MAVLink_system_time_message(self.boot_wall_usec + self.core.time_usec,
                                             self._ms)

    def autopilot_version(self) -> mavlink.MAVLink_message:
        caps = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED)
        version = (1 << 24) | (15 << 16) | (0 << 8) | 0xFF  # reports as PX4 1.15.0 release
        return M.MAVLink_autopilot_version_message(
            caps, version, version, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x26AC, 0x0011, 1)
