"""The sim process: PX4's simulator protocol on TCP 4560 in lockstep, plus sync clients.

Lockstep (as PX4's simulator_mavlink expects): the sim is the TCP server, the autopilot
connects; each step the sim sends HIL_SENSOR (1 kHz) and, at ``truth_rate_hz``,
HIL_STATE_QUATERNION (ground truth), then advances 1 ms only after the autopilot has
answered with HIL_ACTUATOR_CONTROLS.

Sync clients (TCP ``sync_port``, JSON lines) are processes that must act at exact sim
times so that a run is repeatable: the mocap source and the scenario driver. A client
says hello with the sim times it wants to be woken at (a list, or a period and a delay);
at each such time the sim pauses, sends ``{"t_us": ...}`` (with the truth captured
``delay_us`` earlier when asked) and waits for ``{"done": true}`` before it sends the next
HIL_SENSOR. Whatever the client sent to the autopilot meanwhile is therefore seen by the
autopilot at exactly that sim time, however slow the machine is.

Clients woken at the same instant are served in the order of their hello's ``rank``
(default 0; a link proxy says 1 to see what the others sent at that instant). A reply may
also say ``"drop": NAME`` (that client is gone: the fault driver killed it; it is removed
instead of failing the run) and ``"accept": N`` (wait for N new sync clients now, e.g. a
restarted companion; a periodic one is first woken at its next period). While the
timeline has a vision dropout on, a client whose hello says ``"vision_source": true`` (the
mocap) gets ``"truth": null``.

A late sync client (issue 12): at ``--speed 0`` the sim waits for every answer (up to
``answer_timeout_s``, then it fails): a run stays repeatable, whatever the machine's load. At
``--speed`` > 0 the world's clock follows the wall clock and must not stop for a client: a
client that has not answered within ``sync_late_s`` is reported (a warning with its count)
and the sim goes on; its answer is taken whenever it comes, and its wake-ups that fell due
meanwhile wait for it (a periodic one resumes at its next period).
"""

from __future__ import annotations

import argparse
import gc
import json
import logging
import math
import os
import select
import signal
import socket
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sim.airframe import load_airframe
from sim.camera_effects import camera_ground_clearance_m
from sim.plant import Truth
from sim.realism import IDEAL, add_world_args, load_realism, resolve_world, select_effects
from sim.scenario import Scenario, load_scenario
from sim.simulation import Simulation
from wire.config import ConfigError
from wire.mav import Encoder, Parser, hil_codec, mavlink
from wire.sim_truth import CAMERA_ARM_NAME, CAMERA_ARM_PERIOD_S, SIM_COMPID

log = logging.getLogger("sim")

MAV_MODE_FLAG_SAFETY_ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
_ACT = hil_codec(mavlink.MAVLink_hil_actuator_controls_message)
HISTORY_STEPS = 2000  # 2 s of truth kept for delayed capture
#: polls of the simulator link (each with a sched_yield) before the sim blocks for the
#: autopilot's answer. 0: block at once. A tick of the autopilot takes longer than the
#: ~0.2 ms that 400 polls lasted, so spinning hardly ever caught an answer and burned the
#: core meanwhile: about 3/4 of the sim's CPU time in a camera flight (bench_flight_cpu).
SPIN_BEFORE_BLOCK = 0
SYNC_LATE_S = 0.25  # --speed > 0: a sync client's answer awaited this long [s wall], then late
LATE_WARNINGS = 10  # the first late answers each warned of; then every LATE_WARN_EVERY-th
LATE_WARN_EVERY = 100


def _cm(x: float) -> int:
    return max(-32767, min(32767, int(round(x * 100))))


def _mg(x: float) -> int:
    return max(-32767, min(32767, int(round(x / 9.80665 * 1000))))


def hil_state_quaternion_fields(t: Truth) -> tuple[Any, ...]:
    """The fields (declaration order) of PX4's ground truth message of ``t``."""
    v = t.vel_ned_mps
    f = t.accel_ned_mps2
    w = t.rates_frd_rad_s
    speed = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
    return (t.time_usec, list(t.q_wxyz), w[0], w[1], w[2], int(round(t.lat_deg * 1e7)),
            int(round(t.lon_deg * 1e7)), int(round(t.alt_msl_m * 1000)), _cm(v[0]),
            _cm(v[1]), _cm(v[2]), min(65535, int(speed * 100)), min(65535, int(speed * 100)),
            _mg(f[0]), _mg(f[1]), _mg(f[2]))


