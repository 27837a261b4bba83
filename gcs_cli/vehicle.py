"""A MAVSDK-style ground-station library over one MAVLink link (pymavlink underneath).

One class per capability, all on one :class:`Connection`:

- :class:`Telemetry`: status (mode, armed, landed, position, battery, health, the
  companion's VSLAM and EKF state) and the home position;
- :class:`Action`: arm, disarm, take-off, land, return to launch, flight mode, go to a
  local NED position;
- :class:`Mission`: upload, download, clear and start, on the autopilot (component 1) or
  on the companion (component 197, reached through the autopilot's forwarding);
- :class:`Param`: list, get and set (PX4's bytewise integer encoding);
- :class:`Vslam`: the companion's VSLAM init and reset commands and its status;
- :class:`Recorder`: the link's traffic to a ``.tlog``.

Each operation waits for the vehicle's acknowledgement and then for the vehicle state it
should cause (armed in HEARTBEAT, the altitude reached, the mode in HEARTBEAT, landed and
disarmed, ...). A refusal or a timeout raises a :class:`VehicleError` subclass carrying a
:class:`Result`, a message and the vehicle's own reason (the STATUSTEXT it sent). Nothing
here prints or exits. Positions are local NED [m] with the autopilot's origin; the home
position is latitude/longitude [deg] and altitude AMSL [m].
"""

from __future__ import annotations

import math
import os
import struct
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import IO, Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from gcs_cli import plan  # noqa: E402
from wire.mav import FORCE_DISARM_MAGIC, MavResult  # noqa: E402
from wire.px4_modes import custom_mode, custom_mode_of, mode_name  # noqa: E402
from wire.signing import KEY_LEN, timestamp_of  # noqa: E402
from wire.vio import (  # noqa: E402
    MAV_CMD_VSLAM_INIT,
    MAV_CMD_VSLAM_RESET,
    MAV_COMP_ID_VIO,
    NAMED_VALUES,
    VS_QUAL_CODES,
    VS_STATE_CODES,
)

M = mavutil.mavlink
GCS_SYSID = 255
GCS_COMPID = 190  # MAV_COMP_ID_MISSIONPLANNER, as QGroundControl
AUTOPILOT_COMPID = 1
RESEND_S = 1.0  # re-send a command or protocol message after this long without an answer
REASON_WAIT_S = 0.3  # after a refusal, wait this long for the STATUSTEXT that says why
LANDED_STATES = {0: "unknown", 1: "on ground", 2: "in air", 3: "taking off", 4: "landing"}
VS_STATE_NAMES = {v: k for k, v in VS_STATE_CODES.items()}
VS_QUAL_NAMES = {v: k for k, v in VS_QUAL_CODES.items()}


class Result(Enum):
    """Outcome of an operation (MAVLink's MAV_RESULT plus what a ground station adds)."""

    SUCCESS = "success"
    TEMPORARILY_REJECTED = "temporarily_rejected"
    DENIED = "denied"
    UNSUPPORTED = "unsupported"
    FAILED = "failed"
    IN_PROGRESS = "in_progress"
    CANCELLED = "cancelled"
    TIMEOUT = "timeout"
    NO_VEHICLE = "no_vehicle"
    CONNECTION_ERROR = "connection_error"
    INVALID_ARGUMENT = "invalid_argument"
    PROTOCOL_ERROR = "protocol_error"

    @staticmethod
    def of_mav_result(code: int) -> Result:
        """The Result of a COMMAND_ACK ``result`` (MAV_RESULT)."""
        of: dict[int, Result] = {
            MavResult.ACCEPTED: Result.SUCCESS,
            MavResult.TEMPORARILY_REJECTED: Result.TEMPORARILY_REJECTED,
            MavResult.DENIED: Result.DENIED, MavResult.UNSUPPORTED: Result.UNSUPPORTED,
            MavResult.FAILED: Result.FAILED, MavResult.IN_PROGRESS: Result.IN_PROGRESS,
            MavResult.CANCELLED: Result.CANCELLED}
        return of.get(code, Result.FAILED)


def _mav_result_name(code: int) -> str:
    """MAV_RESULT name of ``code`` (``ACCEPTED``, ...), the number itself if unknown."""
    try:
        return MavResult(code).name
    except ValueError:
        return str(code)


class VehicleError(Exception):
    """An operation the vehicle refused, or that timed out.

    ``result`` says which, ``message`` what was tried and what happened, ``reason`` the
    vehicle's own words (its STATUSTEXT), empty when it sent none.
    """

    def __init__(self, result: Result, message: str, reason: str = "") -> None:
        super().__init__(message)
        self.result = result
        self.message = message
        self.reason = reason

    def __str__(self) -> str:
        return f"{self.message}: {self.reason}" if self.reason else self.message


class LinkError(VehicleError):
    """The link could not be opened, or no vehicle answers on it."""


class ActionError(VehicleError):
    """Arming, take-off, landing, mode changes and go-to."""


class MissionError(VehicleError):
    """The mission protocol."""


class ParamError(VehicleError):
    """The parameter protocol."""


class VslamError(VehicleError):
    """The companion's VSLAM commands and status."""


# -- the link ----------------------------------------------------------------------------
def normalize_url(url: str) -> str:
    """The pymavlink form of a connection URL.

    Accepts MAVSDK/QGroundControl-style URLs (``udpin://0.0.0.0:14550`` listens,
    ``udp://:14550`` listens as in MAVSDK, ``udpout://host:port`` sends first,
    ``tcp://host:port``, ``serial:///dev/ttyACM0:57600``) and pymavlink's own
    (``udpin:0.0.0.0:14550``). ValueError for anything else.
    """
    u = url.strip()
    if "://" in u:
        scheme, rest = u.split("://", 1)
        scheme = scheme.lower()
        if scheme in ("udpin", "udp"):
            host, _, port = rest.rpartition(":")
            if not port.isdigit():
                raise ValueError(f"{url}: expected {scheme}://HOST:PORT")
            return f"udpin:{host or '0.0.0.0'}:{port}"
        if scheme in ("udpout", "tcp", "tcpin"):
            host, _, port = rest.rpartition(":")
            if not host or not port.isdigit():
                raise ValueError(f"{url}: expected {scheme}://HOST:PORT")
            return f"{scheme}:{host}:{port}"
        if scheme == "serial":
            dev, _, baud = rest.rpartition(":")
            if not dev or not baud.isdigit():
                raise ValueError(f"{url}: expected serial:///dev/DEVICE:BAUD")
            return f"{dev},{baud}"
        raise ValueError(f"{url}: unknown scheme {scheme!r} (udpin, udpout, udp, tcp, "
                         "tcpin, serial)")
    if u.split(":", 1)[0] in ("udpin", "udpout", "udp", "tcp", "tcpin") or u.startswith("/"):
        return u
    raise ValueError(f"{url}: not a connection URL (e.g. udpin://0.0.0.0:14550)")


