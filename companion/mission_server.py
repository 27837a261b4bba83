"""The companion's side of the MAVLink mission protocol (component 197, no I/O).

Ground stations upload, download and clear the companion's waypoints with the INT mission
protocol addressed to ``target_component`` 197 (:mod:`wire.vio`), reaching it
through the autopilot's forwarding:

- upload: MISSION_COUNT -> MISSION_REQUEST_INT (seq 0..n-1) -> MISSION_ITEM_INT ... ->
  MISSION_ACK; a missing item is asked for again every :data:`RETRY_S` [s] and the upload
  is cancelled (MISSION_ACK OPERATION_CANCELLED) after :data:`MAX_RETRIES` silent tries;
  MISSION_COUNT 0 clears;
- download: MISSION_REQUEST_LIST -> MISSION_COUNT, MISSION_REQUEST_INT (or the older
  MISSION_REQUEST) -> MISSION_ITEM_INT;
- MISSION_CLEAR_ALL -> MISSION_ACK.

Items are MAV_CMD_NAV_WAYPOINT in MAV_FRAME_LOCAL_NED: ``x``, ``y`` north and east [m * 1e4],
``z`` down [m], ``param1`` the hold time [s] (NaN: 0), ``param4`` the yaw [deg] (NaN: keep).
Anything else is refused with the MAV_MISSION_RESULT that says why (UNSUPPORTED for other
commands, UNSUPPORTED_FRAME for other frames, INVALID_PARAM* for bad values, UNSUPPORTED for
mission types other than MISSION).

The server owns no waypoint list: it reads the navigator's list (``waypoints``) for a
download and hands a completed upload to ``store`` (which returns "" or the reason it
refuses), so a Zenoh upload and a MAVLink upload are the same mission. :meth:`handle`
takes one received message and the time [s, any monotonic clock] and returns the messages
to send; :meth:`update` returns the re-requests due by then.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from pymavlink.dialects.v20 import common as mavlink

from companion.navigator import Waypoint

M = mavlink
RETRY_S = 0.5
MAX_RETRIES = 5
MAX_ITEMS = 500
LOCAL_XY_SCALE = 1e4  # MISSION_ITEM_INT x, y in a local frame: metres * 1e4

Peer = tuple[int, int]


def waypoint_of_item(frame: int, command: int, param1: float, param4: float, x_m: float,
                     y_m: float, z_m: float) -> tuple[Waypoint | None, int]:
    """The waypoint of one mission item (x, y, z [m, local NED], param1 hold [s], param4
    yaw [deg]) and MAV_MISSION_ACCEPTED, or None and the MAV_MISSION_RESULT refusing it."""
    if command != M.MAV_CMD_NAV_WAYPOINT:
        return None, int(M.MAV_MISSION_UNSUPPORTED)
    if frame != M.MAV_FRAME_LOCAL_NED:
        return None, int(M.MAV_MISSION_UNSUPPORTED_FRAME)
    hold_s = 0.0 if math.isnan(param1) else param1
    if not (math.isfinite(hold_s) and 0.0 <= hold_s <= 3600.0):
        return None, int(M.MAV_MISSION_INVALID_PARAM1)
    if math.isinf(param4):
        return None, int(M.MAV_MISSION_INVALID_PARAM4)
    for v, bad in ((x_m, M.MAV_MISSION_INVALID_PARAM5_X), (y_m, M.MAV_MISSION_INVALID_PARAM6_Y),
                   (z_m, M.MAV_MISSION_INVALID_PARAM7)):
        if not (math.isfinite(v) and abs(v) <= 10_000.0):
            return None, int(bad)
    yaw_rad = math.nan if math.isnan(param4) else math.radians(param4)
    return Waypoint((x_m, y_m, z_m), hold_s, yaw_rad), int(M.MAV_MISSION_ACCEPTED)


def item_msg(seq: int, wp: Waypoint, peer: Peer) -> mavlink.MAVLink_message:
    """MISSION_ITEM_INT of waypoint ``seq`` for the ground station ``peer``."""
    n, e, d = wp.pos_ned_m
    yaw_deg = math.nan if math.isnan(wp.yaw_rad) else math.degrees(wp.yaw_rad)
    return M.MAVLink_mission_item_int_message(
        peer[0], peer[1], seq, M.MAV_FRAME_LOCAL_NED, M.MAV_CMD_NAV_WAYPOINT, int(seq == 0), 1,
        wp.hold_s, 0.0, 0.0, yaw_deg, int(round(n * LOCAL_XY_SCALE)),
        int(round(e * LOCAL_XY_SCALE)), d, M.MAV_MISSION_TYPE_MISSION)


class MissionServer:
    """See the module docstring. ``sysid``: the vehicle; ``compid``: this component (197)."""

    def __init__(self, sysid: int, compid: int, waypoints: Callable[[], Sequence[Waypoint]],
                 store: Callable[[list[Waypoint]], str]) -> None:
        self.sysid, self.compid = sysid, compid
        self._waypoints = waypoints
        self._store = store
        self.uploads = 0  # completed uploads
        self.refused = 0  # uploads ended by a refusal or a timeout
        self._up: list[Waypoint] = []
        self._up_count = 0
        self._up_peer: Peer = (0, 0)
        self._up_deadline_s = math.inf
        self._retries = 0
        self._last_ack: tuple[Peer, int, int] | None = None  # (peer, last seq, result)

    @property
    def uploading(self) -> bool:
        """True while an upload waits for items."""
        return self._up_count > 0

    def for_me(self, m: mavlink.MAVLink_message) -> bool:
        """True for a mission message addressed to this component."""
        return (getattr(m, "target_system", None) == self.sysid
                and getattr(m, "target_component", None) == self.compid)

    def handle(self, m: mavlink.MAVLink_message, now_s: float) -> list[mavlink.MAVLink_message]:
        """One received message; the answers (nothing for messages not for this server)."""
        t = m.get_type()
        if t not in _HANDLED or not self.for_me(m):
            return []
        peer = (m.get_srcSystem(), m.get_srcComponent())
        mtype = int(getattr(m, "mission_type", M.MAV_MISSION_TYPE_MISSION))
        if mtype != M.MAV_MISSION_TYPE_MISSION and t != "MISSION_ACK":
            if t == "MISSION_REQUEST_LIST":
                return [M.MAVLink_mission_count_message(peer[0], peer[1], 0, mtype)]
            return [_ack(peer, int(M.MAV_MISSION_UNSUPPORTED), mtype)]
        if t == "MISSION_COUNT":
            return self._on_count(int(m.count), peer, now_s)
        if t == "MISSION_ITEM_INT":
            return self._on_item(m, m.x / LOCAL_XY_SCALE, m.y / LOCAL_XY_SCALE, peer, now_s)
        if t == "MISSION_ITEM":  # the float variant: local x, y in metres
            return self._on_item(m, float(m.x), float(m.y), peer, now_s)
        if t == "MISSION_REQUEST_LIST":
            return [M.MAVLink_mission_count_message(peer[0], peer[1], len(self._waypoints()),
                                                    M.MAV_MISSION_TYPE_MISSION)]
        if t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            wps = self._waypoints()
            seq = int(m.seq)
            if not 0 <= seq < len(wps):
                return [_ack(peer, int(M.MAV_MISSION_INVALID_SEQUENCE))]
            return [item_msg(seq, wps[seq], peer)]
        if t == "MISSION_CLEAR_ALL":
            return [_ack(peer, self._commit([]))]
        return []  # MISSION_ACK: the end of a download, nothing to answer

    def update(self, now_s: float) -> list[mavlink.MAVLink_message]:
        """Re-request a missing item when one is due; cancel after :data:`MAX_RETRIES`."""
        if not self._up_count or now_s < self._up_deadline_s:
            return []
        self._retries += 1
        if self._retries > MAX_RETRIES:
            self._up_count = 0
            self.refused += 1
            return [_ack(self._up_peer, int(M.MAV_MISSION_OPERATION_CANCELLED))]
        self._up_deadline_s = now_s + RETRY_S
        return [self._request(len(self._up))]

    # ------------------------------------------------------------------ upload
    def _request(self, seq: int) -> mavlink.MAVLink_message:
        return M.MAVLink_mission_request_int_message(self._up_peer[0], self._up_peer[1], seq,
                                                     M.MAV_MISSION_TYPE_MISSION)

    def _commit(self, wps: list[Waypoint]) -> int:
        why = self._store(wps)
        if why:
            self.refused += 1
            return int(M.MAV_MISSION_DENIED)
        self.uploads += 1
        return int(M.MAV_MISSION_ACCEPTED)

    def _on_count(self, count: int, peer: Peer, now_s: float) -> list[mavlink.MAVLink_message]:
        if self._up_count and peer != self._up_peer:
            return [_ack(peer, int(M.MAV_MISSION_DENIED))]  # busy with another station
        if count > MAX_ITEMS:
            return [_ack(peer, int(M.MAV_MISSION_NO_SPACE))]
        if count <= 0:
            self._up_count = 0
            return [_ack(peer, self._commit([]))]
        self._up, self._up_count, self._up_peer = [], count, peer
        self._up_deadline_s, self._retries = now_s + RETRY_S, 0
        self._last_ack = None
        return [self._request(0)]

    def _on_item(self, m: mavlink.MAVLink_message, x_m: float, y_m: float, peer: Peer,
                 now_s: float) -> list[mavlink.MAVLink_message]:
        if not self._up_count or peer != self._up_peer:
            last = self._last_ack
            if last is not None and last[0] == peer and last[1] == int(m.seq):
                return [_ack(peer, last[2])]  # our ACK was lost: the last item came again
            return []
        expected = len(self._up)
        if int(m.seq) != expected:
            return [self._request(expected)]  # a repeat or out of order: ask for ours
        wp, result = waypoint_of_item(int(m.frame), int(m.command), float(m.param1),
                                      float(m.param4), x_m, y_m, float(m.z))
        if wp is None:
            self._up_count = 0
            self.refused += 1
            return [_ack(peer, result)]
        self._up.append(wp)
        if len(self._up) < self._up_count:
            self._up_deadline_s, self._retries = now_s + RETRY_S, 0
            return [self._request(len(self._up))]
        self._up_count = 0
        result = self._commit(self._up)
        self._last_ack = (peer, expected, result)
        return [_ack(peer, result)]


_HANDLED = frozenset({"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM",
                      "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_REQUEST",
                      "MISSION_CLEAR_ALL", "MISSION_ACK"})


def _ack(peer: Peer, result: int, mission_type: int = M.MAV_MISSION_TYPE_MISSION
         ) -> mavlink.MAVLink_message:
    return M.MAVLink_mission_ack_message(peer[0], peer[1], result, mission_type)


def reached_msg(seq: int) -> mavlink.MAVLink_message:
    """MISSION_ITEM_REACHED of waypoint ``seq`` (the ground station's progress)."""
    return M.MAVLink_mission_item_reached_message(seq)