def hil_state_quaternion(t: Truth) -> mavlink.MAVLink_message:
    """PX4's ground truth message of ``t`` (quantised as the message is)."""
    return mavlink.MAVLink_hil_state_quaternion_message(*hil_state_quaternion_fields(t))


class TruthSender:
    """The simulator's ground truth of one vehicle on its HIL link (see
    :mod:`wire.sim_truth`): HIL_STATE_QUATERNION, the float LOCAL_POSITION_NED beside it,
    and the camera's true lever arm (DEBUG_VECT) once per :data:`CAMERA_ARM_PERIOD_S`."""

    def __init__(self, enc: Encoder) -> None:
        self.enc = enc
        self._arm_next_usec = 0
        # the float truth at struct speed, as HIL_SENSOR is (it goes out with every sample)
        self._local = hil_codec(mavlink.MAVLink_local_position_ned_message)
        self._hsq = hil_codec(mavlink.MAVLink_hil_state_quaternion_message)

    def packets(self, t: Truth, camera_arm: Callable[[], tuple[float, float, float]]
                ) -> bytes:
        """The frames of ``t``; ``camera_arm`` gives the camera's true lever arm [m, FRD]
        (a callable, asked only when it is due)."""
        p, v = t.pos_ned_m, t.vel_ned_mps
        # pack(hil_state_quaternion(t)) without building the message: the same bytes
        out = self.enc.pack_fast(self._hsq, *hil_state_quaternion_fields(t)) + \
            self.enc.pack_fast(self._local, t.time_usec // 1000, p[0], p[1], p[2], v[0], v[1],
                               v[2])
        if t.time_usec >= self._arm_next_usec:
            self._arm_next_usec = t.time_usec + int(CAMERA_ARM_PERIOD_S * 1e6)
            x, y, z = camera_arm()
            out += self.enc.pack(mavlink.MAVLink_debug_vect_message(
                CAMERA_ARM_NAME.encode(), t.time_usec, x, y, z))
        return out


class SimError(RuntimeError):
    """A failure of the sim's links (autopilot gone, sync client gone)."""


class SyncTimeout(SimError):
    """A sync client did not answer in time (it is still connected)."""


@dataclass
class SyncClient:
    """One sync client and its pending wake-up times [us]."""

    name: str
    sock: socket.socket
    wake_us: list[int] = field(default_factory=list)
    period_us: int = 0
    delay_us: int = 0
    want_truth: bool = False
    vision_source: bool = False  # a position source: no truth during a vision dropout
    rank: int = 0
    sysid: int = 1  # the vehicle whose truth it is handed (a fleet world has several)
    buf: bytes = b""
    owed_wake: int = -1  # --speed > 0: the wake-up [us] whose answer is late (-1: none)
    late: int = 0  # answers that came later than sync_late_s

    def next_wake(self) -> int:
        return self.wake_us[0] if self.wake_us else -1


def send_hil(sock: socket.socket, out: bytes) -> None:
    """Send ``out`` on the non-blocking simulator link ``sock`` (blocking only for the
    rest when the socket buffer took part of it)."""
    try:
        sent = sock.send(out)  # ~100 bytes: fits the socket buffer in one go
    except BlockingIOError:
        sent = 0
    if sent < len(out):
        sock.setblocking(True)
        sock.sendall(out[sent:])
        sock.setblocking(False)


def truth_dict(t: Truth) -> dict[str, Any]:
    """JSON form of a truth sample for sync clients."""
    return {
        "time_usec": t.time_usec,
        "pos_ned_m": list(t.pos_ned_m),
        "vel_ned_mps": list(t.vel_ned_mps),
        "q_wxyz": list(t.q_wxyz),
    }


#: a sync client's answer is first awaited spinning [s] (0: blocking at once, as now: the
#: spin saved one process wake-up per sync, tens of microseconds, at up to 2 ms of CPU)
SYNC_SPIN_S = 0.0


