"""Mission protocol (MAVLink mission sub-protocol, INT variants) and mission items (no I/O).

``MissionServer`` answers upload (MISSION_COUNT -> MISSION_REQUEST_INT -> MISSION_ITEM_INT
-> MISSION_ACK), download (MISSION_REQUEST_LIST -> MISSION_COUNT, MISSION_REQUEST_INT ->
MISSION_ITEM_INT), clear and set-current, with re-requests on timeout. Each handler
returns the messages to send. A plain MISSION_REQUEST (float items) is refused, as PX4
refuses it. ``to_targets`` turns stored items into local-NED mission legs.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

from autopilot_shim.mav import mavlink

M = mavlink
EARTH_RADIUS_M = 6_371_000.0
SUPPORTED_COMMANDS = {M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND,
                      M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_NAV_LOITER_TIME}
SUPPORTED_FRAMES = {M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                    M.MAV_FRAME_MISSION}
RETRY_S = 0.5
MAX_RETRIES = 5
MAX_ITEMS = 500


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


def check_item(it: MissionItem) -> int:
    """MAV_MISSION_RESULT for one item (MAV_MISSION_ACCEPTED when it is usable)."""
    if it.command not in SUPPORTED_COMMANDS:
        return int(M.MAV_MISSION_UNSUPPORTED)
    if it.frame not in SUPPORTED_FRAMES:
        return int(M.MAV_MISSION_UNSUPPORTED_FRAME)
    if not all(math.isfinite(v) or math.isnan(v) for v in (it.param1, it.param2, it.param4)):
        return int(M.MAV_MISSION_INVALID)
    if not math.isfinite(it.z) or abs(it.z) > 10_000:
        return int(M.MAV_MISSION_INVALID_PARAM7)
    globe = it.frame in (M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
    if globe and it.command != M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        if not -900_000_000 <= it.x <= 900_000_000:
            return int(M.MAV_MISSION_INVALID_PARAM5_X)
        if not -1_800_000_000 <= it.y <= 1_800_000_000:
            return int(M.MAV_MISSION_INVALID_PARAM6_Y)
    return int(M.MAV_MISSION_ACCEPTED)


@dataclass(frozen=True)
class Leg:
    """One mission leg in local NED: target [m] (NaN: where the vehicle is), acceptance
    radius [m], hold [s] and what to do there."""

    seq: int
    kind: str  # "waypoint" | "takeoff" | "land" | "rtl"
    target_ned_m: tuple[float, float, float]
    acceptance_m: float
    hold_s: float


def to_targets(items: list[MissionItem], home: tuple[float, float, float],
               default_acceptance_m: float) -> list[Leg]:
    """Mission items to local-NED legs; ``home`` = (lat deg, lon deg, alt AMSL m) of the
    local origin (on the ground)."""
    lat0, lon0, alt0 = home
    legs: list[Leg] = []
    nan = math.nan
    for it in items:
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
        acc = it.param2 if it.param2 > 0 else default_acceptance_m
        if it.command == M.MAV_CMD_NAV_TAKEOFF:
            legs.append(Leg(it.seq, "takeoff", (nan, nan, d), acc, 0.0))
        elif it.command == M.MAV_CMD_NAV_LAND:
            legs.append(Leg(it.seq, "land", (n, e, nan), acc, 0.0))
        elif it.command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            legs.append(Leg(it.seq, "rtl", (nan, nan, nan), acc, 0.0))
        else:
            hold = it.param1 if math.isfinite(it.param1) else 0.0
            legs.append(Leg(it.seq, "waypoint", (n, e, d), acc, max(0.0, hold)))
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
        expected = len(self._up)
        if item.seq != expected:
            return [self._request(expected)]  # out of order: ask again for the one we need
        result = check_item(item)
        if result == M.MAV_MISSION_ACCEPTED and self.item_check is not None:
            result = self.item_check(item)
        if result != M.MAV_MISSION_ACCEPTED:
            self._up_count = 0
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
