"""The lockstep does not hang on one lost UDP datagram (issue 12).

GIVEN the sim's sync clients and the mocap's per-sample confirmation
WHEN a client's answer is late (--speed 1) or never comes (--speed 0), or the autopilot's
     TIMESYNC answer to the mocap is lost
THEN at --speed 1 the sim reports the late client (a warning with a counter) and goes on,
     takes the answer when it comes and wakes the client again at its next period; at
     --speed 0 it waits and fails after its timeout as before (a run stays repeatable); the
     mocap sends its request again until answered, with the estimate in the first
     datagram, and parses only datagrams that can hold a TIMESYNC; the link proxy (a sync
     client too) retries its own round trip and passes exactly one answer on to the source.
"""

from __future__ import annotations

import json
import logging
import select
import socket
import threading

import pytest

from sim.airframe import load_airframe
from sim.daemon import SimDaemon, SimError, SyncTimeout
from sim.scenario import scenario_from_dict
from sim.simulation import Simulation
from sitl import link_proxy, mocap
from wire.mav import Encoder, Parser, mavlink

M = mavlink


@pytest.fixture
def sim():
    sc = scenario_from_dict({"name": "t", "takeoff_alt_m": 1.4, "hover_s": 1.0})
    s = Simulation(load_airframe(sc.airframe), sc, 0)
    yield s
    s.close()


def _client(d: SimDaemon, hello: dict) -> socket.socket:
    a, b = socket.socketpair()
    b.sendall((json.dumps(hello) + "\n").encode())
    d._add_client(a)
    return b


def _lines(sock: socket.socket) -> list[dict]:
    sock.settimeout(5)
    buf = b""
    while not buf.endswith(b"\n"):
        buf += sock.recv(65536)
    return [json.loads(x) for x in buf.splitlines()]


def test_a_late_client_is_reported_and_the_clock_goes_on_at_speed_1(sim, caplog):
    d = SimDaemon(sim, speed=1.0, sync_late_s=0.05)
    try:
        peer = _client(d, {"hello": "mocap", "period_us": 100_000, "truth": False})
        caplog.set_level(logging.INFO, logger="sim")
        d._service_sync(0)  # woken at 0, does not answer: late, the sim goes on
        assert _lines(peer) == [{"t_us": 0}]
        c = d.clients[0]
        assert (c.late, d.late_total, c.owed_wake) == (1, 1, 0)
        assert "sync client 'mocap' late" in caplog.text and "late 1 times" in caplog.text
        d._service_sync(100_000)  # its next wake-up is due, but it still owes an answer
        d._service_sync(250_000)
        peer.setblocking(False)
        with pytest.raises(BlockingIOError):
            peer.recv(100)  # not woken again meanwhile
        peer.sendall(b'{"done": true}\n')  # the late answer ...
        peer.settimeout(5)
        d._service_sync(250_000)  # ... is taken, and it is woken at its next period
        assert c.owed_wake == -1 and "answered its wake-up at t=0.000 s" in caplog.text
        assert c.wake_us == [300_000]
        d._service_sync(300_000)
        assert _lines(peer) == [{"t_us": 300_000}]
        assert c.late == 2  # (not answered again: late again, counted)
        assert d.late_summary() == "mocap 2"
    finally:
        d.close()


def test_a_late_clients_stop_is_taken_when_it_comes(sim):
    d = SimDaemon(sim, speed=1.0, sync_late_s=0.05)
    try:
        peer = _client(d, {"hello": "scenario", "wake_us": [1000]})
        d._service_sync(1000)
        assert d.clients[0].owed_wake == 1000 and not d._stop
        peer.sendall(b'{"done": true, "stop": true, "reason": "landed"}\n')
        d._service_sync(2000)
        assert d._stop and d.stop_reason == "stopped by scenario: landed"
    finally:
        d.close()


def test_at_speed_0_the_sim_waits_for_every_answer_and_fails_after_its_timeout(sim):
    d = SimDaemon(sim, speed=0.0, sync_late_s=0.05, answer_timeout_s=0.2)
    try:
        assert d.sync_late_s is None  # lockstep: never "late", the sim waits
        peer = _client(d, {"hello": "mocap", "period_us": 100_000})
        with pytest.raises(SyncTimeout, match="'mocap' did not answer within 0.20 s"):
            d._service_sync(0)
        assert d.late_total == 0 and _lines(peer) == [{"t_us": 0}]
    finally:
        d.close()


