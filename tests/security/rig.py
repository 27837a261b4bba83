"""A FakeSim-driven autopilot with a GCS and an onboard peer socket (loopback, free ports).

The fake simulator (tests.autopilot_shim.test_daemon.FakeSim) steps the real ShimDaemon in
lockstep; the autopilot handles its UDP links once per sample, so a test sends, then steps.
"""

from __future__ import annotations

import math
import socket
import threading
import time

from autopilot_shim.daemon import ShimDaemon
from autopilot_shim.flight import FlightCore
from autopilot_shim.params import ParamStore
from tests.autopilot_shim.test_daemon import FakeSim, free_udp
from wire.mav import Encoder, Parser, mavlink

M = mavlink


class Peer:
    """A UDP socket talking to one autopilot link; keeps what it read past."""

    def __init__(self, port: int, sysid: int = 255, compid: int = 190) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.addr = ("127.0.0.1", port)
        self.enc = Encoder(sysid, compid)
        self.parser = Parser()
        self.got: list[mavlink.MAVLink_message] = []
        self.raw: list[bytes] = []

    def send(self, msg: mavlink.MAVLink_message) -> bytes:
        pkt = self.enc.pack(msg)
        self.sock.sendto(pkt, self.addr)
        return pkt

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.addr)

    def drain(self) -> None:
        """Read whatever has arrived (without waiting long)."""
        while True:
            try:
                data = self.sock.recv(65536)
            except (TimeoutError, BlockingIOError):
                return
            self.raw.append(data)
            self.got.extend(self.parser.feed_datagram(data))

    def take(self, typ: str, pred=lambda m: True) -> list[mavlink.MAVLink_message]:
        """Messages of ``typ`` (matching ``pred``) received so far, removed from the list."""
        self.drain()
        hit = [m for m in self.got if m.get_type() == typ and pred(m)]
        self.got = [m for m in self.got if m not in hit]
        return hit

    def close(self) -> None:
        self.sock.close()


class Rig:
    """ShimDaemon + FakeSim + a GCS peer and an onboard (companion-like) peer."""

    def __init__(self, params: dict[str, float] | None = None,
                 signing_key: bytes | None = None) -> None:
        self.sim = FakeSim()
        self.onboard_port, self.gcs_port = free_udp(), free_udp()
        self.d = ShimDaemon(FlightCore(ParamStore(params or {})), ("127.0.0.1", self.sim.port),
                            ("127.0.0.1", self.onboard_port), ("127.0.0.1", free_udp()),
                            ("127.0.0.1", self.gcs_port), ("127.0.0.1", free_udp()),
                            signing_key=signing_key)
        self.errors: list[BaseException] = []
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        self.sim.accept()
        self.t_usec = 0
        self.gcs = Peer(self.gcs_port)
        self.companion = Peer(self.onboard_port, sysid=1, compid=197)

    def _run(self) -> None:
        try:
            self.d.connect(5)
            self.d.run()
        except BaseException as exc:  # noqa: BLE001 - reported by alive()
            self.errors.append(exc)

    def step(self, n: int = 1) -> None:
        """``n`` lockstep samples of 1 ms."""
        for _ in range(n):
            self.t_usec += 1000
            self.sim.step(self.t_usec)

    def alive(self) -> bool:
        """The daemon still runs and raised nothing."""
        return self.thread.is_alive() and not self.errors

    def wait_for(self, peer: Peer, typ: str, pred=lambda m: True, steps: int = 200
                 ) -> mavlink.MAVLink_message | None:
        """Step until ``peer`` got a ``typ`` message matching ``pred``; None if not."""
        for _ in range(steps):
            hit = peer.take(typ, pred)
            if hit:
                return hit[0]
            self.step()
            time.sleep(0.0005)
        hit = peer.take(typ, pred)
        return hit[0] if hit else None

    def vision(self, pos=(0.0, 0.0, 0.0)) -> None:
        """One VISION_POSITION_ESTIMATE from the companion, captured 2 ms ago (the daemon
        answers a sample before it ticks it, so the last sample sent may not be its "now"
        yet: a capture stamped then could be in its future, and refused)."""
        self.companion.send(M.MAVLink_vision_position_estimate_message(
            max(0, self.t_usec - 2000), *pos, 0.0, 0.0, 0.0, [0.0] * 21, 0))

    def fly(self, gcs: Peer | None = None) -> None:
        """Align, give a position, arm and take off (FakeSim does not move: the commander
        flies its take-off with the vehicle still on the ground, which is enough here)."""
        gcs = gcs or self.gcs
        for _ in range(3000):  # the attitude estimator aligns with the still IMU
            if self.d.core.att.converged and self.d.core.vision_ok:
                break
            if self.t_usec % 20_000 == 0:
                self.vision()
            self.step()
        assert self.d.core.att.converged and self.d.core.vision_ok, "no attitude/position"
        for k in range(5):
            gcs.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, k,
                                                    1, 0, 0, 0, 0, 0, 0))
            ack = self.wait_for(gcs, "COMMAND_ACK",
                                lambda m: m.command == M.MAV_CMD_COMPONENT_ARM_DISARM, 50)
            if ack is not None and ack.result == M.MAV_RESULT_ACCEPTED:
                break
            self.vision()
        assert self.d.core.commander.armed, "not armed"
        gcs.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0,
                                                math.nan, math.nan, math.nan, math.nan))
        ack = self.wait_for(gcs, "COMMAND_ACK", lambda m: m.command == M.MAV_CMD_NAV_TAKEOFF)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
        assert not self.d.core.commander.landed

    def close(self) -> None:
        try:
            self.sim.close()
        finally:
            self.thread.join(5)
            self.d.close()
            self.gcs.close()
            self.companion.close()
