"""An in-process autopilot for fuzzing: the real ShimDaemon and its UDP sockets, ticked by
hand (no simulator process, no threads), so every input is handled before the next.

``send(link, data)`` puts a datagram on the onboard or GCS socket (loopback UDP delivers at
once); ``tick()`` runs one 1 kHz sample (the daemon reads its links there); ``check()``
asserts the invariants no input may break.
"""

from __future__ import annotations

import math
import socket

from autopilot_shim.daemon import ShimDaemon
from autopilot_shim.flight import FlightCore
from autopilot_shim.mission import check_item
from autopilot_shim.params import PARAMS, ParamStore
from wire.mav import mavlink

M = mavlink


def free_udp() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Autopilot:
    """ShimDaemon with a socketpair as its simulator link and two sender sockets."""

    def __init__(self, params: dict[str, float] | None = None,
                 signing_key: bytes | None = None) -> None:
        self.onboard_port, self.gcs_port = free_udp(), free_udp()
        self.d = ShimDaemon(FlightCore(ParamStore(params or {})), ("127.0.0.1", 9),
                            ("127.0.0.1", self.onboard_port), ("127.0.0.1", free_udp()),
                            ("127.0.0.1", self.gcs_port), ("127.0.0.1", free_udp()),
                            signing_key=signing_key)
        self.hil, self._sim_end = socket.socketpair()
        self.hil.setblocking(False)
        self._sim_end.setblocking(False)
        self.d.hil = self.hil
        self.senders = {}
        for name, port in (("onboard", self.onboard_port), ("gcs", self.gcs_port)):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            self.senders[name] = (s, ("127.0.0.1", port))
        self.t_usec = 0
        self.inputs = 0
        self.sent: list[mavlink.MAVLink_message] = []  # what the daemon sent, any link
        send = self.d.send

        def recording_send(msg: mavlink.MAVLink_message, link=None) -> None:
            if len(self.sent) < 100_000:
                self.sent.append(msg)
            send(msg, link)

        self.d.send = recording_send  # type: ignore[method-assign]

    def send(self, link: str, data: bytes) -> None:
        """One datagram to the ``"onboard"`` or ``"gcs"`` link."""
        sock, addr = self.senders[link]
        sock.sendto(data, addr)
        self.inputs += 1

    def tick(self, n: int = 1) -> None:
        """``n`` samples of level, still IMU data (1 ms apart)."""
        for _ in range(n):
            self.t_usec += 1000
            self.d._on_sensor(M.MAVLink_hil_sensor_message(
                self.t_usec, 0.0, 0.0, -9.80665, 0.0, 0.0, 0.0, 0.21, 0.0, 0.43, 955.0, 0.0,
                488.0, 12.0, 0x1FFF, 0))
            try:
                while self._sim_end.recv(65536):
                    pass
            except BlockingIOError:
                pass

    def drain(self, max_ticks: int = 2000) -> int:
        """Tick until the daemon has read everything queued on its links (it reads a
        bounded amount per tick); returns the ticks it took."""
        for k in range(max_ticks):
            if not self.d._epoll.poll(0):
                return k
            self.tick()
        raise AssertionError(f"links still not drained after {max_ticks} ticks")

    def check(self) -> None:
        """What no input may break: parameters in range, setpoints and commands finite (or
        NaN: not set), every stored mission item valid, motor outputs in [0, 1], and the
        outputs still packable (telemetry is built from the estimate)."""
        core = self.d.core
        assert self.d.handler_errors == 0, "a handler raised (see the log)"
        for name, p in PARAMS.items():
            v = core.params[name]
            assert math.isfinite(v) and p.lo <= v <= p.hi, (name, v)
        cmd = core.commander
        for v in cmd.pos_cmd_ned_m:
            assert math.isnan(v) or abs(v) <= 10_100.0, cmd.pos_cmd_ned_m
        sp = cmd.offboard_sp
        if sp is not None:
            for v in sp.pos_ned_m + sp.vel_ned_mps + sp.acc_ned_mps2:
                assert math.isnan(v) or abs(v) <= 10_000.0, sp
        assert all(check_item(it) == M.MAV_MISSION_ACCEPTED for it in self.d.missions.items)
        assert all(0.0 <= u <= 1.0 for u in core.motors), core.motors
        pos, vel = core.estimate()
        for v in pos + vel:
            assert math.isnan(v) or abs(v) < 1e7, (pos, vel)
        for mid in (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                    M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_ALTITUDE):
            msg = self.d.build(mid)
            if msg is not None:
                self.d.enc.pack(msg)

    def close(self) -> None:
        for s, _ in self.senders.values():
            s.close()
        self._sim_end.close()
        self.d.close()