def test_a_disconnected_client_still_fails_the_run_at_speed_1(sim):
    d = SimDaemon(sim, speed=1.0, sync_late_s=0.05)
    try:
        peer = _client(d, {"hello": "mocap", "period_us": 100_000})
        d._service_sync(0)
        peer.close()
        with pytest.raises(SimError, match="disconnected"):
            d._service_sync(1000)
    finally:
        d.close()


class LossyAutopilot:
    """A UDP stand-in for the autopilot's onboard link: answers TIMESYNC requests, except
    the first ``lose`` of them (their answers are "lost"); keeps every datagram."""

    def __init__(self, lose: int, telemetry: bool = True) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.addr = self.sock.getsockname()
        self.lose = lose
        self.telemetry = telemetry
        self.datagrams: list[list[str]] = []
        self.enc = Encoder(1, 1)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        parser = Parser()
        while not self._stop.is_set():
            try:
                data, peer = self.sock.recvfrom(65536)
            except (TimeoutError, OSError):
                continue
            msgs = parser.feed_datagram(data)
            self.datagrams.append([m.get_type() for m in msgs])
            for m in msgs:
                if m.get_type() == "TIMESYNC" and m.tc1 == 0:
                    if self.lose > 0:
                        self.lose -= 1
                        continue
                    if self.telemetry:  # telemetry first (not a confirmation)
                        self.sock.sendto(self.enc.pack(M.MAVLink_heartbeat_message(
                            2, 12, 0, 0, 4, 3)), peer)
                    self.sock.sendto(self.enc.pack(M.MAVLink_timesync_message(
                        123_000, m.ts1)), peer)

    def close(self) -> None:
        self._stop.set()
        self.thread.join(10)
        self.sock.close()


def test_a_lost_confirmation_is_retried_and_the_estimate_goes_with_the_request():
    ap = LossyAutopilot(lose=2)
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        src = mocap.MocapSource(0.01, seed=0)
        truth = {"time_usec": 1000, "pos_ned_m": [0.0, 0.0, -1.0], "q_wxyz": [1, 0, 0, 0]}
        assert mocap.confirm(udp, ap.addr, Parser(), src, first=src.message(truth),
                             timeout_s=20.0, retry_s=0.01)
        assert src.retries >= 2  # two answers lost: asked again until answered
        assert ap.datagrams[0] == ["VISION_POSITION_ESTIMATE", "TIMESYNC"]
        assert all(d == ["TIMESYNC"] for d in ap.datagrams[1:])
        assert src.ignored >= 1  # the heartbeat before the answer: not a confirmation
    finally:
        udp.close()
        ap.close()


def test_only_datagrams_that_can_hold_a_timesync_are_parsed():
    enc = Encoder(1, 1)
    parser = Parser()
    telemetry = b"".join(enc.pack(M.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3))
                         for _ in range(5))
    assert not mocap._answers(parser, telemetry + b"\xfd garbage", 7)
    assert parser.bad_packets == 0  # not even looked at
    answer = enc.pack(M.MAVLink_timesync_message(5, 7))
    assert mocap._answers(parser, telemetry + answer, 7)
    assert not mocap._answers(parser, answer, 8)  # another request's answer
    assert not mocap._answers(parser, enc.pack(M.MAVLink_timesync_message(0, 7)), 7)


def test_the_link_proxy_retries_its_round_trip_and_passes_one_answer_on():
    ap = LossyAutopilot(lose=1, telemetry=False)
    proxy = link_proxy.LinkProxy(("127.0.0.1", 0), ap.addr, 0.0, 0, seed=0)
    try:
        assert proxy._confirm(timeout_s=20.0)
        assert proxy.confirm_retries >= 1
        # a late answer to a request already answered (a retry's) is not the source's
        late = Encoder(1, 1).pack(M.MAVLink_timesync_message(5, proxy._seq))
        ap.sock.sendto(late, proxy.ap.getsockname())
        while proxy.retry_answers == 0:
            assert select.select([proxy.ap], [], [], 10)[0], "the late answer did not come"
            proxy._read_autopilot()
        answers = [m for d in proxy._new_down for m in Parser().feed_datagram(d)]
        assert [(m.get_type(), m.ts1) for m in answers] == [("TIMESYNC", proxy._seq)]
    finally:
        proxy.src.close()
        proxy.ap.close()
        ap.close()
