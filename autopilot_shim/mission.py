"""Mission protocol (MAVLink mission sub-protocol, INT variants) and mission items (no I/O).

``MissionServer`` answers upload (MISSION_COUNT -> MISSION_REQUEST_INT -> MISSION_ITEM_INT
-> MISSION_ACK), download (MISSION_REQUEST_LIST -> MISSION_COUNT, MISSION_REQUEST_INT ->
MISSION_ITEM_INT), clear and set-current, with re-requests on timeout. Each handler
returns the messages to send. A plain MISSION_REQUEST (float items) is refused, as PX4
refuses it. Items are stored as uploaded, so a download gives back the same items.

Which items are taken (``check_item_reason``), as PX4 takes them on a multicopter without
camera or gimbal hardware:

* position items in a global or local frame: NAV_WAYPOINT (param1 hold [s], param2
  acceptance radius [m], param4 yaw [deg], NaN: keep the heading), NAV_LOITER_TIME (param1
  [s]), NAV_LOITER_UNLIM, NAV_TAKEOFF, NAV_LAND and CONDITION_GATE (QGroundControl's
  survey: passed when the vehicle crosses the line through it across the way on);
  NAV_RETURN_TO_LAUNCH in any frame;
* in MAV_FRAME_MISSION: DO_CHANGE_SPEED (flown: see ``Commander.change_speed``),
  NAV_DELAY (param1 [s]: hold there), and the camera and gimbal items that MAVSDK's
  Mission plugin and QGroundControl's survey emit (``IGNORED_COMMANDS``): accepted,
  downloaded back, passed over in flight (there is no trigger or gimbal to drive).

Anything else is refused with MAV_MISSION_UNSUPPORTED (command), _UNSUPPORTED_FRAME, or
_INVALID_PARAMn naming the bad parameter, and a STATUSTEXT saying why. ``to_targets``
turns stored items into local-NED mission legs, one per item (so a leg's index is its
item's seq).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

from autopilot_shim.commander import speed_change_problem
from wire.mav import mavlink

M = mavlink
EARTH_RADIUS_M = 6_371_000.0
# Items that fly to (or through) a position given in a global or local frame.
POSITION_COMMANDS = frozenset({
    M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND,
    M.MAV_CMD_NAV_LOITER_TIME, M.MAV_CMD_NAV_LOITER_UNLIM, M.MAV_CMD_CONDITION_GATE})
# Camera and gimbal items: accepted and passed over, as PX4 does without that hardware.
IGNORED_COMMANDS = frozenset({
    M.MAV_CMD_DO_SET_CAM_TRIGG_DIST, M.MAV_CMD_DO_SET_CAM_TRIGG_INTERVAL,
    M.MAV_CMD_DO_DIGICAM_CONTROL, M.MAV_CMD_DO_TRIGGER_CONTROL, M.MAV_CMD_DO_CONTROL_VIDEO,
    M.MAV_CMD_IMAGE_START_CAPTURE, M.MAV_CMD_IMAGE_STOP_CAPTURE,
    M.MAV_CMD_VIDEO_START_CAPTURE, M.MAV_CMD_VIDEO_STOP_CAPTURE, M.MAV_CMD_SET_CAMERA_MODE,
    M.MAV_CMD_SET_CAMERA_ZOOM, M.MAV_CMD_SET_CAMERA_FOCUS, M.MAV_CMD_SET_CAMERA_SOURCE,
    M.MAV_CMD_OBLIQUE_SURVEY, M.MAV_CMD_DO_MOUNT_CONFIGURE, M.MAV_CMD_DO_MOUNT_CONTROL,
    M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, M.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE})
# Items without a position, in MAV_FRAME_MISSION (as PX4 takes them).
MISSION_FRAME_COMMANDS = IGNORED_COMMANDS | {M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_CMD_NAV_DELAY}
SUPPORTED_COMMANDS = (POSITION_COMMANDS | MISSION_FRAME_COMMANDS
                      | {M.MAV_CMD_NAV_RETURN_TO_LAUNCH})
POSITION_FRAMES = frozenset({M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                             M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_GLOBAL,
                             M.MAV_FRAME_GLOBAL_RELATIVE_ALT})
SUPPORTED_FRAMES = POSITION_FRAMES | {M.MAV_FRAME_MISSION}
RETRY_S = 0.5
MAX_RETRIES = 5
MAX_ITEMS = 500
MAX_ABS_ALT_M = 10_000.0


@dataclass(frozen=True)
class MissionItem:
    """One MISSION_ITEM_INT as stored (x, y: degE7 or local metres * 1e4, z: metres)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float

    @staticmethod
    def from_msg(m: mavlink.MAVLink_message) -> MissionItem:
        """From a MISSION_ITEM_INT."""
        return MissionItem(int(m.seq), int(m.frame), int(m.command), int(m.current),
                           int(m.autocontinue), float(m.param1), float(m.param2),
                           float(m.param3), float(m.param4), int(m.x), int(m.y), float(m.z))

    def to_msg(self, target_sys: int, target_comp: int) -> mavlink.MAVLink_message:
        """As a MISSION_ITEM_INT for a ground station."""
        return M.MAVLink_mission_item_int_message(
            target_sys, target_comp, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4, self.x,
            self.y, self.z, M.MAV_MISSION_TYPE_MISSION)