@dataclass(frozen=True)
class StatusText:
    """One STATUSTEXT: MAV_SEVERITY (0 emergency .. 7 debug), text, sending component."""

    severity: int
    text: str
    component: int


@dataclass(frozen=True)
class NamedValue:
    """One NAMED_VALUE_FLOAT from the companion: value and the sender's time [ms]."""

    value: float
    time_boot_ms: int


@dataclass(frozen=True)
class CommandAck:
    """A COMMAND_ACK: the result, its MAV_RESULT code, and the vehicle's reason."""

    result: Result
    mav_result: int
    reason: str


class Connection:
    """One MAVLink link to one vehicle (system ``sysid``).

    Received messages from that system update the caches (``heartbeat``, ``latest`` by
    type from the autopilot, ``texts``, ``named_values`` from the companion); a GCS
    HEARTBEAT goes out every second while the connection is being read, so that an
    autopilot reached with ``udpout`` knows where to send.
    """

    def __init__(self, url: str, sysid: int = 1, *, gcs_sysid: int = GCS_SYSID,
                 gcs_compid: int = GCS_COMPID, heartbeat_period_s: float = 1.0,
                 signing_key: bytes | None = None) -> None:
        self.url = url
        self.sysid = sysid
        self.gcs_sysid = gcs_sysid
        self.gcs_compid = gcs_compid
        try:
            address = normalize_url(url)
        except ValueError as exc:
            raise LinkError(Result.INVALID_ARGUMENT, str(exc)) from None
        try:
            self._conn: Any = mavutil.mavlink_connection(
                address, source_system=gcs_sysid, source_component=gcs_compid)
        except OSError as exc:
            raise LinkError(Result.CONNECTION_ERROR,
                            f"cannot open {url}: {exc.strerror or exc}") from None
        if signing_key is not None:
            if len(signing_key) != KEY_LEN:
                self._conn.close()
                raise LinkError(Result.INVALID_ARGUMENT,
                                f"signing key: {len(signing_key)} bytes, expected {KEY_LEN}")
            # MAVLink 2 signing: everything sent is signed, unsigned or wrongly signed
            # messages from the vehicle are dropped (pymavlink checks them). The link id
            # differs per process, so that two gcs commands at once are separate streams
            # (each with its own increasing timestamps) for the vehicle.
            self._conn.setup_signing(
                signing_key, sign_outgoing=True, allow_unsigned_callback=None,
                link_id=os.getpid() & 0xFF,
                initial_timestamp=timestamp_of(time.time()))
        self.signed = signing_key is not None
        self.heartbeat: Any = None  # the autopilot's last HEARTBEAT
        self.latest: dict[str, Any] = {}  # the autopilot's last message of each type
        self.texts: list[StatusText] = []
        self.named_values: dict[str, NamedValue] = {}
        self.named_count = 0  # NAMED_VALUE_FLOATs received from the companion
        self.received = 0
        self.on_message: Callable[[Any], None] | None = None  # sees every message (tlog)
        self._hb_period_s = heartbeat_period_s
        self._next_hb_s = 0.0

    def close(self) -> None:
        """Close the link."""
        self._conn.close()

    def __enter__(self) -> Connection:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def mav(self) -> Any:
        """pymavlink's MAVLink object (``*_send`` helpers), packing as the GCS."""
        return self._conn.mav

    def _tick(self) -> None:
        now = time.monotonic()
        if now >= self._next_hb_s:
            self._next_hb_s = now + self._hb_period_s
            try:
                self.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                        M.MAV_STATE_ACTIVE)
            except OSError:
                pass  # udpin before the first packet: nowhere to send yet

    def recv(self, timeout_s: float) -> Any:
        """The next message from the vehicle, or None after ``timeout_s`` [s]."""
        self._tick()
        try:
            m = self._conn.recv_match(blocking=True, timeout=max(0.0, timeout_s))
        except OSError as exc:
            raise LinkError(Result.CONNECTION_ERROR,
                            f"link {self.url} failed: {exc.strerror or exc}") from None
        if m is None or m.get_type() == "BAD_DATA":
            return None
        if self.on_message is not None:
            self.on_message(m)
        if m.get_srcSystem() != self.sysid:
            return None
        self.received += 1
        self._note(m)
        return m

    def _note(self, m: Any) -> None:
        t = m.get_type()
        comp = m.get_srcComponent()
        if t == "STATUSTEXT":
            self.texts.append(StatusText(int(m.severity), str(m.text), comp))
            del self.texts[:-200]
        elif t == "NAMED_VALUE_FLOAT" and comp == MAV_COMP_ID_VIO:
            self.named_values[str(m.name)] = NamedValue(float(m.value), int(m.time_boot_ms))
            self.named_count += 1
        if comp != AUTOPILOT_COMPID:
            return
        if t == "HEARTBEAT":
            self.heartbeat = m
        self.latest[t] = m

    def wait(self, match: Callable[[Any], bool], timeout_s: float, what: str,
             error: type[VehicleError] = VehicleError) -> Any:
        """The first message for which ``match`` is true; ``error`` (TIMEOUT) naming
        ``what`` if none comes within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise error(Result.TIMEOUT, f"no {what} within {timeout_s:g} s")
            m = self.recv(min(left, 0.2))
            if m is not None and match(m):
                return m

    def wait_vehicle(self, timeout_s: float) -> Any:
        """The autopilot's HEARTBEAT (LinkError NO_VEHICLE if none comes)."""
        if self.heartbeat is not None:
            return self.heartbeat
        try:
            return self.wait(lambda m: m.get_type() == "HEARTBEAT"
                             and m.get_srcComponent() == AUTOPILOT_COMPID, timeout_s,
                             "heartbeat")
        except VehicleError:
            raise LinkError(Result.NO_VEHICLE, f"no heartbeat from system {self.sysid} on "
                            f"{self.url} within {timeout_s:g} s") from None

    def latest_of(self, msg_type: str, timeout_s: float, error: type[VehicleError]
                  = VehicleError) -> Any:
        """The autopilot's last ``msg_type``, waiting for one if none was seen yet."""
        if msg_type in self.latest:
            return self.latest[msg_type]
        return self.wait(lambda m: m.get_type() == msg_type
                         and m.get_srcComponent() == AUTOPILOT_COMPID, timeout_s, msg_type,
                         error)

    def next_of(self, msg_type: str, timeout_s: float, component: int = AUTOPILOT_COMPID,
                error: type[VehicleError] = VehicleError) -> Any:
        """The next ``msg_type`` from ``component``."""
        return self.wait(lambda m: m.get_type() == msg_type
                         and m.get_srcComponent() == component, timeout_s, msg_type, error)

    def text_mark(self) -> int:
        """A mark for :meth:`reason_since`."""
        return len(self.texts)

    def reason_since(self, mark: int) -> str:
        """The warnings and errors (STATUSTEXT severity <= 4) received since ``mark``."""
        texts = [t.text for t in self.texts[mark:] if t.severity <= M.MAV_SEVERITY_WARNING]
        return "; ".join(dict.fromkeys(texts))

    def _for_us(self, m: Any) -> bool:
        ts = getattr(m, "target_system", 0)
        tc = getattr(m, "target_component", 0)
        return ts in (0, self.gcs_sysid) and tc in (0, self.gcs_compid)

    def command(self, cmd: int, params: Sequence[float] = (), *,
                component: int = AUTOPILOT_COMPID, timeout_s: float = 5.0,
                command_int: tuple[int, int, int, float] | None = None) -> CommandAck:
        """Send a command and wait for its COMMAND_ACK (re-sent every second).

        ``params`` are param1..param7 (COMMAND_LONG), or param1..param4 when
        ``command_int`` = (frame, x, y, z) asks for a COMMAND_INT. Returns the final
        answer (IN_PROGRESS answers are waited through) with the vehicle's reason when it
        refused; a TIMEOUT answer if none came.
        """
        p = [float(v) for v in params]
        mark = self.text_mark()
        deadline = time.monotonic() + timeout_s
        attempt = 0
        resend_at = 0.0
        while True:
            now = time.monotonic()
            if now >= deadline:
                return CommandAck(Result.TIMEOUT, -1, self.reason_since(mark))
            if now >= resend_at:
                self._send_command(cmd, p, component, attempt, command_int)
                attempt += 1
                resend_at = now + RESEND_S
            m = self.recv(min(deadline, resend_at) - now)
            if (m is None or m.get_type() != "COMMAND_ACK" or m.command != cmd
                    or m.get_srcComponent() != component or not self._for_us(m)):
                continue
            code = int(m.result)
            if code == M.MAV_RESULT_IN_PROGRESS:
                resend_at = deadline  # the vehicle is working on it: wait, do not repeat
                continue
            result = Result.of_mav_result(code)
            if result != Result.SUCCESS:
                self._linger_for_reason(mark)
            return CommandAck(result, code, self.reason_since(mark))

    def _send_command(self, cmd: int, p: list[float], component: int, attempt: int,
                      command_int: tuple[int, int, int, float] | None) -> None:
        if command_int is None:
            q = (p + [0.0] * 7)[:7]
            self.mav.command_long_send(self.sysid, component, cmd, min(attempt, 255), *q)
        else:
            frame, x, y, z = command_int
            q = (p + [0.0] * 4)[:4]
            self.mav.command_int_send(self.sysid, component, frame, cmd, 0, 0, *q, x, y, z)

    def _linger_for_reason(self, mark: int) -> None:
        end = time.monotonic() + REASON_WAIT_S
        while not self.reason_since(mark):
            left = end - time.monotonic()
            if left <= 0:
                return
            self.recv(left)

    def request_message(self, msg_id: int, msg_type: str, timeout_s: float,
                        error: type[VehicleError] = VehicleError) -> Any:
        """Ask for one message (MAV_CMD_REQUEST_MESSAGE) and return it."""
        deadline = time.monotonic() + timeout_s
        ack = self.command(M.MAV_CMD_REQUEST_MESSAGE, (msg_id,), timeout_s=timeout_s)
        if ack.result == Result.SUCCESS:
            left = max(0.1, deadline - time.monotonic())
            return self.next_of(msg_type, left, error=error)
        if ack.result == Result.TIMEOUT:
            raise error(Result.TIMEOUT, f"no answer to the {msg_type} request", ack.reason)
        raise error(ack.result, f"{msg_type} request refused ({ack.result.name})", ack.reason)


