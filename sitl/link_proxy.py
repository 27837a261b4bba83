"""``python -m sitl.link_proxy``: a lossy, late onboard link between a vision source and the
autopilot, on the sim clock.

The vision source (the mocap, or anything that sends VISION_POSITION_ESTIMATE and confirms
each sample with a TIMESYNC round trip) is pointed at ``--listen`` instead of the
autopilot's onboard port; the proxy forwards its datagrams to ``--autopilot`` and the
autopilot's datagrams back, dropping each datagram with probability ``--loss`` and holding
the rest ``--latency`` seconds of *sim* time. Both directions draw from their own seeded
generator, so a seed gives the same losses every run.

In lockstep a wall-clock delay would mean nothing (the sim waits for everyone), so the proxy
is a sim sync client: it is woken every ``--period-ms`` of sim time (rank 1: after the other
clients woken at the same instant), stamps what arrived since the last wake-up with the
wake-up's time, and releases what is due. A datagram arriving between wake-ups is stamped
with the next one, so latencies are quantised to the period (10 ms by default; the mocap's
samples fall on that grid, so its latency is exact). The source's TIMESYNC requests are
answered by the proxy at once (the link has taken the datagram); after releasing datagrams
to the autopilot the proxy makes its own TIMESYNC round trip with the autopilot before it
lets the sim go on, so the autopilot sees them at exactly the release time. That request is
sent again every ``RETRY_S`` until answered (a lost answer costs a retry, not the run); an
answer to a request already answered is not passed on to the source, so retries do not
change what the seeded link draws.

Counts per direction (offered, dropped, delivered) go to ``--stats-out`` (JSON) on exit.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import signal
import socket
import sys
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wire.mav import Encoder, Parser, mavlink

# The proxy's own TIMESYNC sequence numbers: far from a source's (which count from 1).
CONFIRM_SEQ0 = 1 << 40
RETRY_S = 0.05  # the proxy's own TIMESYNC request is sent again after this long unanswered


@dataclass(frozen=True)
class LinkStats:
    """Datagrams offered to one direction of the link, dropped and delivered so far."""

    offered: int
    dropped: int
    delivered: int

    @property
    def loss_ratio(self) -> float:
        """Dropped over offered (NaN before the first datagram)."""
        return self.dropped / self.offered if self.offered else float("nan")


class LinkImpairment:
    """One direction of a lossy, delayed link (pure: no I/O, no clock of its own).

    ``loss``: probability in [0, 1) that a datagram is dropped; ``latency_us``: how long a
    kept datagram is held [us of sim time]; ``seed``: the generator's seed.
    """

    def __init__(self, loss: float, latency_us: int, seed: int) -> None:
        if not 0.0 <= loss < 1.0:
            raise ValueError(f"loss {loss} must be in [0, 1)")
        if latency_us < 0:
            raise ValueError(f"latency {latency_us} us must be >= 0")
        self.loss = loss
        self.latency_us = latency_us
        self._rng = np.random.default_rng(seed)
        self._queue: deque[tuple[int, bytes]] = deque()
        self._offered = 0
        self._dropped = 0
        self._delivered = 0

    def offer(self, now_us: int, datagram: bytes) -> bool:
        """A datagram entering the link at sim time ``now_us``; False when it is lost."""
        self._offered += 1
        if self._rng.random() < self.loss:
            self._dropped += 1
            return False
        self._queue.append((now_us + self.latency_us, datagram))
        return True

    def due(self, now_us: int) -> list[bytes]:
        """The datagrams whose release time is at or before ``now_us``, in arrival order."""
        out: list[bytes] = []
        q = self._queue
        while q and q[0][0] <= now_us:
            out.append(q.popleft()[1])
        self._delivered += len(out)
        return out

    @property
    def in_flight(self) -> int:
        """Datagrams held, not yet released."""
        return len(self._queue)

    @property
    def stats(self) -> LinkStats:
        """Counts so far."""
        return LinkStats(self._offered, self._dropped, self._delivered)


def _hostport(s: str) -> tuple[str, int]:
    host, _, port = s.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"{s!r} is not HOST:PORT")
    return host, int(port)


class LinkProxy:
    """The sockets around two :class:`LinkImpairment` cores (see the module docstring)."""

    def __init__(self, listen: tuple[str, int], autopilot: tuple[str, int], loss: float,
                 latency_us: int, seed: int) -> None:
        self.up = LinkImpairment(loss, latency_us, seed)  # source -> autopilot
        self.down = LinkImpairment(loss, latency_us, seed + 1)  # autopilot -> source
        self.src = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.src.bind(listen)
        self.src.setblocking(False)
        self.ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.ap.bind((listen[0], 0))
        self.ap.setblocking(False)
        self.ap_addr = autopilot
        self.src_addr: tuple[str, int] | None = None
        self.enc = Encoder(1, 240)  # MAV_COMP_ID_UDP_BRIDGE
        self._src_parser = Parser()
        self._ap_parser = Parser()
        self._new_up: list[bytes] = []
        self._new_down: list[bytes] = []
        self._seq = CONFIRM_SEQ0
        self._answered = 0
        self.now_us = 0
        self.timesync_answered = 0
        self.confirm_retries = 0  # own TIMESYNC requests sent again (answer late or lost)
        self.retry_answers = 0  # answers to requests already answered: not passed on

    def _read_source(self) -> None:
        while True:
            try:
                data, addr = self.src.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            self.src_addr = addr
            msgs = self._src_parser.feed(data)
            requests = [m for m in msgs
                        if m.get_msgId() == mavlink.MAVLINK_MSG_ID_TIMESYNC and m.tc1 == 0]
            for m in requests:  # the link has the datagrams before it: say so at once
                self.src.sendto(self.enc.pack(mavlink.MAVLink_timesync_message(
                    max(1, self.now_us * 1000), m.ts1)), addr)
                self.timesync_answered += 1
            if len(requests) < len(msgs) or not msgs:
                self._new_up.append(data)

    def _read_autopilot(self) -> None:
        while True:
            try:
                data = self.ap.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            answered = self._answered
            mine = 0  # answers to our own requests in this datagram
            msgs = self._ap_parser.feed(data)
            for m in msgs:
                if (m.get_msgId() == mavlink.MAVLINK_MSG_ID_TIMESYNC and m.tc1 != 0
                        and m.ts1 >= CONFIRM_SEQ0):
                    self._answered = max(self._answered, int(m.ts1))
                    mine += int(m.ts1) <= answered
            if msgs and mine == len(msgs):
                self.retry_answers += 1  # only answers to retried requests: not passed on
                continue
            self._new_down.append(data)

    def _confirm(self, timeout_s: float = 20.0) -> bool:
        """A TIMESYNC round trip with the autopilot: what was released is in."""
        self._seq += 1
        request = self.enc.pack(mavlink.MAVLink_timesync_message(0, self._seq))
        self.ap.sendto(request, self.ap_addr)
        deadline = time.monotonic() + timeout_s
        resend_at = time.monotonic() + RETRY_S
        while self._answered < self._seq:
            now = time.monotonic()
            if now >= deadline:
                return False
            if now >= resend_at:
                self.ap.sendto(request, self.ap_addr)
                self.confirm_retries += 1
                resend_at = now + RETRY_S
            select.select([self.ap], [], [], min(deadline, resend_at) - now)
            self._read_autopilot()
        return True

    def wake(self, now_us: int) -> bool:
        """Stamp what arrived, release what is due; False if the autopilot did not answer."""
        self.now_us = now_us
        self._read_source()
        self._read_autopilot()
        for d in self._new_up:
            self.up.offer(now_us, d)
        for d in self._new_down:
            self.down.offer(now_us, d)
        self._new_up.clear()
        self._new_down.clear()
        up = self.up.due(now_us)
        for d in up:
            self.ap.sendto(d, self.ap_addr)
        down = self.down.due(now_us)
        if self.src_addr is not None:
            for d in down:
                self.src.sendto(d, self.src_addr)
        return self._confirm() if up else True

    def idle(self, sync: socket.socket) -> bool:
        """Serve the source and the autopilot until the sim wakes us; False at its EOF."""
        while True:
            r, _, _ = select.select([sync, self.src, self.ap], [], [], 1.0)
            if self.src in r:
                self._read_source()
            if self.ap in r:
                self._read_autopilot()
            if sync in r:
                return True

    def stats(self) -> dict[str, object]:
        """JSON form of both directions' counts."""
        def d(s: LinkStats) -> dict[str, float]:
            return {"offered": s.offered, "dropped": s.dropped, "delivered": s.delivered,
                    "loss_ratio": s.loss_ratio}

        return {"loss": self.up.loss, "latency_s": self.up.latency_us * 1e-6,
                "to_autopilot": d(self.up.stats), "to_source": d(self.down.stats),
                "timesync_answered": self.timesync_answered,
                "confirm_retries": self.confirm_retries, "retry_answers": self.retry_answers}