# Parameter checks per command: (param number, rule, name, unit). Rules: "ge0" a finite
# number >= 0; "nan_ge0" the same or NaN (not set); "nan_finite" finite or NaN.
PARAM_RULES: dict[int, tuple[tuple[int, str, str, str], ...]] = {
    M.MAV_CMD_NAV_WAYPOINT: ((1, "nan_ge0", "hold", " s"), (2, "nan_ge0", "acceptance", " m"),
                             (4, "nan_finite", "yaw", " deg")),
    M.MAV_CMD_NAV_LOITER_TIME: ((1, "ge0", "loiter", " s"), (4, "nan_finite", "yaw", " deg")),
    M.MAV_CMD_NAV_LOITER_UNLIM: ((4, "nan_finite", "yaw", " deg"),),
    M.MAV_CMD_NAV_TAKEOFF: ((4, "nan_finite", "yaw", " deg"),),
    M.MAV_CMD_NAV_LAND: ((4, "nan_finite", "yaw", " deg"),),
    M.MAV_CMD_DO_SET_CAM_TRIGG_DIST: ((1, "ge0", "trigger distance", " m"),),
    M.MAV_CMD_IMAGE_START_CAPTURE: ((2, "ge0", "photo interval", " s"),
                                    (3, "ge0", "photo count", "")),
}


def _cmd_name(command: int) -> str:
    entry = M.enums["MAV_CMD"].get(command)
    if entry is None or entry.name.endswith("ENUM_END"):
        return f"command {command}"
    return str(entry.name).removeprefix("MAV_CMD_")


def _param_problem(it: MissionItem) -> tuple[int, str]:
    """(number of the first bad param1..4, why) or (0, "")."""
    values = (it.param1, it.param2, it.param3, it.param4)
    if it.command == M.MAV_CMD_DO_CHANGE_SPEED:
        return speed_change_problem(it.param1, it.param2)
    if it.command == M.MAV_CMD_NAV_DELAY:
        if it.param1 == -1.0:
            return 1, "time-of-day delay unsupported"
        if not (math.isfinite(it.param1) and it.param1 >= 0.0):
            return 1, f"delay {it.param1:g} s: not >= 0"
    for n, rule, what, unit in PARAM_RULES.get(it.command, ()):
        v = values[n - 1]
        if rule == "nan_finite":
            ok = not math.isinf(v)
        else:
            ok = (math.isfinite(v) and v >= 0.0) or (rule == "nan_ge0" and math.isnan(v))
        if not ok:
            return n, f"{what} {v:g}{unit}: " + ("not finite" if rule == "nan_finite"
                                                 else "not >= 0")
    for n, v in enumerate(values, start=1):
        if math.isinf(v):  # never a usable value (NaN is "not set")
            return n, f"param{n} is infinite"
    return 0, ""