def _check(ack: CommandAck, what: str, error: type[VehicleError]) -> None:
    if ack.result == Result.SUCCESS:
        return
    if ack.result == Result.TIMEOUT:
        raise error(Result.TIMEOUT, f"{what}: no answer (COMMAND_ACK) from the vehicle",
                    ack.reason)
    raise error(ack.result, f"{what} refused ({_mav_result_name(ack.mav_result)})",
                ack.reason)


def _mode(hb: Any) -> str:
    return mode_name(int(hb.custom_mode)) if hb is not None else "unknown"


def _armed(hb: Any) -> bool:
    return bool(hb is not None and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


def _ned(m: Any) -> tuple[float, float, float]:
    return float(m.x), float(m.y), float(m.z)


# -- telemetry ---------------------------------------------------------------------------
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


class Telemetry:
    """Status and home position."""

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
            _mode(hb), _armed(hb),
            LANDED_STATES.get(int(ess.landed_state), str(ess.landed_state)) if ess
            else "unknown",
            _ned(lp) if lp is not None else None,
            (float(lp.vx), float(lp.vy), float(lp.vz)) if lp is not None else None,
            battery, health, vslam)

    def home(self, timeout_s: float = 5.0, error: type[VehicleError] = VehicleError) -> Home:
        """The home position (asked for when none was received yet)."""
        m = self.conn.latest.get("HOME_POSITION")
        if m is None:
            m = self.conn.request_message(M.MAVLINK_MSG_ID_HOME_POSITION, "HOME_POSITION",
                                          timeout_s, error)
        return Home(m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3,
                    (float(m.x), float(m.y), float(m.z)))

    def position_ned(self, timeout_s: float = 2.0) -> tuple[float, float, float]:
        """The next LOCAL_POSITION_NED position [m]."""
        return _ned(self.conn.next_of("LOCAL_POSITION_NED", timeout_s))


