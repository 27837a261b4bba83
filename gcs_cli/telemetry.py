"""Telemetry, MAVSDK's Telemetry plugin: what the vehicle reports, read from the link.

:class:`Telemetry` collects ``gcs status`` (:class:`VehicleStatus`: PX4 mode, armed,
landed state, local position [m] and velocity [m/s] NED, battery, health, and the
companion's VSLAM and scale-EKF state as :class:`VslamStatus`), the home position
(:class:`Home`, asked for with MAV_CMD_REQUEST_MESSAGE when none was received), the next
local position, the mode and armed state of the last HEARTBEAT, the vehicle's STATUSTEXTs
and the companion's NAMED_VALUE_FLOATs. Missing telemetry raises :class:`TelemetryError`
(or :class:`~gcs_cli.connection.LinkError` NO_VEHICLE when no HEARTBEAT comes).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

from gcs_cli.connection import (
    AUTOPILOT_COMPID,
    MAV_COMP_ID_VIO,
    Connection,
    M,
    NamedValue,
    StatusText,
    VehicleError,
    armed_of,
    mode_of,
    ned_of,
)
from wire.vio import NAMED_VALUES, VS_QUAL_CODES, VS_STATE_CODES

LANDED_STATES = {0: "unknown", 1: "on ground", 2: "in air", 3: "taking off", 4: "landing"}
VS_STATE_NAMES = {v: k for k, v in VS_STATE_CODES.items()}
VS_QUAL_NAMES = {v: k for k, v in VS_QUAL_CODES.items()}


@dataclass(frozen=True)
class Battery:
    """Battery: voltage [V], current [A], remaining [%] (NaN: not reported)."""

    voltage_v: float
    current_a: float
    remaining_pct: float


@dataclass(frozen=True)
class Health:
    """SYS_STATUS health: attitude, local position, the pre-arm check (armable), and the
    names of sensors present but unhealthy."""

    attitude_ok: bool
    local_position_ok: bool
    armable: bool
    unhealthy: tuple[str, ...]


@dataclass(frozen=True)
class VslamStatus:
    """The companion's VSLAM and scale-EKF state (its NAMED_VALUE_FLOATs; NaN: not seen).

    ``scale`` is lambda [map units / m] with variance ``scale_var``, ``bias_m`` the
    pressure-height bias with variance ``bias_var`` [m^2], ``height_m`` the height above
    the VSLAM origin [m, up]; ``values`` keeps every name received.
    """

    state: str
    quality: str
    features: float
    keyframes: float
    points: float
    rate_hz: float
    resets: float
    scale: float
    scale_var: float
    bias_m: float
    bias_var: float
    height_m: float
    converged: bool | None
    values: tuple[tuple[str, float], ...]

    @staticmethod
    def of(named: dict[str, NamedValue]) -> VslamStatus:
        """From the NAMED_VALUE_FLOATs seen (names as in wire.vio)."""
        def g(k: str) -> float:
            return named[k].value if k in named else math.nan

        st, q, conv = g("VS_STATE"), g("VS_QUAL"), g("EKF_CONV")
        state = (VS_STATE_NAMES.get(int(st), f"code {st:g}") if math.isfinite(st)
                 else "unknown")
        if math.isfinite(q):
            quality = "not initialised" if q < 0 else VS_QUAL_NAMES.get(int(q), f"code {q:g}")
        else:
            quality = "unknown"
        return VslamStatus(
            state, quality, g("VS_FEAT"), g("VS_KF"), g("VS_PTS"), g("VS_RATE"),
            g("VS_RESETS"), g("EKF_SCALE"), g("EKF_SVAR"), g("EKF_BIAS"), g("EKF_BVAR"),
            g("EKF_HGT"), None if not math.isfinite(conv) else conv >= 0.5,
            tuple(sorted((k, v.value) for k, v in named.items())))


@dataclass(frozen=True)
class VehicleStatus:
    """What ``gcs status`` shows: PX4 mode, armed, landed state, local position [m] and
    velocity [m/s] (NED), battery, health, and VSLAM/EKF state when the companion talks."""

    mode: str
    armed: bool
    landed: str
    position_ned_m: tuple[float, float, float] | None
    velocity_ned_mps: tuple[float, float, float] | None
    battery: Battery | None
    health: Health | None
    vslam: VslamStatus | None


@dataclass(frozen=True)
class Home:
    """Home: latitude, longitude [deg], altitude AMSL [m], and its local NED [m]."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    local_ned_m: tuple[float, float, float]

    @property
    def as_tuple(self) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m) as :mod:`gcs_cli.plan` takes it."""
        return self.lat_deg, self.lon_deg, self.alt_m


def _sensor_names(bits: int) -> tuple[str, ...]:
    names = []
    for bit, entry in M.enums["MAV_SYS_STATUS_SENSOR"].items():
        if bit & bits and bit & (bit - 1) == 0:
            names.append(entry.name.removeprefix("MAV_SYS_STATUS_").removeprefix("SENSOR_")
                         .lower())
    return tuple(names)


class TelemetryError(VehicleError):
    """Telemetry that did not come (TIMEOUT), or a refused request for it."""


class Telemetry:
    """Status, flight mode, armed state, position, home, the vehicle's status texts and
    the companion's NAMED_VALUE_FLOAT values."""

    STATUS_MESSAGES = ("HEARTBEAT", "EXTENDED_SYS_STATE", "LOCAL_POSITION_NED", "SYS_STATUS")
    VSLAM_GRACE_S = 0.6  # how long status waits for the companion's values (4 Hz)

    def __init__(self, conn: Connection) -> None:
        self.conn = conn

    def status(self, timeout_s: float = 5.0) -> VehicleStatus:
        """Collect one fresh sample of each status message (and the companion's values
        when it sends them) within ``timeout_s``."""
        c = self.conn
        t0 = time.monotonic()
        deadline = t0 + timeout_s
        fresh: dict[str, Any] = {}
        if c.heartbeat is None:
            fresh["HEARTBEAT"] = c.wait_vehicle(timeout_s)
        names: set[str] = set()
        while time.monotonic() < deadline:
            have_all = all(k in fresh for k in self.STATUS_MESSAGES)
            vs_done = (names >= set(NAMED_VALUES)
                       or time.monotonic() - t0 >= self.VSLAM_GRACE_S)
            if have_all and vs_done:
                break
            m = c.recv(0.1)
            if m is None:
                continue
            if m.get_srcComponent() == AUTOPILOT_COMPID:
                fresh[m.get_type()] = m
            elif m.get_type() == "NAMED_VALUE_FLOAT" and m.get_srcComponent() == MAV_COMP_ID_VIO:
                names.add(str(m.name))
        hb = fresh.get("HEARTBEAT", c.heartbeat)
        ess = fresh.get("EXTENDED_SYS_STATE")
        lp = fresh.get("LOCAL_POSITION_NED")
        ss = fresh.get("SYS_STATUS")
        battery = health = None
        if ss is not None:
            battery = Battery(ss.voltage_battery / 1000.0 if ss.voltage_battery != 65535
                              else math.nan,
                              ss.current_battery / 100.0 if ss.current_battery >= 0
                              else math.nan,
                              float(ss.battery_remaining) if ss.battery_remaining >= 0
                              else math.nan)
            present, ok = int(ss.onboard_control_sensors_present), int(
                ss.onboard_control_sensors_health)

            def healthy(bit: int) -> bool:
                return bool(present & bit and ok & bit)

            health = Health(healthy(M.MAV_SYS_STATUS_AHRS),
                            healthy(M.MAV_SYS_STATUS_SENSOR_VISION_POSITION),
                            healthy(M.MAV_SYS_STATUS_PREARM_CHECK),
                            _sensor_names(present & ~ok))
        vslam = VslamStatus.of(c.named_values) if c.named_values else None
        return VehicleStatus(
            mode_of(hb), armed_of(hb),
            LANDED_STATES.get(int(ess.landed_state), str(ess.landed_state)) if ess
            else "unknown",
            ned_of(lp) if lp is not None else None,
            (float(lp.vx), float(lp.vy), float(lp.vz)) if lp is not None else None,
            battery, health, vslam)

    def mode(self, timeout_s: float = 5.0) -> str:
        """The PX4 flight mode in the autopilot's last HEARTBEAT (waits for the first one;
        LinkError NO_VEHICLE when none comes within ``timeout_s`` [s])."""
        return mode_of(self.conn.wait_vehicle(timeout_s))

    def armed(self, timeout_s: float = 5.0) -> bool:
        """True when the autopilot's last HEARTBEAT says armed (waits as :meth:`mode`)."""
        return armed_of(self.conn.wait_vehicle(timeout_s))

    def status_texts(self) -> tuple[StatusText, ...]:
        """The STATUSTEXTs received from the vehicle so far (the last 200), oldest first."""
        return tuple(self.conn.texts)

    def companion_values(self) -> dict[str, NamedValue]:
        """The companion's last NAMED_VALUE_FLOAT of each name (component 197; names as in
        wire.vio.NAMED_VALUES)."""
        return dict(self.conn.named_values)

    def home(self, timeout_s: float = 5.0, error: type[VehicleError] = TelemetryError
             ) -> Home:
        """The home position (asked for when none was received yet)."""
        m = self.conn.latest.get("HOME_POSITION")
        if m is None:
            m = self.conn.request_message(M.MAVLINK_MSG_ID_HOME_POSITION, "HOME_POSITION",
                                          timeout_s, error)
        return Home(m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3,
                    (float(m.x), float(m.y), float(m.z)))

    def position_ned(self, timeout_s: float = 2.0) -> tuple[float, float, float]:
        """The next LOCAL_POSITION_NED position [m] (TelemetryError TIMEOUT when none
        comes within ``timeout_s`` [s])."""
        return ned_of(self.conn.next_of("LOCAL_POSITION_NED", timeout_s,
                                        error=TelemetryError))
