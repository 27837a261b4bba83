"""`gcs land`'s wait for the disarm after touchdown follows the vehicle's COM_DISARM_LAND.

GIVEN a scripted autopilot on loopback that accepts NAV_LAND, reports "on ground", answers
     COM_DISARM_LAND (or not) and disarms by itself after a given wall time
WHEN Action.land runs with a short fixed disarm wait
THEN it waits for the disarm as long as its timeout when the vehicle disarms by itself
     (a slow simulation stretches the vehicle's seconds), does not wait when
     COM_DISARM_LAND is 0, and keeps the short wait when the vehicle does not say.
"""

import os
import socket
import threading
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from gcs_cli import vehicle  # noqa: E402

M = mavutil.mavlink


class LandedAutopilot:
    """Sends HEARTBEAT (armed until ``disarm_after_s`` after the land command) and
    EXTENDED_SYS_STATE on ground at 20 Hz; answers NAV_LAND and COM_DISARM_LAND."""

    def __init__(self, gcs_port, disarm_land_s, disarm_after_s):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.gcs = ("127.0.0.1", gcs_port)
        self.mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
        self.disarm_land_s = disarm_land_s
        self.disarm_after_s = disarm_after_s
        self.land_at = None
        self.param_reads = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def send(self, msg):
        self.sock.sendto(msg.pack(self.mav), self.gcs)

    def _run(self):
        parser = M.MAVLink(None)
        next_s = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_s:
                next_s = now + 0.05
                armed = self.land_at is None or now - self.land_at < self.disarm_after_s
                base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                    M.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
                self.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR,
                                                      M.MAV_AUTOPILOT_PX4, base, 6 << 24 | 4 << 16,
                                                      M.MAV_STATE_ACTIVE, 3))
                self.send(M.MAVLink_extended_sys_state_message(
                    0, M.MAV_LANDED_STATE_ON_GROUND if self.land_at else M.MAV_LANDED_STATE_IN_AIR))
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            for m in parser.parse_buffer(data) or []:
                t = m.get_type()
                if t == "COMMAND_LONG" and m.command == M.MAV_CMD_NAV_LAND:
                    self.land_at = self.land_at or time.monotonic()
                    self.send(M.MAVLink_command_ack_message(m.command, M.MAV_RESULT_ACCEPTED,
                                                            0, 0, 255, 190))
                elif t == "PARAM_REQUEST_READ" and m.param_id == "COM_DISARM_LAND":
                    self.param_reads += 1
                    if self.disarm_land_s is not None:
                        self.send(M.MAVLink_param_value_message(
                            b"COM_DISARM_LAND", self.disarm_land_s, M.MAV_PARAM_TYPE_REAL32,
                            1, 0))

    def close(self):
        self._stop.set()
        self._thread.join(timeout=5)
        self.sock.close()


def free_udp():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize(("disarm_land_s", "disarm_after_s", "summary", "min_s", "max_s"), [
    (2.0, 1.5, "landed and disarmed", 1.4, 5.0),  # longer than the 0.3 s fixed wait
    (0.0, 1.5, "landed (still armed)", 0.0, 1.0),  # auto-disarm off: no wait
    (None, 4.0, "landed (still armed)", 0.3, 3.5),  # not said: the fixed wait only
])
def test_land_waits_for_the_disarm_as_the_vehicle_announces(monkeypatch, disarm_land_s,
                                                            disarm_after_s, summary, min_s,
                                                            max_s):
    port = free_udp()
    ap = LandedAutopilot(port, disarm_land_s, disarm_after_s)
    orig = vehicle.Action._wait_landed_and_disarmed
    monkeypatch.setattr(vehicle.Action, "_wait_landed_and_disarmed",
                        lambda self, deadline: orig(self, deadline, disarm_wait_s=0.3))
    try:
        with vehicle.Connection(f"udpin://127.0.0.1:{port}") as c:
            t0 = time.monotonic()
            rep = vehicle.Action(c).land(timeout_s=10.0)
            took = time.monotonic() - t0
    finally:
        ap.close()
    assert rep.summary == summary and ap.param_reads >= 1
    assert min_s <= took <= max_s, took