# -- actions -----------------------------------------------------------------------------
@dataclass(frozen=True)
class ActionReport:
    """What an action did: a sentence, and the vehicle's mode, armed state and local
    position [m, NED] when it was done, ``elapsed_s`` after the command was sent."""

    action: str
    summary: str
    mode: str
    armed: bool
    position_ned_m: tuple[float, float, float] | None
    elapsed_s: float


class Action:
    """Arm, disarm, take-off, land, RTL, flight mode and go-to on the autopilot."""

    def __init__(self, conn: Connection) -> None:
        self.conn = conn
        self.telemetry = Telemetry(conn)

    def _report(self, action: str, summary: str, t0: float) -> ActionReport:
        c = self.conn
        lp = c.latest.get("LOCAL_POSITION_NED")
        return ActionReport(action, summary, _mode(c.heartbeat), _armed(c.heartbeat),
                            _ned(lp) if lp is not None else None,
                            round(time.monotonic() - t0, 3))

    def _command(self, what: str, cmd: int, params: Sequence[float], deadline: float,
                 command_int: tuple[int, int, int, float] | None = None) -> None:
        left = max(0.5, deadline - time.monotonic())
        ack = self.conn.command(cmd, params, timeout_s=min(left, 5.0),
                                command_int=command_int)
        _check(ack, what, ActionError)

    def _wait_heartbeat(self, cond: Callable[[Any], bool], deadline: float, what: str) -> Any:
        return self.conn.wait(lambda m: m.get_type() == "HEARTBEAT"
                              and m.get_srcComponent() == AUTOPILOT_COMPID and cond(m),
                              max(0.0, deadline - time.monotonic()), what, ActionError)

    def arm(self, timeout_s: float = 10.0) -> ActionReport:
        """Arm; done when HEARTBEAT says armed."""
        t0 = time.monotonic()
        deadline = t0 + timeout_s
        self.conn.wait_vehicle(timeout_s)
        self._command("arming", M.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), deadline)
        self._wait_heartbeat(_armed, deadline, "armed HEARTBEAT")
        return self._report("arm", "armed", t0)

    def disarm(self, force: bool = False, timeout_s: float = 10.0) -> ActionReport:
        """Disarm (``force``: even in flight, PX4's 21196); done when HEARTBEAT says so."""
        t0 = time.monotonic()
        deadline = t0 + timeout_s
        self.conn.wait_vehicle(timeout_s)
        self._command("disarming", M.MAV_CMD_COMPONENT_ARM_DISARM,
                      (0.0, float(FORCE_DISARM_MAGIC) if force else 0.0), deadline)
        self._wait_heartbeat(lambda m: not _armed(m), deadline, "disarmed HEARTBEAT")
        return self._report("disarm", "disarmed" + (" (forced)" if force else ""), t0)

    def takeoff(self, alt_m: float | None = None, timeout_s: float = 30.0,
                tolerance_m: float = 0.05) -> ActionReport:
        """Take off to ``alt_m`` [m] above the ground (None: the vehicle's MIS_TAKEOFF_ALT);
        done when LOCAL_POSITION_NED is within ``tolerance_m`` of that height and climbing
        slower than 0.2 m/s."""
        t0 = time.monotonic()
        deadline = t0 + timeout_s
        c = self.conn
        c.wait_vehicle(timeout_s)
        if alt_m is not None and not (math.isfinite(alt_m) and alt_m > 0):
            raise ActionError(Result.INVALID_ARGUMENT, f"take-off altitude {alt_m} m: must "
                              "be a positive number")
        home = self.telemetry.home(max(0.5, deadline - time.monotonic()), ActionError)
        alt = alt_m if alt_m is not None else Param(c).get(
            "MIS_TAKEOFF_ALT", max(0.5, deadline - time.monotonic())).value
        ess = c.latest_of("EXTENDED_SYS_STATE", max(0.5, deadline - time.monotonic()),
                          ActionError)
        here = _ned(c.next_of("LOCAL_POSITION_NED", max(0.5, deadline - time.monotonic()),
                              error=ActionError))
        on_ground = int(ess.landed_state) == M.MAV_LANDED_STATE_ON_GROUND
        ground_z = here[2] if on_ground else home.local_ned_m[2]
        target_z = ground_z - alt
        self._command("take-off", M.MAV_CMD_NAV_TAKEOFF,
                      (0, 0, 0, math.nan, math.nan, math.nan,
                       home.alt_m + alt if alt_m is not None else math.nan), deadline)
        lp = c.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED"
                    and abs(m.z - target_z) <= tolerance_m and abs(m.vz) < 0.2,
                    max(0.0, deadline - time.monotonic()),
                    f"altitude {alt:.2f} m (D {target_z:.2f} m)", ActionError)
        return self._report("takeoff", f"took off to {ground_z - lp.z:.2f} m above the "
                            f"ground (asked {alt:.2f} m; D {lp.z:.2f} m)", t0)

    def _wait_landed_and_disarmed(self, deadline: float, disarm_wait_s: float = 5.0) -> str:
        """On the ground, then disarmed: until ``deadline`` when the vehicle disarms by
        itself after landing (PX4's COM_DISARM_LAND > 0; its seconds are the vehicle's,
        which a slow simulation stretches), not at all when it does not (<= 0), and
        ``disarm_wait_s`` [s] when it does not say."""
        c = self.conn
        c.wait(lambda m: m.get_type() == "EXTENDED_SYS_STATE"
               and m.get_srcComponent() == AUTOPILOT_COMPID
               and int(m.landed_state) == M.MAV_LANDED_STATE_ON_GROUND,
               max(0.0, deadline - time.monotonic()), "landing (landed state on ground)",
               ActionError)
        if not _armed(c.heartbeat):
            return "landed and disarmed"
        try:
            auto_s = Param(c).get("COM_DISARM_LAND", max(0.5, min(
                2.0, deadline - time.monotonic()))).value
        except ParamError:
            auto_s = math.nan
        if not _armed(c.heartbeat):
            return "landed and disarmed"
        if auto_s <= 0:
            return "landed (still armed)"
        until = deadline if auto_s > 0 else min(deadline, time.monotonic() + disarm_wait_s)
        try:
            self._wait_heartbeat(lambda m: not _armed(m), until, "disarm")
        except ActionError:
            return "landed (still armed)"
        return "landed and disarmed"

    def land(self, timeout_s: float = 60.0) -> ActionReport:
        """Land where the vehicle is; done when it is on the ground (and, unless the
        vehicle's auto-disarm is off, disarmed)."""
        t0 = time.monotonic()
        deadline = t0 + timeout_s
        self.conn.wait_vehicle(timeout_s)
        self._command("landing", M.MAV_CMD_NAV_LAND, (), deadline)
        return self._report("land", self._wait_landed_and_disarmed(deadline), t0)

    def rtl(self, timeout_s: float = 120.0) -> ActionReport:
        """Return to launch and land; done when on the ground (and disarmed)."""
        t0 = time.monotonic()
        deadline = t0 + timeout_s
        self.conn.wait_vehicle(timeout_s)
        self._command("return to launch", M.MAV_CMD_NAV_RETURN_TO_LAUNCH, (), deadline)
        self._wait_heartbeat(lambda m: _mode(m) in ("AUTO.RTL", "AUTO.LAND") or not _armed(m),
                             deadline, "AUTO.RTL in HEARTBEAT")
        done = self._wait_landed_and_disarmed(deadline)
        return self._report("rtl", f"returned to launch, {done}", t0)

    def set_mode(self, name: str, timeout_s: float = 10.0) -> ActionReport:
        """Switch to the PX4 mode ``name`` (e.g. ``POSCTL``, ``AUTO.LOITER``); done when
        HEARTBEAT's custom_mode shows it."""
        try:
            main, sub = custom_mode_of(name)
        except ValueError as exc:
            raise ActionError(Result.INVALID_ARGUMENT, str(exc)) from None
        t0 = time.monotonic()
        deadline = t0 + timeout_s
        self.conn.wait_vehicle(timeout_s)
        want = custom_mode(main, sub)
        target = mode_name(want)
        self._command(f"mode {target}", M.MAV_CMD_DO_SET_MODE,
                      (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub), deadline)
        self._wait_heartbeat(lambda m: int(m.custom_mode) == want, deadline,
                             f"{target} in HEARTBEAT")
        return self._report("mode", f"mode {target}", t0)

    def goto(self, north_m: float, east_m: float, down_m: float, yaw_deg: float | None = None,
             timeout_s: float = 60.0, tolerance_m: float = 0.1) -> ActionReport:
        """Fly to a local NED position [m] (yaw [deg], None: keep) and hold there.

        The autopilot takes a go-to as MAV_CMD_DO_REPOSITION to a global position, so the
        target is projected about the vehicle's HOME_POSITION (as the autopilot projects)
        and sent as COMMAND_INT (1e-7 deg: about 1 cm). Done when LOCAL_POSITION_NED is
        within ``tolerance_m`` of the target and slower than 0.2 m/s.
        """
        for v, n in ((north_m, "north"), (east_m, "east"), (down_m, "down")):
            if not math.isfinite(v):
                raise ActionError(Result.INVALID_ARGUMENT, f"go-to {n}: {v} is not a number")
        t0 = time.monotonic()
        deadline = t0 + timeout_s
        self.conn.wait_vehicle(timeout_s)
        home = self.telemetry.home(max(0.5, deadline - time.monotonic()), ActionError)
        lat, lon = plan.global_of(north_m, east_m, home.as_tuple)
        alt = home.alt_m - down_m
        yaw = float(yaw_deg) if yaw_deg is not None else math.nan
        self._command("go-to", M.MAV_CMD_DO_REPOSITION,
                      (-1.0, M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0.0, yaw), deadline,
                      command_int=(M.MAV_FRAME_GLOBAL, int(round(lat * 1e7)),
                                   int(round(lon * 1e7)), alt))
        tgt = (north_m, east_m, down_m)

        def arrived(m: Any) -> bool:
            if m.get_type() != "LOCAL_POSITION_NED":
                return False
            err = math.dist(_ned(m), tgt)
            return err <= tolerance_m and math.hypot(m.vx, m.vy, m.vz) < 0.2

        lp = self.conn.wait(arrived, max(0.0, deadline - time.monotonic()),
                            f"arrival within {tolerance_m:g} m of N {north_m:g} E {east_m:g} "
                            f"D {down_m:g}", ActionError)
        err = math.dist(_ned(lp), tgt)
        return self._report("goto", f"arrived at N {lp.x:.2f} E {lp.y:.2f} D {lp.z:.2f} m "
                            f"({err:.2f} m from the target)", t0)