def _stop_on_sigterm(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m sitl.link_proxy``."""
    p = argparse.ArgumentParser(prog="python -m sitl.link_proxy",
                                description=__doc__.split("\n")[0] if __doc__ else None)
    p.add_argument("--listen", required=True, help="HOST:PORT the vision source sends to")
    p.add_argument("--autopilot", required=True, help="the autopilot's onboard HOST:PORT")
    p.add_argument("--sync", required=True, help="the sim's sync HOST:PORT")
    p.add_argument("--loss", type=float, default=0.0, help="drop probability per datagram")
    p.add_argument("--latency", type=float, default=0.0, help="extra latency [s, sim time]")
    p.add_argument("--period-ms", type=float, default=10.0,
                   help="wake-up period [ms of sim time]: the latency's resolution")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--stats-out", default=None, help="write the counts here (JSON) on exit")
    args = p.parse_args(argv)
    signal.signal(signal.SIGTERM, _stop_on_sigterm)
    if not (0.0 <= args.loss < 1.0) or args.latency < 0 or not args.period_ms > 0:
        print("link_proxy: error: --loss in [0, 1), --latency >= 0, --period-ms > 0",
              file=sys.stderr)
        return 2
    try:
        proxy = LinkProxy(_hostport(args.listen), _hostport(args.autopilot), args.loss,
                          int(round(args.latency * 1e6)), args.seed)
        sync = socket.create_connection(_hostport(args.sync), timeout=30)
    except (OSError, ValueError) as exc:
        print(f"link_proxy: error: {exc}", file=sys.stderr)
        return 1
    sync.settimeout(None)
    sync.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    hello = {"hello": "link_proxy", "period_us": int(round(args.period_ms * 1000)),
             "phase_us": 0, "rank": 1, "pid": os.getpid()}
    sync.sendall((json.dumps(hello) + "\n").encode())
    print("link_proxy: ready", flush=True)
    f = sync.makefile("rb")
    code = 0
    try:
        while proxy.idle(sync):
            line = f.readline()
            if not line:
                break
            if not proxy.wake(int(json.loads(line)["t_us"])):
                print("link_proxy: error: the autopilot did not answer within 20 s",
                      file=sys.stderr)
                code = 1
                break
            sync.sendall(b'{"done": true}\n')
    except KeyboardInterrupt:
        pass
    except OSError as exc:
        print(f"link_proxy: error: {exc}", file=sys.stderr)
        code = 1
    finally:
        if args.stats_out:
            Path(args.stats_out).write_text(json.dumps(proxy.stats(), indent=1))
        print(f"link_proxy: {json.dumps(proxy.stats())}", file=sys.stderr)
    return code


if __name__ == "__main__":
    raise SystemExit(main())