def check_item_reason(it: MissionItem) -> tuple[int, str]:
    """MAV_MISSION_RESULT for one item (MAV_MISSION_ACCEPTED when it is usable) and, when
    refused, why in a few words (at most 32 characters: the STATUSTEXT "Mission item N:
    ..." fits its 50)."""
    name = _cmd_name(it.command)
    if it.command not in SUPPORTED_COMMANDS:
        return int(M.MAV_MISSION_UNSUPPORTED), f"{name} unsupported"
    if it.command in POSITION_COMMANDS:
        frames: frozenset[int] = POSITION_FRAMES
    elif it.command in MISSION_FRAME_COMMANDS:
        frames = frozenset({M.MAV_FRAME_MISSION})
    else:  # return to launch: no position, any frame
        frames = SUPPORTED_FRAMES
    if it.frame not in frames:
        need = "MISSION" if it.command in MISSION_FRAME_COMMANDS else "GLOBAL*"
        return int(M.MAV_MISSION_UNSUPPORTED_FRAME), f"frame {it.frame} unsupported ({need})"
    n, why = _param_problem(it)
    if n:
        return int(M.MAV_MISSION_INVALID_PARAM1) + n - 1, why
    if it.command in POSITION_COMMANDS:
        if not math.isfinite(it.z) or abs(it.z) > MAX_ABS_ALT_M:
            return int(M.MAV_MISSION_INVALID_PARAM7), f"altitude {it.z:g} m: unusable"
        if it.frame != M.MAV_FRAME_LOCAL_NED:  # MISSION_ITEM_INT: degE7 in every global frame
            if not -900_000_000 <= it.x <= 900_000_000:
                return int(M.MAV_MISSION_INVALID_PARAM5_X), "latitude out of range"
            if not -1_800_000_000 <= it.y <= 1_800_000_000:
                return int(M.MAV_MISSION_INVALID_PARAM6_Y), "longitude out of range"
    elif math.isinf(it.z):
        return int(M.MAV_MISSION_INVALID_PARAM7), "param7 is infinite"
    return int(M.MAV_MISSION_ACCEPTED), ""


def check_item(it: MissionItem) -> int:
    """MAV_MISSION_RESULT for one item (MAV_MISSION_ACCEPTED when it is usable)."""
    return check_item_reason(it)[0]


@dataclass(frozen=True)
class Leg:
    """One mission leg in local NED, one per mission item.

    ``kind``: "waypoint" (also loiter items), "takeoff", "land", "rtl", "gate" (passed when
    crossed, see module doc), "delay" (hold ``hold_s`` where the vehicle is), "speed"
    (DO_CHANGE_SPEED: ``speed_type`` MAVLink SPEED_TYPE, ``speed_mps`` its param2 [m/s]) or
    "ignored" (camera and gimbal items). ``target_ned_m`` [m] (NaN: where the vehicle is;
    all NaN for items without a position), acceptance radius [m], hold [s] (inf: for
    ever), yaw [rad] (NaN: keep the heading).
    """

    seq: int
    kind: str
    target_ned_m: tuple[float, float, float]
    acceptance_m: float
    hold_s: float
    yaw_rad: float = math.nan
    speed_type: int = 1
    speed_mps: float = math.nan


def _yaw_rad(param4_deg: float) -> float:
    return math.remainder(math.radians(param4_deg), 2 * math.pi) if math.isfinite(
        param4_deg) else math.nan


