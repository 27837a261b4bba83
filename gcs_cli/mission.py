"""Missions, MAVSDK's Mission plugin: the MAVLink mission protocol (INT messages).

:class:`Mission` uploads (MISSION_COUNT, then each MISSION_ITEM_INT the peer asks for,
until its MISSION_ACK), downloads (MISSION_REQUEST_LIST, MISSION_REQUEST_INT per item, our
MISSION_ACK), clears (MISSION_CLEAR_ALL) and starts (MAV_CMD_MISSION_START, then AUTO.MISSION
in HEARTBEAT, optionally until the last item is reached) a mission on the autopilot, or on
the companion (component 197: its local NED waypoints, through the autopilot's forwarding;
:attr:`gcs_cli.vslam.Vslam.waypoints`). Silence is answered by re-sending every second, at
most MISSION_RETRIES times. Items are :class:`gcs_cli.plan.Item`; a refusal (MISSION_ACK
with an error, a refused command) or a timeout raises :class:`MissionError`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from gcs_cli import plan
from gcs_cli.connection import (
    AUTOPILOT_COMPID,
    MAV_COMP_ID_VIO,
    RESEND_S,
    Connection,
    M,
    Result,
    VehicleError,
    check_ack,
    mode_of,
)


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


class MissionError(VehicleError):
    """The mission protocol."""


class Mission:
    """The mission protocol (INT messages) with the autopilot, or with the companion
    (``component`` 197, its local NED waypoints) through the autopilot's forwarding:
    upload, download, clear and start; each returns a :class:`MissionReport` (download:
    the items) or raises :class:`MissionError`."""

    def __init__(self, conn: Connection, component: int = AUTOPILOT_COMPID) -> None:
        self.conn = conn
        self.component = component
        self.who = "the companion" if component == MAV_COMP_ID_VIO else "the autopilot"
        self._mark = 0  # the status-text mark of the operation under way

    def _from_peer(self, m: Any, types: tuple[str, ...]) -> bool:
        return (m.get_type() in types and m.get_srcComponent() == self.component
                and self.conn.for_us(m) and int(getattr(m, "mission_type", 0)) == 0)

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
        check_ack(ack, f"mission start on {self.who}", MissionError)
        want = "OFFBOARD" if self.component == MAV_COMP_ID_VIO else "AUTO.MISSION"
        reached: list[int] = []

        def note(m: Any) -> bool:
            if m.get_type() == "MISSION_ITEM_REACHED" and m.get_srcComponent() == self.component:
                reached.append(int(m.seq))
            return m.get_type() == "HEARTBEAT" and m.get_srcComponent() == AUTOPILOT_COMPID \
                and mode_of(m) == want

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
                    and mode_of(m) != want)

        c.wait(finished, max(0.0, deadline - time.monotonic()), "the end of the mission",
               MissionError)
        if not reached or reached[-1] < count - 1:
            raise MissionError(Result.CANCELLED, f"mission ended in {mode_of(c.heartbeat)} "
                               f"after reaching items {reached} of {count}",
                               c.reason_since(mark))
        return MissionReport(f"mission flown: reached {len(set(reached))} of {count} items",
                             count, tuple(reached), mode_of(c.heartbeat))
