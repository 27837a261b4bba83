"""Forwarding between the autopilot's links is bounded (issue 12), as PX4 bounds it.

GIVEN the in-process autopilot (tests/fuzz/harness.py) with a companion on the onboard link
WHEN a GCS floods its link with valid messages of every type, all for somewhere else
     (another system, the companion, broadcast)
THEN each one is either forwarded to the onboard link or dropped and counted (nothing
     queued for later), what is forwarded stays within FORWARD_BURST_B plus
     FORWARD_RATE_BPS per second of sim time, the autopilot still answers on the GCS link
     meanwhile, and once the flood is over a command for the companion goes through again.
"""

from __future__ import annotations

import socket

import pytest

from autopilot_shim.daemon import FORWARD_BURST_B, FORWARD_RATE_BPS
from tests.fuzz.flood import Flood
from tests.fuzz.harness import Autopilot
from wire.mav import Encoder, Parser, mavlink

M = mavlink


@pytest.fixture
def rig():
    ap = Autopilot()
    companion = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    companion.bind(("127.0.0.1", 0))
    companion.setblocking(False)
    enc = Encoder(1, 197)
    onboard = ("127.0.0.1", ap.onboard_port)
    companion.sendto(enc.pack(M.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3)), onboard)
    ap.tick(2)  # the companion is a peer of the onboard link now
    yield ap, companion
    companion.close()
    ap.close()


def _read(sock: socket.socket, parser: Parser) -> list[mavlink.MAVLink_message]:
    out = []
    while True:
        try:
            out += parser.feed_datagram(sock.recv(65536))
        except BlockingIOError:
            return out


def test_a_flood_is_forwarded_up_to_the_bound_and_the_rest_dropped_and_counted(
        rig, fuzz_record):
    ap, companion = rig
    gcs, onboard = ap.d.links[1], ap.d.links[0]
    parser = Parser()
    frames = Flood(7, targets="elsewhere").frames(4000)
    t0 = ap.t_usec
    forwarded_bytes = 0
    got = []
    answered = 0
    for i in range(0, len(frames), 100):  # 100 per 5 ms of sim time: ~80x the bound
        for f in frames[i:i + 100]:
            ap.send("gcs", f)
        ap.send("gcs", Encoder(255, 190).pack(M.MAVLink_timesync_message(0, 1000 + i)))
        ap.sent.clear()
        ap.drain()
        ap.tick(5)
        answered += sum(1 for m in ap.sent if m.get_type() == "TIMESYNC" and m.tc1 != 0
                        and m.ts1 == 1000 + i)
        for m in _read(companion, parser):
            if m.get_srcSystem() == 255:
                got.append(m)
                forwarded_bytes += len(m.get_msgbuf())
    elapsed_s = (ap.t_usec - t0) * 1e-6
    fuzz_record("autopilot forwarding: flood frames", len(frames),
                forwarded=onboard.fwd_sent, dropped=onboard.fwd_dropped)
    # every frame was either forwarded or dropped and counted, none left queued
    timesyncs = len(frames) // 100
    assert onboard.fwd_sent + onboard.fwd_dropped == gcs.received
    assert onboard.fwd_dropped > 0.5 * len(frames)
    assert len(got) == onboard.fwd_sent  # sent on at once, nothing held back
    assert forwarded_bytes <= FORWARD_BURST_B + FORWARD_RATE_BPS * elapsed_s
    # the autopilot's own answers on the GCS link are not subject to the bound
    assert answered == timesyncs


def test_the_bound_refills_with_sim_time_and_a_command_for_the_companion_passes(rig):
    ap, companion = rig
    onboard = ap.d.links[0]
    parser = Parser()
    for f in Flood(8, targets="elsewhere").frames(600):  # more than the burst at once
        ap.send("gcs", f)
        if ap.inputs % 100 == 0:
            ap.drain()
    ap.drain()
    assert onboard.fwd_dropped > 0
    dropped = onboard.fwd_dropped
    ap.tick(1000)  # a second of sim time
    _read(companion, parser)
    ap.send("gcs", Encoder(255, 190).pack(M.MAVLink_command_long_message(
        1, 197, 31010, 0, 0, 0, 0, 0, 0, 0, 0)))
    ap.tick(2)
    cmds = [m for m in _read(companion, parser) if m.get_type() == "COMMAND_LONG"]
    assert [(m.command, m.target_component) for m in cmds] == [(31010, 197)]
    assert onboard.fwd_dropped == dropped
