"""``python -m sim.mocap``: a motion-capture-style position source for the autopilot.

Stands in for the camera pipeline until it exists: it samples the sim's ground truth at
``--rate-hz`` (default 10 Hz), adds seeded white noise (default 1 cm) and hands the
sample to the autopilot as VISION_POSITION_ESTIMATE ``--latency`` seconds after capture
(default 50 ms, the paper's vision budget), stamped with the capture time so that the
autopilot can compensate the delay. It is a sim sync client: the sim wakes it at the
exact sim time each sample is due, which keeps a run repeatable.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import sys
import time
from typing import Any

import numpy as np

from sim.mav import Encoder, Parser, mavlink

MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY = 197


def quat_to_euler(q: list[float]) -> tuple[float, float, float]:
    """Body-to-NED quaternion [w, x, y, z] to ZYX roll, pitch, yaw [rad]."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


class MocapSource:
    """Turns truth samples into VISION_POSITION_ESTIMATE messages (pure, seeded)."""

    def __init__(self, noise_m: float, seed: int, sysid: int = 1) -> None:
        self.noise_m = noise_m
        self.rng = np.random.default_rng(seed)
        self.enc = Encoder(sysid, MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY)
        self.sent = 0
        self.sync_seq = 0

    def message(self, truth: dict[str, Any]) -> bytes:
        """Packed VISION_POSITION_ESTIMATE for one truth sample."""
        n = self.rng.standard_normal(4)
        p = truth["pos_ned_m"]
        roll, pitch, yaw = quat_to_euler(truth["q_wxyz"])
        var = self.noise_m**2
        cov = [float("nan")] * 21
        cov[0] = cov[6] = cov[11] = var  # upper triangle, row-major: xx, yy, zz
        cov[15] = cov[18] = cov[20] = (0.01) ** 2
        self.sent += 1
        return self.enc.pack(mavlink.MAVLink_vision_position_estimate_message(
            int(truth["time_usec"]),
            p[0] + self.noise_m * n[0], p[1] + self.noise_m * n[1], p[2] + self.noise_m * n[2],
            roll, pitch, yaw + 0.002 * n[3], cov, 0,
        ))


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m sim.mocap``."""
    p = argparse.ArgumentParser(prog="python -m sim.mocap", description=__doc__.split("\n")[0])
    p.add_argument("--rate-hz", type=float, default=10.0)
    p.add_argument("--noise-m", type=float, default=0.01)
    p.add_argument("--latency", type=float, default=0.05, help="capture to delivery [s]")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--sync", default="127.0.0.1:4561", help="sim sync address host:port")
    p.add_argument("--autopilot", default="127.0.0.1:14580",
                   help="autopilot onboard-link address host:port")
    args = p.parse_args(argv)
    if not (0 < args.rate_hz <= 1000) or args.noise_m < 0 or args.latency < 0:
        print("mocap: error: --rate-hz must be in (0, 1000], --noise-m and --latency >= 0",
              file=sys.stderr)
        return 2
    src = MocapSource(args.noise_m, args.seed)
    ap_host, ap_port = args.autopilot.rsplit(":", 1)
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    target = (ap_host, int(ap_port))
    host, port = args.sync.rsplit(":", 1)
    try:
        sync = socket.create_connection((host, int(port)), timeout=30)
    except OSError as exc:
        print(f"mocap: error: cannot reach the sim at {args.sync}: {exc}", file=sys.stderr)
        return 1
    sync.settimeout(None)
    sync.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    hello = {"hello": "mocap", "period_us": int(round(1e6 / args.rate_hz)),
             "delay_us": int(round(args.latency * 1e6)), "phase_us": 0, "truth": True,
             "vision_source": True, "pid": os.getpid()}
    sync.sendall((json.dumps(hello) + "\n").encode())
    udp.settimeout(0.5)
    parser = Parser()
    f = sync.makefile("rb")
    for line in f:
        msg = json.loads(line)
        truth = msg.get("truth")
        if truth is not None:
            udp.sendto(src.message(truth), target)
            if not confirm(udp, target, parser, src):
                print("mocap: error: the autopilot did not answer within 20 s", file=sys.stderr)
                return 1
        else:
            # no sample (a vision dropout): still read what the autopilot streams to us, or
            # the socket fills up and the next confirmation is lost with the overflow
            drain(udp)
        sync.sendall(b'{"done": true}\n')
    return 0


def drain(udp: socket.socket) -> int:
    """Read and drop every datagram waiting on ``udp``; returns how many."""
    n = 0
    udp.setblocking(False)
    try:
        while True:
            udp.recv(65536)
            n += 1
    except (BlockingIOError, InterruptedError):
        pass
    finally:
        udp.settimeout(0.5)
    return n


def _answers(msgs: list[mavlink.MAVLink_message], seq: int) -> bool:
    return any(m.get_type() == "TIMESYNC" and m.tc1 != 0 and m.ts1 == seq for m in msgs)


def confirm(udp: socket.socket, target: tuple[str, int], parser: Parser, src: MocapSource,
            timeout_s: float = 20.0) -> bool:
    """Make sure the autopilot has taken the estimate before the sim goes on.

    A TIMESYNC request follows the estimate on the same socket; the autopilot handles a
    link's datagrams in order, so its answer means the estimate is in. Without this the
    estimate could, on a busy machine, reach the autopilot a step later than the sim's
    next HIL_SENSOR, and a run would not repeat exactly.
    """
    src.sync_seq += 1
    seq = src.sync_seq
    udp.sendto(src.enc.pack(mavlink.MAVLink_timesync_message(0, seq)), target)
    deadline = time.monotonic() + timeout_s
    # the answer comes within tens of microseconds: spin for it first, then block
    spin_until = time.perf_counter() + 0.002
    udp.setblocking(False)
    try:
        while time.perf_counter() < spin_until:
            try:
                data = udp.recv(65536)
            except BlockingIOError:
                os.sched_yield()
                continue
            if _answers(parser.feed(data), seq):
                return True
    finally:
        udp.settimeout(0.5)
    while time.monotonic() < deadline:
        try:
            data = udp.recv(65536)
        except TimeoutError:
            continue
        if _answers(parser.feed(data), seq):
            return True
    return False


if __name__ == "__main__":
    raise SystemExit(main())