def to_targets(items: list[MissionItem], home: tuple[float, float, float],
               default_acceptance_m: float) -> list[Leg]:
    """Mission items (accepted by ``check_item``) to local-NED legs, one per item; ``home``
    = (lat deg, lon deg, alt AMSL m) of the local origin (on the ground)."""
    lat0, lon0, alt0 = home
    legs: list[Leg] = []
    nan = math.nan
    none = (nan, nan, nan)
    acc0 = default_acceptance_m
    for it in items:
        c = it.command
        if c == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            legs.append(Leg(it.seq, "rtl", none, acc0, 0.0))
            continue
        if c == M.MAV_CMD_NAV_DELAY:
            hold = it.param1 if math.isfinite(it.param1) else 0.0
            legs.append(Leg(it.seq, "delay", none, acc0, max(0.0, hold)))
            continue
        if c == M.MAV_CMD_DO_CHANGE_SPEED:
            kind = int(it.param1) if math.isfinite(it.param1) else 1
            legs.append(Leg(it.seq, "speed", none, acc0, 0.0, speed_type=kind,
                            speed_mps=it.param2))
            continue
        if c not in POSITION_COMMANDS:
            legs.append(Leg(it.seq, "ignored", none, acc0, 0.0))
            continue
        if it.frame in (M.MAV_FRAME_LOCAL_NED,):
            n, e, d = it.x / 1e4, it.y / 1e4, it.z
        else:
            lat, lon = it.x / 1e7, it.y / 1e7
            n = math.radians(lat - lat0) * EARTH_RADIUS_M
            e = math.radians(lon - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
            rel = it.frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                               M.MAV_FRAME_GLOBAL_RELATIVE_ALT)
            d = -it.z if rel else -(it.z - alt0)
            if it.x == 0 and it.y == 0:
                n = e = nan  # "here" (take-off and land items often leave lat/lon at 0)
        yaw = _yaw_rad(it.param4)
        if c == M.MAV_CMD_NAV_TAKEOFF:
            legs.append(Leg(it.seq, "takeoff", (nan, nan, d), acc0, 0.0, yaw))
        elif c == M.MAV_CMD_NAV_LAND:
            legs.append(Leg(it.seq, "land", (n, e, nan), acc0, 0.0, yaw))
        elif c == M.MAV_CMD_CONDITION_GATE:
            legs.append(Leg(it.seq, "gate", (n, e, d), acc0, 0.0))
        elif c == M.MAV_CMD_NAV_WAYPOINT:
            acc = it.param2 if it.param2 > 0 else acc0  # 0 / NaN: the default
            hold = it.param1 if it.param1 > 0 else 0.0
            legs.append(Leg(it.seq, "waypoint", (n, e, d), acc, hold, yaw))
        elif c == M.MAV_CMD_NAV_LOITER_TIME:
            legs.append(Leg(it.seq, "waypoint", (n, e, d), acc0, max(0.0, it.param1), yaw))
        else:  # NAV_LOITER_UNLIM: there until told otherwise
            legs.append(Leg(it.seq, "waypoint", (n, e, d), acc0, math.inf, yaw))
    return legs