def _recv_line(c: SyncClient, timeout_s: float) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    spin_until = time.perf_counter() + SYNC_SPIN_S
    while b"\n" not in c.buf and time.perf_counter() < spin_until:
        try:
            chunk = c.sock.recv(65536, socket.MSG_DONTWAIT)
        except BlockingIOError:
            os.sched_yield()  # the client may be waiting for this core
            continue
        except OSError as exc:
            raise SimError(f"sync client {c.name!r} disconnected ({exc})") from None
        if not chunk:
            raise SimError(f"sync client {c.name!r} disconnected")
        c.buf += chunk
    while b"\n" not in c.buf:
        left = deadline - time.monotonic()
        if left <= 0:
            raise SyncTimeout(f"sync client {c.name!r} did not answer within "
                              f"{timeout_s:.{0 if timeout_s >= 1 else 2}f} s")
        r, _, _ = select.select([c.sock], [], [], left)
        if r:
            _recv_into(c)
    return _pop_line(c)


def _recv_into(c: SyncClient, flags: int = 0) -> None:
    """Append what the client's socket holds to its buffer; a closed or broken socket is
    the client gone (BlockingIOError passes through for a non-blocking read)."""
    try:
        chunk = c.sock.recv(65536, flags)
    except BlockingIOError:
        raise
    except OSError as exc:
        raise SimError(f"sync client {c.name!r} disconnected ({exc})") from None
    if not chunk:
        raise SimError(f"sync client {c.name!r} disconnected")
    c.buf += chunk


def _pop_line(c: SyncClient) -> dict[str, Any]:
    line, c.buf = c.buf.split(b"\n", 1)
    try:
        msg: dict[str, Any] = json.loads(line)
    except json.JSONDecodeError as exc:
        raise SimError(f"sync client {c.name!r} sent bad JSON: {exc}") from None
    return msg


def _poll_line(c: SyncClient) -> dict[str, Any] | None:
    """The client's next line if it has come (never waits), else None."""
    while b"\n" not in c.buf:
        try:
            _recv_into(c, socket.MSG_DONTWAIT)
        except BlockingIOError:
            return None
    return _pop_line(c)