# -- missions ----------------------------------------------------------------------------
def item_to_int_fields(item: plan.Item) -> tuple[int, int, float]:
    """MISSION_ITEM_INT x, y, z of an item (degE7, local m * 1e4, or params)."""
    def i(v: float, scale: float) -> int:
        return int(round(v * scale)) if math.isfinite(v) else 0

    if item.is_global:
        return i(item.x, 1e7), i(item.y, 1e7), item.z
    if item.is_local:
        return i(item.x, 1e4), i(item.y, 1e4), item.z
    return i(item.x, 1.0), i(item.y, 1.0), item.z


def item_of_msg(m: Any) -> plan.Item:
    """A :class:`gcs_cli.plan.Item` from a MISSION_ITEM_INT."""
    frame = int(m.frame)
    scale = 1e-7 if frame in plan.GLOBAL_FRAMES else 1e-4 if frame == plan.MAV_FRAME_LOCAL_NED \
        else 1.0
    return plan.Item(int(m.command), frame, float(m.param1), float(m.param2),
                     float(m.param3), float(m.param4), m.x * scale, m.y * scale, float(m.z),
                     bool(m.autocontinue))


@dataclass(frozen=True)
class MissionReport:
    """What a mission operation did: a sentence, the item count, and for a started
    mission the items reached (seq) and the mode it ended in."""

    summary: str
    count: int
    reached: tuple[int, ...] = ()
    mode: str = ""


MISSION_RETRIES = 5