class MissionServer:
    """Server side of the mission protocol for one vehicle (mission type MISSION only)."""

    def __init__(self, sysid: int, compid: int,
                 item_check: Callable[[MissionItem], int] | None = None) -> None:
        self.sysid, self.compid = sysid, compid
        # A further MAV_MISSION_RESULT check of each uploaded item after check_item (the
        # shell's geofence); anything but MAV_MISSION_ACCEPTED ends the upload with it.
        self.item_check = item_check
        self.items: list[MissionItem] = []
        self.current = 0
        self.changed = False  # set when a new mission was stored (the commander reloads it)
        # why the last item was refused by check_item_reason ("" if not): the shell sends it
        # as a STATUSTEXT before the MISSION_ACK, as PX4 says why
        self.refusal = ""
        self._up: list[MissionItem] = []
        self._up_count = 0
        self._up_peer = (0, 0)
        self._up_deadline = math.inf
        self._retries = 0

    def _ack(self, peer: tuple[int, int], result: int) -> mavlink.MAVLink_message:
        return M.MAVLink_mission_ack_message(peer[0], peer[1], result,
                                             M.MAV_MISSION_TYPE_MISSION)

    def _request(self, seq: int) -> mavlink.MAVLink_message:
        return M.MAVLink_mission_request_int_message(self._up_peer[0], self._up_peer[1], seq,
                                                     M.MAV_MISSION_TYPE_MISSION)

    def on_count(self, count: int, mission_type: int, peer: tuple[int, int], now_s: float
                 ) -> list[mavlink.MAVLink_message]:
        """MISSION_COUNT: start an upload (count 0 clears)."""
        if mission_type != M.MAV_MISSION_TYPE_MISSION:
            return [M.MAVLink_mission_ack_message(peer[0], peer[1], M.MAV_MISSION_UNSUPPORTED,
                                                  mission_type)]
        if count > MAX_ITEMS:
            return [self._ack(peer, int(M.MAV_MISSION_NO_SPACE))]
        if count == 0:
            self.items, self.current, self.changed = [], 0, True
            return [self._ack(peer, int(M.MAV_MISSION_ACCEPTED))]
        self._up, self._up_count, self._up_peer = [], count, peer
        self._up_deadline, self._retries = now_s + RETRY_S, 0
        return [self._request(0)]

    def on_item_int(self, item: MissionItem, peer: tuple[int, int], now_s: float
                    ) -> list[mavlink.MAVLink_message]:
        """MISSION_ITEM_INT during an upload."""
        if not self._up_count or peer != self._up_peer:
            return []
        self.refusal = ""
        expected = len(self._up)
        if item.seq != expected:
            return [self._request(expected)]  # out of order: ask again for the one we need
        result, why = check_item_reason(item)
        if result == M.MAV_MISSION_ACCEPTED and self.item_check is not None:
            result = self.item_check(item)  # says why itself
        if result != M.MAV_MISSION_ACCEPTED:
            self._up_count = 0
            if why:
                self.refusal = f"Mission item {item.seq}: {why}"[:50]
            return [self._ack(peer, result)]
        self._up.append(replace(item, current=0))
        if len(self._up) == self._up_count:
            self.items, self.current, self.changed = self._up, 0, True
            self._up_count = 0
            return [self._ack(peer, int(M.MAV_MISSION_ACCEPTED))]
        self._up_deadline, self._retries = now_s + RETRY_S, 0
        return [self._request(len(self._up))]

    def update(self, now_s: float) -> list[mavlink.MAVLink_message]:
        """Re-request a missing item on timeout; give up after a few tries."""
        if not self._up_count or now_s < self._up_deadline:
            return []
        self._retries += 1
        if self._retries > MAX_RETRIES:
            self._up_count = 0
            return [self._ack(self._up_peer, int(M.MAV_MISSION_OPERATION_CANCELLED))]
        self._up_deadline = now_s + RETRY_S
        return [self._request(len(self._up))]

    def on_request_list(self, mission_type: int, peer: tuple[int, int]
                        ) -> list[mavlink.MAVLink_message]:
        """MISSION_REQUEST_LIST: start a download."""
        count = len(self.items) if mission_type == M.MAV_MISSION_TYPE_MISSION else 0
        return [M.MAVLink_mission_count_message(peer[0], peer[1], count, mission_type)]

    def on_request_int(self, seq: int, mission_type: int, peer: tuple[int, int]
                       ) -> list[mavlink.MAVLink_message]:
        """MISSION_REQUEST_INT during a download."""
        if mission_type != M.MAV_MISSION_TYPE_MISSION or not 0 <= seq < len(self.items):
            return [M.MAVLink_mission_ack_message(peer[0], peer[1],
                                                  M.MAV_MISSION_INVALID_SEQUENCE, mission_type)]
        it = self.items[seq]
        return [replace(it, current=int(seq == self.current)).to_msg(*peer)]

    def on_request_float(self, peer: tuple[int, int]) -> list[mavlink.MAVLink_message]:
        """A plain MISSION_REQUEST: refused (use MISSION_REQUEST_INT), as PX4 does."""
        return [self._ack(peer, int(M.MAV_MISSION_UNSUPPORTED))]

    def on_clear_all(self, mission_type: int, peer: tuple[int, int]
                     ) -> list[mavlink.MAVLink_message]:
        """MISSION_CLEAR_ALL."""
        if mission_type == M.MAV_MISSION_TYPE_MISSION:
            self.items, self.current, self.changed = [], 0, True
        return [M.MAVLink_mission_ack_message(peer[0], peer[1], M.MAV_MISSION_ACCEPTED,
                                              mission_type)]

    def set_current(self, seq: int) -> list[mavlink.MAVLink_message]:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT: answered with MISSION_CURRENT."""
        if 0 <= seq < len(self.items):
            self.current = seq
        return [self.mission_current()]

    def mission_current(self) -> mavlink.MAVLink_message:
        """MISSION_CURRENT (seq and total)."""
        return M.MAVLink_mission_current_message(self.current, len(self.items))