class SimDaemon:
    """Socket shell around :class:`Simulation` (see module docstring)."""

    def __init__(
        self,
        sim: Simulation,
        host: str = "127.0.0.1",
        hil_port: int = 4560,
        sync_port: int = 4561,
        sync_clients: int = 0,
        speed: float = 0.0,
        truth_rate_hz: float = 100.0,
        record_rate_hz: float = 200.0,
        max_time_s: float = math.inf,
        answer_timeout_s: float = 20.0,
        sync_late_s: float = SYNC_LATE_S,
    ) -> None:
        self.sim = sim
        self.host = host
        self.hil_port = hil_port
        self.sync_port = sync_port
        self.n_sync = sync_clients
        self.speed = speed
        self.truth_every = max(1, int(round(1000.0 / truth_rate_hz)))
        self.record_every = max(1, int(round(1000.0 / record_rate_hz)))
        self.max_time_us = int(max_time_s * 1e6) if math.isfinite(max_time_s) else 2**62
        self.answer_timeout_s = answer_timeout_s
        # None: wait for every sync answer (lockstep at --speed 0, repeatable)
        self.sync_late_s: float | None = sync_late_s if speed > 0 else None
        self.late_total = 0
        self.camera: Any = None  # a sim.camera_publisher.CameraPublisher when enabled
        self.enc = Encoder(sysid=1, compid=SIM_COMPID)
        self._sensor_codec = hil_codec(mavlink.MAVLink_hil_sensor_message)
        self.parser = Parser()
        self.clients: list[SyncClient] = []
        self.history: deque[Truth] = deque(maxlen=HISTORY_STEPS)
        self.records: list[tuple[float, ...]] = []
        self.steps = 0
        self.wall_s = 0.0
        self.stop_reason = ""
        self._stop = False
        self._truth = TruthSender(self.enc)
        self._sync_due_us = 0  # see _service_sync; 0: look at every client now

    # -- set-up -----------------------------------------------------------------------
    def _listen(self, port: int) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((self.host, port))
        s.listen(8)
        return s

    def bind(self) -> None:
        """Open the listening sockets (the launcher waits for this to be printed)."""
        self._hil_srv = self._listen(self.hil_port)
        self._sync_srv = self._listen(self.sync_port) if self.n_sync else None

    def accept(self, timeout_s: float = 60.0) -> None:
        """Wait for the autopilot and every sync client to connect."""
        deadline = time.monotonic() + timeout_s
        self.hil: socket.socket | None = None
        pending = [self._hil_srv] + ([self._sync_srv] if self._sync_srv else [])
        while self.hil is None or len(self.clients) < self.n_sync:
            left = deadline - time.monotonic()
            if left <= 0:
                raise SimError(
                    f"timed out waiting for connections (autopilot: {self.hil is not None}, "
                    f"sync clients: {len(self.clients)}/{self.n_sync})"
                )
            r, _, _ = select.select(pending, [], [], left)
            for srv in r:
                conn, _ = srv.accept()
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                if srv is self._hil_srv:
                    self.hil = conn
                    log.info("autopilot connected on TCP %d", self.hil_port)
                else:
                    self._add_client(conn)
        assert self.hil is not None
        self.hil.setblocking(False)

    def _add_client(self, conn: socket.socket, now_us: int = 0) -> None:
        c = SyncClient(name="?", sock=conn)
        hello = _recv_line(c, 10.0)
        c.name = str(hello.get("hello", "client"))
        c.period_us = int(hello.get("period_us", 0))
        c.delay_us = int(hello.get("delay_us", 0))
        c.want_truth = bool(hello.get("truth", False))
        c.rank = int(hello.get("rank", 0))
        c.vision_source = bool(hello.get("vision_source", False))
        c.sysid = int(hello.get("sysid", 1))
        c.wake_us = sorted(int(t) for t in hello.get("wake_us", []))
        if c.period_us > 0:
            phase = int(hello.get("phase_us", 0))
            # a late joiner starts at its first period whose sample time is still to come
            k = max(0, -(-(now_us - phase) // c.period_us))
            c.wake_us.append(phase + k * c.period_us + c.delay_us)
            c.wake_us.sort()
        self.clients.append(c)
        self.clients.sort(key=lambda x: x.rank)
        log.info("sync client %r connected%s", c.name,
                 f" at t={now_us * 1e-6:.3f} s" if now_us else "")

    def _accept_late(self, n: int, now_us: int, timeout_s: float = 60.0) -> None:
        """Wait for ``n`` new sync clients (a restarted process) while the sim is paused."""
        if self._sync_srv is None:
            raise SimError("a sync client asked to accept new clients, but none are expected")
        deadline = time.monotonic() + timeout_s
        for _ in range(n):
            r, _, _ = select.select([self._sync_srv], [], [], max(0.0, deadline - time.monotonic()))
            if not r:
                raise SimError(f"no new sync client within {timeout_s:.0f} s")
            conn, _ = self._sync_srv.accept()
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._add_client(conn, now_us)

    def _drop(self, name: str) -> None:
        for c in [c for c in self.clients if c.name == name]:
            self.clients.remove(c)
            c.sock.close()
            log.info("sync client %r dropped", name)

    # -- run --------------------------------------------------------------------------
    def _truth_at(self, time_usec: int) -> dict[str, Any] | None:
        """The recorded truth at ``time_usec`` (1 ms steps), or None if not kept."""
        h = self.history
        if not h:
            return None
        idx = len(h) - 1 - (h[-1].time_usec - time_usec) // 1000
        if 0 <= idx < len(h) and h[idx].time_usec == time_usec:
            return truth_dict(h[idx])
        return None

    def _client_truth(self, c: SyncClient, t_us: int) -> dict[str, Any] | None:
        """The truth handed to sync client ``c`` woken at ``t_us`` (None: not kept, or a
        vision dropout for a position source)."""
        if c.vision_source and self.sim.vision_blocked(t_us):
            return None
        return self._truth_at(t_us - c.delay_us)

    def _service_sync(self, t_us: int) -> None:
        drop: list[str] = []
        accept = 0
        for c in self.clients:
            if c.name in drop:
                continue
            if c.owed_wake >= 0:  # a late answer: take it if it has come, else go on
                reply = _poll_line(c)
                if reply is None:
                    continue  # its due wake-ups wait for it
                wake, c.owed_wake = c.owed_wake, -1
                log.info("sync client %r answered its wake-up at t=%.3f s at t=%.3f s",
                         c.name, wake * 1e-6, t_us * 1e-6)
                accept += self._take_reply(c, reply, wake, t_us, drop)
                if self._stop:
                    return
            while c.wake_us and c.wake_us[0] <= t_us:
                wake = c.wake_us.pop(0)
                msg: dict[str, Any] = {"t_us": t_us}
                if c.want_truth:
                    msg["truth"] = self._client_truth(c, t_us)
                try:
                    c.sock.sendall((json.dumps(msg) + "\n").encode())
                except OSError as exc:
                    raise SimError(f"sync client {c.name!r} disconnected ({exc})") from None
                reply = self._await_reply(c, wake, t_us)
                if reply is None:
                    break  # late: the sim goes on without it
                accept += self._take_reply(c, reply, wake, t_us, drop)
                if self._stop:
                    return  # the client may be gone: wake nobody any more
        for name in drop:
            self._drop(name)
        if accept:
            self._accept_late(accept, t_us)
        # the next instant anything is due here (run() skips the steps before it)
        due = 2**62
        for c in self.clients:
            if c.owed_wake >= 0:
                due = 0  # a late answer is polled for every step
                break
            if c.wake_us and c.wake_us[0] < due:
                due = c.wake_us[0]
        self._sync_due_us = due

    def _await_reply(self, c: SyncClient, wake: int, t_us: int) -> dict[str, Any] | None:
        """The client's answer to the wake-up just sent; None if it is late (--speed > 0:
        counted, reported, taken by :meth:`_service_sync` when it comes)."""
        if self.sync_late_s is None:
            return _recv_line(c, self.answer_timeout_s)
        try:
            return _recv_line(c, self.sync_late_s)
        except SyncTimeout:
            pass
        c.owed_wake = wake
        c.late += 1
        self.late_total += 1
        if c.late <= LATE_WARNINGS or c.late % LATE_WARN_EVERY == 0:
            log.warning("warning: sync client %r late: no answer within %.2f s at t=%.3f s; "
                        "the sim goes on (late %d times so far)", c.name, self.sync_late_s,
                        t_us * 1e-6, c.late)
        return None

    def _take_reply(self, c: SyncClient, reply: dict[str, Any], wake: int, t_us: int,
                    drop: list[str]) -> int:
        """Act on a client's answer to its wake-up at ``wake``; returns the new clients to
        accept."""
        if reply.get("drop"):
            drop.append(str(reply["drop"]))
        for w in reply.get("wake_us", []):
            c.wake_us.append(int(w))
        if c.period_us > 0:
            nxt = wake + c.period_us
            if nxt < t_us:  # answered late: the periods missed meanwhile are skipped
                nxt += -(-(t_us - nxt) // c.period_us) * c.period_us
            c.wake_us.append(nxt)
        c.wake_us = sorted(set(c.wake_us))  # one wake-up per time, however asked
        if reply.get("stop"):
            self._stop = True
            self.stop_reason = f"stopped by {c.name}: {reply.get('reason', '')}".strip()
        return int(reply.get("accept", 0))

    def late_summary(self) -> str:
        """Late answers per sync client ("" when none was late)."""
        return ", ".join(f"{c.name} {c.late}" for c in self.clients if c.late)

    def _send_sensors(self) -> None:
        t_us, a, g, m, p_hpa, p_alt, temp, flags = self.sim.sensors()
        # HIL_SENSOR at struct speed (1 kHz on the critical path of the lockstep)
        self._send_hil(self.enc.pack_fast(
            self._sensor_codec, t_us, a[0], a[1], a[2], g[0], g[1], g[2], m[0], m[1],
            m[2], p_hpa, 0.0, p_alt, temp, flags, 0))

    def _send_hil(self, out: bytes) -> None:
        assert self.hil is not None
        send_hil(self.hil, out)

    def _wait_actuators(self) -> tuple[list[float], bool]:
        assert self.hil is not None
        return self._wait_actuators_on(self.hil, self.parser)

    def _wait_actuators_on(self, sock: socket.socket, parser: Parser
                           ) -> tuple[list[float], bool]:
        """The next HIL_ACTUATOR_CONTROLS on ``sock`` (its frames parsed by ``parser``):
        (controls, armed)."""
        spins = 0
        deadline = 0.0
        quiet = 0  # 5 ms waits in a row with nothing received
        while True:
            try:
                data: bytes | None = sock.recv(65536)
                if not data:
                    raise SimError("autopilot closed the simulator link")
            except ConnectionError as exc:  # reset: the autopilot was killed
                raise SimError(f"autopilot closed the simulator link ({exc})") from None
            except BlockingIOError:
                spins += 1
                if spins <= SPIN_BEFORE_BLOCK:
                    os.sched_yield()  # let a process waiting for this core (the autopilot) run
                    continue
                # block until the answer comes (or 5 ms pass)
                if deadline == 0.0:
                    deadline = time.monotonic() + self.answer_timeout_s
                elif time.monotonic() > deadline:
                    raise SimError(
                        f"autopilot did not answer HIL_SENSOR within "
                        f"{self.answer_timeout_s:.0f} s") from None
                quiet = 0 if select.select([sock], [], [], 0.005)[0] else quiet + 1
                if quiet < 4 or parser.at_frame_start:
                    continue
                # Bad input (issue 8): a corrupt header that claims a long frame would hold
                # the answer behind it until the timeout (the autopilot sends nothing more
                # before the next sample). After 20 ms of silence the partial frame is bad:
                # drop it, look for the answer.
                data = None
            if (data is not None and parser.at_frame_start
                    and _ACT.whole_frame(data) == len(data)):
                # the usual case: one whole HIL_ACTUATOR_CONTROLS, taken at struct speed
                # (what the parser would give, without building its message)
                _, controls, mode, _ = _ACT.values(data)
                return controls, bool(mode & MAV_MODE_FLAG_SAFETY_ARMED)
            last = None
            for m in parser.feed(data) if data is not None else parser.flush_partial():
                if m.get_msgId() == mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
                    last = m
            if last is not None:
                return list(last.controls), bool(last.mode & MAV_MODE_FLAG_SAFETY_ARMED)

    def _record(self, t: Truth) -> None:
        p, v, q = t.pos_ned_m, t.vel_ned_mps, t.q_wxyz
        f = self.sim.push_ned_n
        self.records.append((t.time_usec * 1e-6, p[0], p[1], p[2], v[0], v[1], v[2],
                             q[0], q[1], q[2], q[3], float(t.on_ground), f[0], f[1], f[2]))

    def run(self) -> None:
        """Lockstep loop until the time limit, a sync client's stop, or a link failure."""
        sim = self.sim
        gc.collect()
        gc.freeze()
        gc.set_threshold(100_000, 50, 50)
        wall0 = time.perf_counter()
        self.wait_s = 0.0
        try:
            while not self._stop:
                t_us = sim.time_usec
                if t_us >= self.max_time_us:
                    self.stop_reason = "time limit reached"
                    break
                if t_us >= self._sync_due_us:
                    self._service_sync(t_us)
                    if self._stop:
                        break
                self._send_sensors()
                # While the autopilot answers: ground truth (its own write, off the
                # critical path), bookkeeping and the next step's disturbances.
                truth = sim.truth
                if self.steps % self.truth_every == 0:
                    self._send_hil(self._truth.packets(truth, self.camera_lever_arm_frd_m))
                if self.camera is not None and self.camera.due(t_us):
                    self.camera.capture(truth)
                self.history.append(truth)
                if self.steps % self.record_every == 0:
                    self._record(truth)
                sim.prepare_step()
                if self.speed > 0:
                    ahead = t_us * 1e-6 / self.speed - (time.perf_counter() - wall0)
                    if ahead > 0.002:
                        time.sleep(ahead)
                tw = time.perf_counter()
                cmds, armed = self._wait_actuators()
                self.wait_s += time.perf_counter() - tw
                sim.step(cmds, armed)
                self.steps += 1
            self.history.append(sim.truth)
            self._record(sim.truth)
        finally:
            self.wall_s = time.perf_counter() - wall0

    def save_truth(self, path: Path) -> None:
        """Write the recorded truth (200 Hz) to an ``.npz`` file."""
        arr = np.array(self.records, dtype=np.float64)
        np.savez_compressed(
            path, columns=np.array(TRUTH_COLUMNS), data=arr,
            parse_errors=np.array(self.parser.bad_packets), wall_s=np.array(self.wall_s),
            steps=np.array(self.steps), stop_reason=np.array(self.stop_reason),
            camera_lever_arm_frd_m=np.array(self.camera_lever_arm_frd_m()),
        )

    def camera_lever_arm_frd_m(self) -> tuple[float, float, float]:
        """The camera's true centre on the body [m, FRD] (the realism profile's drawn
        mounting; zero for the ideal camera, or without one): the truth of what the map
        measures is the camera's motion, not the centre of gravity's."""
        real = getattr(self.camera, "realistic", None)
        if real is None:
            return (0.0, 0.0, 0.0)
        x, y, z = real.mounting.lever_arm_frd_m
        return (float(x), float(y), float(z))

    def close(self) -> None:
        """Close every socket."""
        for c in self.clients:
            c.sock.close()
        for s in (getattr(self, "hil", None), getattr(self, "_hil_srv", None),
                  getattr(self, "_sync_srv", None)):
            if s is not None:
                s.close()


TRUTH_COLUMNS = ("t_s", "n_m", "e_m", "d_m", "vn_mps", "ve_mps", "vd_mps",
                 "qw", "qx", "qy", "qz", "on_ground", "push_n_n", "push_e_n", "push_d_n")


MAX_TIME_OFFSET_MS = 1000  # sim.camera_publisher.MAX_TIME_OFFSET_MS (no cv2 import here)


def _camera_offset_ms(text: str) -> int:
    """``--camera-time-offset-ms``: a whole number of ms within +-MAX_TIME_OFFSET_MS."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a whole number of ms (the sim steps 1 ms)") from None
    if abs(v) > MAX_TIME_OFFSET_MS:
        raise argparse.ArgumentTypeError(f"{v} ms is outside +-{MAX_TIME_OFFSET_MS} ms")
    return v


def build_parser() -> argparse.ArgumentParser:
    """Command-line interface of ``python -m sim``."""
    p = argparse.ArgumentParser(prog="python -m sim", description=__doc__.split("\n")[0])
    p.add_argument("--airframe", default=None, help="airframe JSON (default: the scenario's)")
    p.add_argument("--scenario", default=None, help="scenario JSON (environment, disturbances)")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: scenario's)")
    # ideal by default here: this is the bare component, every `sitl` command and the
    # compose stack (MONOFLIGHT_WORLD, default real) pass the world they fly
    add_world_args(p, default_world=IDEAL)
    p.add_argument("--realism-only", action="append", default=[], metavar="EFFECT",
                   help="only this effect of the profile on, e.g. imu.vibration (repeatable; "
                        "an ablation's row)")
    p.add_argument("--realism-off", action="append", default=[], metavar="EFFECT",
                   help="switch this effect of the profile off (repeatable)")
    p.add_argument("--print-camera-clearance", action="store_true",
                   help="print the camera's height above the ground on the landing gear [m] "
                        "of the vehicle this world and seed fly (what to give the "
                        "companion's --ground-clearance-m) and exit")
    p.add_argument("--speed", type=float, default=0.0,
                   help="1 = real time, 0 = as fast as possible (default 0)")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--hil-port", type=int, default=4560)
    p.add_argument("--sync-port", type=int, default=4561)
    p.add_argument("--sync-clients", type=int, default=0,
                   help="number of sync clients to wait for before starting")
    p.add_argument("--truth-rate-hz", type=float, default=100.0,
                   help="HIL_STATE_QUATERNION rate (default 100)")
    p.add_argument("--max-time", type=float, default=None, help="stop after this sim time [s]")
    p.add_argument("--truth-out", default=None, help="write the recorded truth here (.npz)")
    p.add_argument("--record-rate-hz", type=float, default=200.0,
                   help="rate of the truth kept for --truth-out [Hz] (it is held in memory)")
    p.add_argument("--connect-timeout", type=float, default=60.0)
    p.add_argument("--sync-late-s", type=float, default=SYNC_LATE_S,
                   help="with --speed > 0: a sync client that has not answered within this "
                        "many seconds is reported late and the sim goes on (default "
                        f"{SYNC_LATE_S}); at --speed 0 the sim always waits")
    p.add_argument("--camera", default=None, metavar="CALIB.json",
                   help="render the downward camera with this calibration, publish on Zenoh")
    p.add_argument("--camera-rate-hz", type=float, default=20.0)
    p.add_argument("--camera-time-offset-ms", type=_camera_offset_ms, default=0, metavar="MS",
                   help="stamp each camera frame this many ms [whole, within +-"
                        f"{MAX_TIME_OFFSET_MS}] after its true exposure instant: a known "
                        "time-stamp error (> 0: the stamps lag the motion, as an "
                        "uncompensated camera delay does; default 0)")
    p.add_argument("--init-s", type=float, default=None,
                   help="extra time before the scenario's hover for VSLAM initialisation [s]")
    p.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to (repeatable)")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def _stop_on_sigterm(signum: int, frame: object) -> None:
    raise KeyboardInterrupt  # stopped by the launcher or docker: save the truth, as on Ctrl-C


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m sim``; returns the process exit code."""
    args = build_parser().parse_args(argv)
    signal.signal(signal.SIGTERM, _stop_on_sigterm)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="sim: %(message)s", stream=sys.stderr)
    try:
        scenario = (load_scenario(args.scenario) if args.scenario
                    else Scenario(name="free", takeoff_alt_m=1.0, hover_s=1.0))
        scenario = scenario.with_overrides(seed=args.seed, airframe=args.airframe,
                                           init_s=args.init_s)
        af = load_airframe(scenario.airframe)
        args.realism = resolve_world(args.world, args.realism, default_world=IDEAL)
        realism = select_effects(load_realism(args.realism), args.realism_only,
                                 args.realism_off)
    except ConfigError as exc:
        print(f"sim: error: {exc}", file=sys.stderr)
        return 2
    if args.print_camera_clearance:
        print(f"{camera_ground_clearance_m(af, realism, scenario.seed):.4f}")
        return 0
    max_time = args.max_time if args.max_time is not None else (
        scenario.max_sim_time_s if args.scenario else math.inf)
    sim = Simulation(af, scenario, scenario.seed, realism=realism)
    d = SimDaemon(sim, host=args.host, hil_port=args.hil_port, sync_port=args.sync_port,
                  sync_clients=args.sync_clients, speed=args.speed,
                  truth_rate_hz=args.truth_rate_hz, max_time_s=max_time,
                  record_rate_hz=args.record_rate_hz, sync_late_s=args.sync_late_s)
    if args.camera:
        from sim.camera_publisher import CameraPublisher
        from vision.camera import CalibrationError

        try:
            d.camera = CameraPublisher(args.camera, scenario.world, scenario.seed,
                                       args.camera_rate_hz, args.zenoh_listen,
                                       args.zenoh_connect,
                                       poor_regions=scenario.poor_regions,
                                       time_offset_ms=args.camera_time_offset_ms,
                                       realism=realism,
                                       rotor_speeds=lambda: sim.rotors.omega_rad_s)
            rc = d.camera.realistic
            if rc is not None:
                m = rc.mounting
                log.info("camera realism: lens fx %+.3f fy %+.3f cx %+.3f cy %+.3f px "
                         "w %+.5f against the calibration; lever arm %s m, clock offset "
                         "%+d ms", rc.lens.fx - rc.nominal.fx, rc.lens.fy - rc.nominal.fy,
                         rc.lens.cx - rc.nominal.cx, rc.lens.cy - rc.nominal.cy,
                         rc.lens.w - rc.nominal.w,
                         tuple(round(v, 4) for v in m.lever_arm_frd_m), m.time_offset_ms)
        except (CalibrationError, OSError, ValueError) as exc:
            print(f"sim: error: camera: {exc}", file=sys.stderr)
            return 2
        except Exception as exc:  # zenoh raises its own error type for bad endpoints
            print(f"sim: error: zenoh: {exc}", file=sys.stderr)
            return 2
    try:
        d.bind()
    except OSError as exc:
        print(f"sim: error: cannot listen on {args.host}: {exc}", file=sys.stderr)
        return 2
    # the world is logged once everything it needs was accepted: a user error stays one line
    if realism is not None:
        log.info("realism: %s (%s)", realism.name, realism.source)
    else:
        log.info("realism: ideal (datasheet sensor noise, the nominal plant)")
    if sim.vehicle is not None:
        log.info("vehicle realised (the autopilot has the nominal airframe): %s",
                 sim.vehicle.summary())
    print(f"sim: listening hil={args.hil_port} sync={args.sync_port}", flush=True)
    code = 0
    try:
        d.accept(args.connect_timeout)
        d.run()
        log.info("finished at t=%.3f s after %d steps in %.1f s wall, %.1f us per step of "
                 "which %.1f waiting for the autopilot (%s)", sim.time_usec * 1e-6, d.steps,
                 d.wall_s, 1e6 * d.wall_s / max(1, d.steps), 1e6 * d.wait_s / max(1, d.steps),
                 d.stop_reason or "done")
    except SimError as exc:
        print(f"sim: error: {exc}", file=sys.stderr)
        code = 1
    except KeyboardInterrupt:
        code = 130
    finally:
        # stopping anyway: a SIGTERM now (the launcher's) must not cut the truth file short
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        if d.late_total:
            log.info("late sync answers: %d (%s)", d.late_total, d.late_summary())
        if args.truth_out:
            d.save_truth(Path(args.truth_out))
        d.close()
        if d.camera is not None:
            log.info("camera: %d frames published (%d dropped)", d.camera.published,
                     d.camera.dropped)
            d.camera.close()
        sim.close()
    return code