class Mission:
    """The mission protocol (INT messages) with the autopilot, or with the companion
    (``component`` 197, its local NED waypoints) through the autopilot's forwarding."""

    def __init__(self, conn: Connection, component: int = AUTOPILOT_COMPID) -> None:
        self.conn = conn
        self.component = component
        self.who = "the companion" if component == MAV_COMP_ID_VIO else "the autopilot"

    def _from_peer(self, m: Any, types: tuple[str, ...]) -> bool:
        return (m.get_type() in types and m.get_srcComponent() == self.component
                and self.conn._for_us(m) and int(getattr(m, "mission_type", 0)) == 0)

    def _nack(self, m: Any, what: str) -> MissionError:
        code = int(m.type)
        name = M.enums["MAV_MISSION_RESULT"].get(code)
        text = name.name.removeprefix("MAV_MISSION_") if name else str(code)
        return MissionError(Result.DENIED, f"{what} refused by {self.who} ({text})",
                            self.conn.reason_since(self._mark))

    def _exchange(self, send: Callable[[], None], types: tuple[str, ...], deadline: float,
                  what: str, accept: Callable[[Any], bool] = lambda m: True) -> Any:
        """Send, then wait for one of ``types`` from the peer (that ``accept`` takes),
        re-sending on silence."""
        for _ in range(MISSION_RETRIES + 1):
            send()
            left = deadline - time.monotonic()
            if left <= 0:
                break
            try:
                return self.conn.wait(lambda m: self._from_peer(m, types) and accept(m),
                                      min(RESEND_S, left), what, MissionError)
            except MissionError:
                continue
        raise MissionError(Result.TIMEOUT, f"no {what} from {self.who}",
                           self.conn.reason_since(self._mark))

    def upload(self, items: Sequence[plan.Item], timeout_s: float = 15.0) -> MissionReport:
        """Replace the mission with ``items`` (an empty list clears it)."""
        c = self.conn
        c.wait_vehicle(timeout_s)
        self._mark = c.text_mark()
        deadline = time.monotonic() + timeout_s
        n = len(items)
        sysid, comp = c.sysid, self.component
        types = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
        m = self._exchange(lambda: c.mav.mission_count_send(sysid, comp, n, 0), types,
                           deadline, "answer to MISSION_COUNT")
        sent_upto = -1
        last_seq = 0
        silent = 0
        while True:
            if m is None:  # silence after the last item sent: send it again
                silent += 1
                if silent > MISSION_RETRIES or time.monotonic() >= deadline:
                    raise MissionError(Result.TIMEOUT, f"upload to {self.who} stalled after "
                                       f"item {last_seq} of {n}", c.reason_since(self._mark))
                seq = last_seq
            elif m.get_type() == "MISSION_ACK":
                if int(m.type) != M.MAV_MISSION_ACCEPTED:
                    raise self._nack(m, f"upload of {n} items")
                if sent_upto != n - 1:
                    raise MissionError(Result.PROTOCOL_ERROR, f"{self.who} accepted the upload "
                                       f"after {sent_upto + 1} of {n} items")
                return MissionReport(f"uploaded {n} items to {self.who}", n)
            else:
                seq = int(m.seq)
                silent = 0
                if not 0 <= seq < n:
                    raise MissionError(Result.PROTOCOL_ERROR,
                                       f"{self.who} asked for item {seq} of {n}")
            it = items[seq]
            x, y, z = item_to_int_fields(it)
            c.mav.mission_item_int_send(sysid, comp, seq, it.frame, it.command, int(seq == 0),
                                        int(it.autocontinue), it.param1, it.param2, it.param3,
                                        it.param4, x, y, z, 0)
            last_seq, sent_upto = seq, max(sent_upto, seq)
            left = deadline - time.monotonic()
            try:
                m = c.wait(lambda m: self._from_peer(m, types), max(0.0, min(RESEND_S, left)),
                           "mission request", MissionError)
            except MissionError:
                m = None

    def download(self, timeout_s: float = 15.0) -> tuple[plan.Item, ...]:
        """The mission stored on the vehicle (or the companion)."""
        c = self.conn
        c.wait_vehicle(timeout_s)
        self._mark = c.text_mark()
        deadline = time.monotonic() + timeout_s
        sysid, comp = c.sysid, self.component
        m = self._exchange(lambda: c.mav.mission_request_list_send(sysid, comp, 0),
                           ("MISSION_COUNT", "MISSION_ACK"), deadline, "MISSION_COUNT")
        if m.get_type() == "MISSION_ACK":
            raise self._nack(m, "download")
        items: list[plan.Item] = []
        for seq in range(int(m.count)):
            def ask(seq: int = seq) -> None:
                c.mav.mission_request_int_send(sysid, comp, seq, 0)

            def this_one(g: Any, seq: int = seq) -> bool:
                return g.get_type() == "MISSION_ACK" or int(g.seq) == seq

            got = self._exchange(ask, ("MISSION_ITEM_INT", "MISSION_ACK"), deadline,
                                 f"mission item {seq}", this_one)
            if got.get_type() == "MISSION_ACK":
                raise self._nack(got, f"download of item {seq}")
            items.append(item_of_msg(got))
        c.mav.mission_ack_send(sysid, comp, M.MAV_MISSION_ACCEPTED, 0)
        return tuple(items)

    def clear(self, timeout_s: float = 10.0) -> MissionReport:
        """Delete the stored mission."""
        c = self.conn
        c.wait_vehicle(timeout_s)
        self._mark = c.text_mark()
        deadline = time.monotonic() + timeout_s
        m = self._exchange(lambda: c.mav.mission_clear_all_send(c.sysid, self.component, 0),
                           ("MISSION_ACK",), deadline, "MISSION_ACK")
        if int(m.type) != M.MAV_MISSION_ACCEPTED:
            raise self._nack(m, "clear")
        return MissionReport(f"cleared the mission on {self.who}", 0)

    def start(self, first: int = 0, wait_finished: bool = False, timeout_s: float = 30.0
              ) -> MissionReport:
        """MAV_CMD_MISSION_START from item ``first``.

        On the autopilot: done when HEARTBEAT shows AUTO.MISSION, or (``wait_finished``)
        when the last item is reached or the vehicle leaves AUTO.MISSION. On the
        companion: done when the autopilot is in OFFBOARD (the companion's setpoints fly).
        """
        c = self.conn
        t0 = time.monotonic()
        deadline = t0 + timeout_s
        c.wait_vehicle(timeout_s)
        count = len(self.download(max(1.0, deadline - time.monotonic()))) \
            if wait_finished else -1
        mark = c.text_mark()
        ack = c.command(M.MAV_CMD_MISSION_START, (float(first), 0.0), component=self.component,
                        timeout_s=min(5.0, max(0.5, deadline - time.monotonic())))
        _check(ack, f"mission start on {self.who}", MissionError)
        want = "OFFBOARD" if self.component == MAV_COMP_ID_VIO else "AUTO.MISSION"
        reached: list[int] = []

        def note(m: Any) -> bool:
            if m.get_type() == "MISSION_ITEM_REACHED" and m.get_srcComponent() == self.component:
                reached.append(int(m.seq))
            return m.get_type() == "HEARTBEAT" and m.get_srcComponent() == AUTOPILOT_COMPID \
                and _mode(m) == want

        c.wait(note, max(0.0, deadline - time.monotonic()), f"{want} in HEARTBEAT",
               MissionError)
        if not wait_finished:
            return MissionReport(f"mission started on {self.who} ({want})", count,
                                 tuple(reached), want)

        def finished(m: Any) -> bool:
            note(m)
            if reached and reached[-1] >= count - 1:
                return True
            return (m.get_type() == "HEARTBEAT" and m.get_srcComponent() == AUTOPILOT_COMPID
                    and _mode(m) != want)

        c.wait(finished, max(0.0, deadline - time.monotonic()), "the end of the mission",
               MissionError)
        if not reached or reached[-1] < count - 1:
            raise MissionError(Result.CANCELLED, f"mission ended in {_mode(c.heartbeat)} "
                               f"after reaching items {reached} of {count}",
                               c.reason_since(mark))
        return MissionReport(f"mission flown: reached {len(set(reached))} of {count} items",
                             count, tuple(reached), _mode(c.heartbeat))


# -- parameters --------------------------------------------------------------------------
INT_PARAM_TYPES = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}


def decode_param(wire: float, param_type: int) -> float:
    """The value a PARAM_VALUE carries (integers bytewise in the float, as PX4)."""
    fmt = INT_PARAM_TYPES.get(param_type)
    if fmt is None:
        return float(wire)
    raw = struct.pack("<f", wire)
    return float(struct.unpack(fmt, raw[: struct.calcsize(fmt)])[0])


def encode_param(value: float, param_type: int) -> float:
    """The float a PARAM_SET carries for ``value`` (integers bytewise)."""
    fmt = INT_PARAM_TYPES.get(param_type)
    if fmt is None:
        return float(value)
    raw = struct.pack(fmt, int(round(value))).ljust(4, b"\x00")
    return float(struct.unpack("<f", raw)[0])


@dataclass(frozen=True)
class ParamValue:
    """One parameter: name, value, MAV_PARAM_TYPE, index and the vehicle's count."""

    name: str
    value: float
    param_type: int
    index: int
    count: int

    @property
    def is_int(self) -> bool:
        """True for integer parameters."""
        return self.param_type in INT_PARAM_TYPES


class Param:
    """The parameter protocol with the autopilot."""

    def __init__(self, conn: Connection, component: int = AUTOPILOT_COMPID) -> None:
        self.conn = conn
        self.component = component

    @staticmethod
    def _value(m: Any) -> ParamValue:
        ptype = int(m.param_type)
        return ParamValue(str(m.param_id), decode_param(float(m.param_value), ptype), ptype,
                          int(m.param_index), int(m.param_count))

    def _is_value(self, m: Any, name: str | None = None) -> bool:
        return (m.get_type() == "PARAM_VALUE" and m.get_srcComponent() == self.component
                and (name is None or str(m.param_id) == name))

    def get(self, name: str, timeout_s: float = 5.0) -> ParamValue:
        """Read ``name``."""
        c = self.conn
        if not 0 < len(name) <= 16:
            raise ParamError(Result.INVALID_ARGUMENT,
                             f"parameter name {name!r}: 1 to 16 characters")
        c.wait_vehicle(timeout_s)
        mark = c.text_mark()
        deadline = time.monotonic() + timeout_s
        while True:
            c.mav.param_request_read_send(c.sysid, self.component, name.encode(), -1)
            left = deadline - time.monotonic()
            try:
                return self._value(c.wait(lambda m: self._is_value(m, name),
                                          max(0.0, min(RESEND_S, left)), name, ParamError))
            except ParamError:
                reason = c.reason_since(mark)
                if reason or time.monotonic() >= deadline:
                    raise ParamError(Result.FAILED if reason else Result.TIMEOUT,
                                     f"cannot read parameter {name}", reason) from None

    def set(self, name: str, value: float, timeout_s: float = 5.0) -> ParamValue:
        """Set ``name`` to ``value``; done when the vehicle echoes the new value."""
        if not math.isfinite(value):
            raise ParamError(Result.INVALID_ARGUMENT, f"{name}: {value} is not a number")
        deadline = time.monotonic() + timeout_s
        cur = self.get(name, timeout_s)
        if cur.is_int and value != int(value):
            raise ParamError(Result.INVALID_ARGUMENT, f"{name} is an integer parameter, "
                             f"{value:g} is not an integer")
        want = float(int(value)) if cur.is_int else struct.unpack("<f", struct.pack(
            "<f", value))[0]
        c = self.conn
        mark = c.text_mark()
        wire = encode_param(value, cur.param_type)
        while True:
            c.mav.param_set_send(c.sysid, self.component, name.encode(), wire, cur.param_type)
            left = deadline - time.monotonic()
            try:
                got = self._value(c.wait(lambda m: self._is_value(m, name),
                                         max(0.0, min(RESEND_S, left)), name, ParamError))
                break
            except ParamError:
                if time.monotonic() >= deadline:
                    raise ParamError(Result.TIMEOUT, f"no answer to setting {name}",
                                     c.reason_since(mark)) from None
        if got.value != want:
            c._linger_for_reason(mark)
            raise ParamError(Result.DENIED, f"{name} = {value:g} refused, it stays "
                             f"{got.value:g}", c.reason_since(mark))
        return got

    def list(self, timeout_s: float = 30.0) -> list[ParamValue]:
        """Every parameter, by index (missing ones re-read by index)."""
        c = self.conn
        c.wait_vehicle(timeout_s)
        deadline = time.monotonic() + timeout_s
        got: dict[int, ParamValue] = {}
        count = -1
        c.mav.param_request_list_send(c.sysid, self.component)
        quiet_until = time.monotonic() + RESEND_S
        while count < 0 or len(got) < count:
            now = time.monotonic()
            if now >= deadline:
                raise ParamError(Result.TIMEOUT, f"parameter list incomplete: {len(got)} of "
                                 f"{count if count >= 0 else '?'} after {timeout_s:g} s")
            m = c.recv(min(0.2, deadline - now))
            if m is not None and self._is_value(m):
                v = self._value(m)
                got[v.index] = v
                count = v.count
                quiet_until = time.monotonic() + RESEND_S
            elif time.monotonic() >= quiet_until:
                if count < 0:
                    c.mav.param_request_list_send(c.sysid, self.component)
                else:
                    for i in [i for i in range(count) if i not in got][:20]:
                        c.mav.param_request_read_send(c.sysid, self.component, b"", i)
                quiet_until = time.monotonic() + RESEND_S
        return [got[i] for i in sorted(got)]


# -- the companion's VSLAM ---------------------------------------------------------------
@dataclass(frozen=True)
class VslamReport:
    """What a VSLAM command did: a sentence and the status seen afterwards."""

    summary: str
    status: VslamStatus


class Vslam:
    """VSLAM init/reset on the companion (component 197) and its status."""

    def __init__(self, conn: Connection) -> None:
        self.conn = conn

    def _wait_state(self, states: set[int], after: int, deadline: float, what: str) -> None:
        c = self.conn

        def ok(m: Any) -> bool:
            return (m.get_type() == "NAMED_VALUE_FLOAT" and m.get_srcComponent()
                    == MAV_COMP_ID_VIO and str(m.name) == "VS_STATE"
                    and c.named_count > after and int(round(m.value)) in states)

        names = "/".join(VS_STATE_NAMES.get(s, str(s)) for s in sorted(states))
        try:
            c.wait(ok, max(0.0, deadline - time.monotonic()), what, VslamError)
        except VslamError:
            last = c.named_values.get("VS_STATE")
            seen = (VS_STATE_NAMES.get(int(last.value), str(last.value)) if last
                    else "no VS_STATE received")
            raise VslamError(Result.TIMEOUT, f"{what}: VS_STATE did not become {names} "
                             f"(last: {seen})") from None

    def _command(self, cmd: int, params: Sequence[float], what: str, timeout_s: float,
                 states: set[int]) -> VslamReport:
        c = self.conn
        t0 = time.monotonic()
        deadline = t0 + timeout_s
        c.wait_vehicle(timeout_s)
        ack = c.command(cmd, params, component=MAV_COMP_ID_VIO,
                        timeout_s=min(5.0, max(0.5, deadline - time.monotonic())))
        if ack.result == Result.TIMEOUT:
            raise VslamError(Result.TIMEOUT, f"{what}: no answer from the companion "
                             f"(component {MAV_COMP_ID_VIO}): is it running?", ack.reason)
        _check(ack, what, VslamError)
        after = c.named_count
        self._wait_state(states, after, deadline, what)
        st = VslamStatus.of(c.named_values)
        return VslamReport(f"{what} accepted; VSLAM {st.state.replace('_', ' ')}", st)

    def init(self, climb_m: float | None = None, timeout_s: float = 10.0) -> VslamReport:
        """Start the initialisation (climb ``climb_m`` [m], None: the companion's default);
        done when VS_STATE shows initialising or tracking."""
        if climb_m is not None and not (math.isfinite(climb_m) and climb_m > 0):
            raise VslamError(Result.INVALID_ARGUMENT, f"climb {climb_m} m: must be positive")
        return self._command(MAV_CMD_VSLAM_INIT, (climb_m if climb_m is not None
                                                  else math.nan,), "VSLAM init", timeout_s,
                             {VS_STATE_CODES["initialising"], VS_STATE_CODES["tracking"]})

    def reset(self, timeout_s: float = 10.0) -> VslamReport:
        """Drop the map and the scale; done when VS_STATE shows not initialised or
        initialising (re-initialisation starts at once when airborne)."""
        return self._command(MAV_CMD_VSLAM_RESET, (), "VSLAM reset", timeout_s,
                             {VS_STATE_CODES["not_initialised"],
                              VS_STATE_CODES["initialising"]})

    def status(self, timeout_s: float = 3.0) -> VslamStatus:
        """One full cycle of the companion's status values."""
        c = self.conn
        deadline = time.monotonic() + timeout_s
        first = c.named_count
        seen: set[str] = set()
        cycles = 0
        while seen < set(NAMED_VALUES) and cycles < 2:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            m = c.recv(min(0.2, left))
            if (m is not None and m.get_type() == "NAMED_VALUE_FLOAT"
                    and m.get_srcComponent() == MAV_COMP_ID_VIO):
                seen.add(str(m.name))
                cycles += str(m.name) == "VS_STATE"
        if c.named_count == first or "VS_STATE" not in c.named_values:
            raise VslamError(Result.TIMEOUT, f"no VSLAM status (NAMED_VALUE_FLOAT VS_STATE "
                             f"from component {MAV_COMP_ID_VIO}) within {timeout_s:g} s: is "
                             "the companion running?")
        return VslamStatus.of(c.named_values)


# -- recording ---------------------------------------------------------------------------
@dataclass(frozen=True)
class RecordSummary:
    """A finished recording: file, messages and bytes written, wall time [s], messages
    from the vehicle, and the count of each message type."""

    path: str
    messages: int
    bytes_written: int
    duration_s: float
    from_vehicle: int
    types: tuple[tuple[str, int], ...]


@dataclass
class Recorder:
    """Writes every message received on the link to a ``.tlog`` (each packet prefixed by
    its arrival time, big-endian uint64 microseconds since the epoch, as QGroundControl
    and MAVProxy write it)."""

    conn: Connection
    path: Path
    messages: int = 0
    bytes_written: int = 0
    from_vehicle: int = 0
    types: dict[str, int] = field(default_factory=dict)
    _f: IO[bytes] | None = None
    _t0: float = 0.0

    def start(self) -> None:
        """Open the file and hook into the connection."""
        try:
            self._f = open(self.path, "wb")  # noqa: SIM115 - closed in stop()
        except OSError as exc:
            raise VehicleError(Result.INVALID_ARGUMENT,
                               f"{self.path}: cannot write: {exc.strerror or exc}") from None
        self._t0 = time.monotonic()
        self.conn.on_message = self._write

    def _write(self, m: Any) -> None:
        assert self._f is not None
        buf = bytes(m.get_msgbuf())
        self._f.write(struct.pack(">Q", int(time.time() * 1e6)) + buf)
        self.messages += 1
        self.bytes_written += 8 + len(buf)
        if m.get_srcSystem() == self.conn.sysid:
            self.from_vehicle += 1
        t = m.get_type()
        self.types[t] = self.types.get(t, 0) + 1

    def pump(self, timeout_s: float) -> None:
        """Read the link for up to ``timeout_s`` [s] (one message)."""
        self.conn.recv(timeout_s)

    def stop(self) -> RecordSummary:
        """Unhook and close; what was written."""
        self.conn.on_message = None
        if self._f is not None:
            self._f.close()
            self._f = None
        return RecordSummary(str(self.path), self.messages, self.bytes_written,
                             round(time.monotonic() - self._t0, 3), self.from_vehicle,
                             tuple(sorted(self.types.items(), key=lambda kv: -kv[1])))
