"""The autopilot process: PX4 simulator link (TCP 4560), onboard and GCS links (UDP).

Like PX4 SITL, the autopilot connects to the simulator's TCP 4560 and answers every
HIL_SENSOR with one HIL_ACTUATOR_CONTROLS (lockstep); it binds UDP 14580 for the
onboard/API link (sending to 14540, where MAVSDK listens) and UDP 18570 for the GCS link
(sending to 14550), and answers whoever talks to it on either. Every packet it sends or
receives, on every link, goes to the .tlog.

Answer latency: with ``pipeline`` on (the default), each HIL_SENSOR is answered at once
with the motor outputs computed from the previous sample, and this sample is processed
while the sim steps: a fixed one-sample (1 ms) compute latency, like a flight controller
whose output timer latches the last result. Sim and autopilot then compute in parallel
on two cores; the loop stays in lockstep and deterministic. ``--no-pipeline`` answers
each sample with outputs computed from that same sample.
"""

from __future__ import annotations

import argparse
import gc
import logging
import math
import os
import select
import socket
import struct
import sys
import time
from dataclasses import dataclass, field

from autopilot_shim import setpoints
from autopilot_shim.commander import AttitudeTarget, OffboardSetpoint, Outcome, Result
from autopilot_shim.flight import FlightCore, SensorInput
from autopilot_shim.mission import MissionItem, MissionServer
from autopilot_shim.param_protocol import ParamServer, ParamValue
from autopilot_shim.params import ParamError, load_params
from autopilot_shim.policy import CommandPolicy
from autopilot_shim.quat import quat_yaw
from autopilot_shim.telemetry import GCS_RATES_HZ, ONBOARD_RATES_HZ, StreamSet, Telemetry
from autopilot_shim.vision_input import VisionCounts, VisionSample, vision_sample
from wire.mav import (
    FORCE_DISARM_MAGIC,
    Encoder,
    Parser,
    TlogWriter,
    hil_codec,
    mavlink,
)
from wire.signing import Auth, Signer, SigningKeyError, Verifier, load_key

log = logging.getLogger("autopilot")

MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = 64
HIL_MAG_BITS = 0b111 << 6
HIL_SENSOR_ID_LO = mavlink.MAVLINK_MSG_ID_HIL_SENSOR & 0xFF
MAX_DATAGRAMS_PER_POLL = 32
# Bad input (issue 8): a datagram longer than this is dropped unparsed (MAVLink senders put
# one frame, or an MTU's worth, in a datagram), and a poll reads at most this many bytes
# per link, so a flood of garbage costs each tick a bounded parse time.
MAX_DATAGRAM_IN = 4096
MAX_BYTES_PER_POLL = 4096
MAX_PEERS = 8  # remote addresses a link answers; the oldest learned one makes room
SECURITY_TEXT_PERIOD_US = 5_000_000  # at most one "refused" STATUSTEXT per kind per 5 s
# Forwarding between links (issue 12), bounded as PX4's mavlink module bounds it: PX4 puts a
# forwarded frame into a fixed ring buffer of the destination instance, counts and drops what
# does not fit, and sends from it at that link's pace. Here each destination link takes at
# most FORWARD_RATE_BPS bytes of forwarded frames per second of sim time, in bursts of up to
# FORWARD_BURST_B; a frame that does not fit is dropped and counted at once (never queued,
# never delayed: a delayed command or status would arrive at another sim time). An unbounded
# flood on the GCS link filled the mocap's socket on the onboard link, its TIMESYNC answer
# was lost and the sim stopped. A camera flight's own forwarding (the companion's
# VISION_POSITION_ESTIMATE, NAMED_VALUE_FLOAT status, HEARTBEAT, TIMESYNC to the GCS;
# tests/gcs_cli/test_camera_flow.py's tlog) is 2.3 kB/s on average, at most 3.4 kB in any
# second and 0.5 kB in any millisecond: the bound is over 10x that, and what it lets through
# in one 100 ms mocap period (12 kB) fills a tenth of a default 208 KiB socket buffer.
FORWARD_RATE_BPS = 40_000
FORWARD_BURST_B = 8_000
FORWARD_WARN_PERIOD_US = 1_000_000  # drops are reported at most once per second of sim time
# Commands this autopilot takes when addressed to every system (target_system 0), as PX4:
# only requests for information; anything that changes the flight must name this system.
BROADCAST_COMMANDS = frozenset({mavlink.MAV_CMD_REQUEST_MESSAGE,
                                mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                                mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION})
#: polls of the simulator link (each with a sched_yield) before the autopilot blocks for
#: the next HIL_SENSOR. 0: block at once. A step of the sim takes longer than the ~0.2 ms
#: that 400 polls lasted, so spinning hardly ever caught a sample and burned the core
#: meanwhile: about 3/4 of the autopilot's CPU time in a camera flight (bench_flight_cpu).
SPIN_BEFORE_BLOCK = 0
HIL_BARO_BIT = 1 << 9


class LinkError(RuntimeError):
    """The simulator link could not be opened or was lost."""


@dataclass
class UdpLink:
    """One UDP MAVLink link: a bound socket, a default remote, and the peers seen."""

    name: str
    sock: socket.socket
    remotes: list[tuple[str, int]]
    parser: Parser = field(default_factory=Parser)
    received: int = 0
    streams: StreamSet = field(default_factory=lambda: StreamSet(GCS_RATES_HZ))
    outbox: list[bytes] = field(default_factory=list)
    # MAVLink 2 signing (GCS link with a key): sign what is sent, refuse what is not
    # authentic. None: an unsigned link (the onboard link always is).
    signer: Signer | None = None
    verifier: Verifier | None = None
    oversized: int = 0  # datagrams longer than MAX_DATAGRAM_IN, dropped unparsed
    # forwarding from the other links into this one (see FORWARD_RATE_BPS)
    fwd_tokens: float = FORWARD_BURST_B
    fwd_usec: int = 0  # sim time of the last refill
    fwd_sent: int = 0  # frames forwarded into this link
    fwd_dropped: int = 0  # frames over the bound, dropped and counted
    fwd_dropped_bytes: int = 0
    fwd_unreported: int = 0  # drops since the last warning
    fwd_warned_usec: int = -FORWARD_WARN_PERIOD_US
    fwd_drop_usec: int = 0  # sim time of the last drop

    MAX_DATAGRAM = 1400  # stay under a typical MTU, as PX4's mavlink module does

    def queue(self, pkt: bytes) -> None:
        """Queue one packed frame for this link (signed here when the link signs)."""
        if self.signer is not None:
            try:
                pkt = self.signer.sign(pkt)
            except ValueError:
                return  # a MAVLink 1 or unknown frame cannot go on a signed link
        self.outbox.append(pkt)

    def forward(self, pkt: bytes, now_usec: int) -> bool:
        """Queue a frame forwarded from another link if the forwarding bound lets it in
        (True); else drop and count it (False). The bound refills with sim time."""
        if now_usec != self.fwd_usec:
            if now_usec > self.fwd_usec:
                self.fwd_tokens = min(
                    FORWARD_BURST_B,
                    self.fwd_tokens + (now_usec - self.fwd_usec) * (FORWARD_RATE_BPS * 1e-6))
            self.fwd_usec = now_usec
        n = len(pkt)
        if n > self.fwd_tokens:
            self.fwd_dropped += 1
            self.fwd_dropped_bytes += n
            self.fwd_drop_usec = now_usec
            self.fwd_unreported += 1
            if now_usec - self.fwd_warned_usec >= FORWARD_WARN_PERIOD_US:
                log.warning("%s link: forwarding into it over %d B/s: %d frames (%d B) "
                            "dropped so far", self.name, FORWARD_RATE_BPS, self.fwd_dropped,
                            self.fwd_dropped_bytes)
                self.fwd_warned_usec = now_usec
                self.fwd_unreported = 0
            return False
        if self.fwd_unreported and now_usec - self.fwd_drop_usec >= FORWARD_WARN_PERIOD_US:
            log.warning("%s link: forwarding into it under the bound again: %d frames (%d B) "
                        "dropped in all, %d forwarded", self.name, self.fwd_dropped,
                        self.fwd_dropped_bytes, self.fwd_sent)
            self.fwd_unreported = 0
        self.fwd_tokens -= n
        self.fwd_sent += 1
        self.queue(pkt)
        return True

    @property
    def refused(self) -> int:
        """Frames refused by the signature check (0 on an unsigned link)."""
        return self.verifier.refused if self.verifier is not None else 0

    def flush(self) -> None:
        """Send what is queued: several MAVLink packets per datagram, like PX4."""
        if not self.outbox:
            return
        chunks: list[bytes] = []
        cur = b""
        for pkt in self.outbox:
            if cur and len(cur) + len(pkt) > self.MAX_DATAGRAM:
                chunks.append(cur)
                cur = b""
            cur += pkt
        chunks.append(cur)
        self.outbox.clear()
        for addr in self.remotes:
            for c in chunks:
                try:
                    self.sock.sendto(c, addr)
                except OSError:
                    pass  # nobody listening there (yet): UDP, fire and forget

    def add_peer(self, addr: tuple[str, int]) -> None:
        if addr not in self.remotes:
            if len(self.remotes) >= MAX_PEERS:  # the configured remote (first) stays
                log.info("%s link: peer %s:%d forgotten", self.name, *self.remotes[1])
                del self.remotes[1]
            self.remotes.append(addr)
            log.info("%s link: peer %s:%d", self.name, addr[0], addr[1])


def _hostport(s: str) -> tuple[str, int]:
    host, port = s.rsplit(":", 1)
    return host, int(port)


class ShimDaemon:
    """Socket shell around :class:`FlightCore` (see module docstring)."""

    def __init__(
        self,
        core: FlightCore,
        sim_addr: tuple[str, int] = ("127.0.0.1", 4560),
        onboard_bind: tuple[str, int] = ("127.0.0.1", 14580),
        onboard_remote: tuple[str, int] = ("127.0.0.1", 14540),
        gcs_bind: tuple[str, int] = ("127.0.0.1", 18570),
        gcs_remote: tuple[str, int] = ("127.0.0.1", 14550),
        tlog: TlogWriter | None = None,
        pipeline: bool = True,
        signing_key: bytes | None = None,
        boot_wall_usec: int | None = None,
    ) -> None:
        self.core = core
        self.sim_addr = sim_addr
        p = core.params
        self.sysid = p.get_int("MAV_SYS_ID")
        self.compid = p.get_int("MAV_COMP_ID")
        self.enc = Encoder(self.sysid, self.compid)
        self.tlog = tlog
        self.pipeline = pipeline
        self.links = [self._udp("onboard", onboard_bind, onboard_remote),
                      self._udp("gcs", gcs_bind, gcs_remote)]
        self.links[0].streams = StreamSet(ONBOARD_RATES_HZ)
        if signing_key is not None:
            # Signing on the GCS link only: the onboard link is the vehicle's own loopback
            # (or a wire inside the airframe) to the companion, as PX4 leaves it unsigned.
            self.links[1].signer = Signer(signing_key)
            self.links[1].verifier = Verifier(signing_key)
        # the vehicle's Unix clock at boot [us] (SYSTEM_TIME): now, or the fixed time base
        # a deterministic run gives it (the tlog's), so its telemetry repeats bit for bit
        self.telemetry = Telemetry(core, boot_wall_usec=int(time.time() * 1e6)
                                   if boot_wall_usec is None else int(boot_wall_usec))
        # One epoll for both UDP links: one cheap syscall per tick when nothing is queued.
        self._epoll = select.epoll()
        self._link_by_fd: dict[int, UdpLink] = {}
        for ln in self.links:
            self._epoll.register(ln.sock.fileno(), select.EPOLLIN)
            self._link_by_fd[ln.sock.fileno()] = ln
        self.busy_s = 0.0  # time spent handling HIL_SENSOR (PX4 "perf" style counter)
        self._act_codec = hil_codec(mavlink.MAVLink_hil_actuator_controls_message)
        self._sensor_codec = hil_codec(mavlink.MAVLink_hil_sensor_message)
        self._controls = [0.0] * 16
        self.time_usec = 0
        # The answer to the next sample (pipelined): motors off until the first tick.
        self._pending: bytes | None = self._actuators()
        self.hil_parser = Parser()
        self.param_server = ParamServer(p)
        self.policy = CommandPolicy(core.commander, p)
        self.missions = MissionServer(self.sysid, self.compid, item_check=self._fence_item)
        for ln in self.links:
            ln.streams.set_interval(mavlink.MAVLINK_MSG_ID_MISSION_CURRENT, 1_000_000)
        self._deferred: list[tuple[mavlink.MAVLink_message, UdpLink]] = []
        self.time_usec = 0
        self.ticks = 0
        # vision input (VISION_POSITION_ESTIMATE and ODOMETRY) taken and dropped, by reason
        self.vision = VisionCounts()
        self.setpoints_rejected = 0
        self.forwarded = 0
        self.geofence_rejected = 0  # offboard setpoints outside the geofence, ignored
        self.handler_errors = 0  # messages whose handler raised (dropped, logged)
        self.foreign_ignored = 0  # commands, setpoints, parameters for another system
        self._texted: dict[str, tuple[int, int]] = {}  # kind -> (count, time) last reported

    @staticmethod
    def _udp(name: str, bind: tuple[str, int], remote: tuple[str, int]) -> UdpLink:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(bind)
        s.setblocking(False)
        return UdpLink(name, s, [remote])

    # -- links ------------------------------------------------------------------------
    def connect(self, timeout_s: float = 60.0) -> None:
        """Connect to the simulator (retrying until it listens)."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.hil = socket.create_connection(self.sim_addr, timeout=2.0)
                break
            except OSError as exc:
                if time.monotonic() > deadline:
                    raise LinkError(f"no simulator at {self.sim_addr[0]}:{self.sim_addr[1]}: "
                                    f"{exc}") from None
                time.sleep(0.05)
        self.hil.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.hil.setblocking(False)
        log.info("connected to simulator at %s:%d", *self.sim_addr)

    def _log(self, packet: bytes) -> None:
        if self.tlog is not None:
            self.tlog.write(self.time_usec, packet)

    def send(self, msg: mavlink.MAVLink_message, link: UdpLink | None = None) -> None:
        """Send ``msg`` on one link (or every UDP link) and log it."""
        pkt = self.enc.pack(msg)
        self._log(pkt)
        for ln in ([link] if link else self.links):
            ln.queue(pkt)

    def flush(self) -> None:
        """Send everything queued on the UDP links."""
        for ln in self.links:
            if ln.outbox:
                ln.flush()

    def poll_udp(self) -> None:
        """Handle everything queued on the UDP links."""
        ready = self._epoll.poll(0)
        if not ready:
            return
        for fd, _ in ready:
            ln = self._link_by_fd[fd]
            # A bounded batch per link: a peer that answers every reply at once (a
            # command ping-pong) must not starve the other link.
            budget = MAX_BYTES_PER_POLL
            for _ in range(MAX_DATAGRAMS_PER_POLL):
                if budget <= 0:
                    break
                try:
                    data, addr = ln.sock.recvfrom(65536)
                except BlockingIOError:
                    break
                except OSError:
                    break
                if len(data) > MAX_DATAGRAM_IN:
                    ln.oversized += 1  # dropped unparsed: costs no parse budget
                    continue
                budget -= len(data)
                authentic = False
                for m in ln.parser.feed_datagram(data):
                    if ln.verifier is not None and ln.verifier.check(
                            m.get_msgbuf()) is not Auth.OK:
                        continue  # refused and counted; no answer, no effect, not logged
                    authentic = True
                    ln.received += 1
                    self._log(m.get_msgbuf())
                    try:
                        self.handle(m, ln)
                    except (ValueError, OverflowError, TypeError, ArithmeticError,
                            struct.error, IndexError, KeyError) as exc:
                        # A message its handler cannot take is dropped, never the flight:
                        # counted and logged (each is a bug to fix, as fuzzing finds them).
                        self.handler_errors += 1
                        if self.handler_errors <= 10 or self.handler_errors % 1000 == 0:
                            log.warning("%s link: %s dropped (%d so far): %s: %s", ln.name,
                                        m.get_type(), self.handler_errors,
                                        type(exc).__name__, exc)
                if authentic:  # only a sender of valid (and, if signing, signed) frames
                    ln.add_peer(addr)
        self.flush()

    # -- incoming ---------------------------------------------------------------------
    def route(self, m: mavlink.MAVLink_message, link: UdpLink) -> bool:
        """PX4-style forwarding; True if ``m`` is also for this autopilot to handle.

        Addressed to another system, or to another component of this one (the companion is
        component 197): forwarded to the other links only. Broadcast from a component
        other than this one: forwarded to the other links and handled here too. Each
        destination link takes forwarded frames up to its bound (:meth:`UdpLink.forward`):
        the excess is dropped and counted, never queued.
        """
        ts = getattr(m, "target_system", None)
        tc = getattr(m, "target_component", None)
        mine = True
        if ts is not None and ts not in (0, self.sysid):
            mine = False
        elif tc is not None and ts == self.sysid and tc not in (0, self.compid):
            mine = False
        if not mine or ts in (None, 0):
            raw = bytes(m.get_msgbuf())
            for other in self.links:
                if other is not link:
                    other.forward(raw, self.time_usec)
            self.forwarded += 1
        return mine

    def handle(self, m: mavlink.MAVLink_message, link: UdpLink) -> None:
        """Dispatch one message from a UDP link."""
        if not self.route(m, link):
            ts = getattr(m, "target_system", None)
            if ts is not None and ts != self.sysid:
                self.foreign_ignored += 1  # another system's: forwarded, never acted on
            return
        mid = m.get_msgId()
        if mid in (mavlink.MAVLINK_MSG_ID_VISION_POSITION_ESTIMATE,
                   mavlink.MAVLINK_MSG_ID_ODOMETRY):
            self.vision_input(m)
        elif mid in (mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,
                     mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ, mavlink.MAVLINK_MSG_ID_PARAM_SET):
            if m.target_component not in (0, self.compid):
                return
            if mid == mavlink.MAVLINK_MSG_ID_PARAM_SET and m.target_system != self.sysid:
                self.foreign_ignored += 1  # a write must name this system, not all
                return
            self.handle_param(m, link)
        elif mid in (mavlink.MAVLINK_MSG_ID_COMMAND_LONG, mavlink.MAVLINK_MSG_ID_COMMAND_INT):
            if m.target_component not in (0, self.compid):
                return
            if m.target_system == 0 and m.command not in BROADCAST_COMMANDS:
                self.foreign_ignored += 1  # a broadcast may ask, not fly (as PX4)
                return
            out = self.command(m, link)
            self.send(mavlink.MAVLink_command_ack_message(
                m.command, int(out.result), 0, 0, m.get_srcSystem(), m.get_srcComponent()),
                link)
            if out.text and not out.ok:
                self.statustext(out.text, severity=4)
            while self._deferred:
                msg, ln = self._deferred.pop(0)
                self.send(msg, ln)
        elif mid in MISSION_MSGS:
            if m.target_component not in (0, self.compid):
                return
            if m.target_system != self.sysid and mid in MISSION_WRITES:
                self.foreign_ignored += 1  # a mission change must name this system
                return
            for out in self.handle_mission(m):
                self.send(out, link)
        elif mid == mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET:
            at = attitude_target(m, self.time_usec)
            if at is None:
                self.setpoints_rejected += 1
            else:
                self.core.commander.attitude_input(at)
        elif mid == mavlink.MAVLINK_MSG_ID_MANUAL_CONTROL:
            if m.target in (0, self.sysid):  # sticks of a safety pilot, see Commander
                self.core.commander.manual_input(m.x / 1000.0, m.y / 1000.0,
                                                 self.core.time_usec)
        elif mid == mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
            sp = offboard_setpoint(m, self.time_usec, self.core)
            if sp is None:
                self.setpoints_rejected += 1
                return
            fence = self.policy.offboard_input(sp)
            if not fence.inside:
                self.geofence_rejected += 1  # ignored: the last good setpoint stays
                self._security_text("geofence", self.geofence_rejected,
                                    f"{fence.reason}: setpoint ignored")
        elif mid == mavlink.MAVLINK_MSG_ID_TIMESYNC:
            if m.tc1 == 0:  # a request: answer with our clock (sim time, ns)
                self.send(mavlink.MAVLink_timesync_message(self.time_usec * 1000, m.ts1), link)

    @property
    def vision_accepted(self) -> int:
        """Vision messages (VISION_POSITION_ESTIMATE and ODOMETRY) taken by the observer."""
        return self.vision.total_accepted

    @property
    def vision_rejected(self) -> int:
        """Vision messages dropped (malformed, or refused by the observer)."""
        return self.vision.total_rejected

    def vision_input(self, m: mavlink.MAVLink_message) -> bool:
        """A VISION_POSITION_ESTIMATE or ODOMETRY into the observer, through the same
        delay compensation, gating and reset handling (:mod:`autopilot_shim.vision_input`);
        a malformed one is dropped and counted (with a WARNING STATUSTEXT at most every
        5 s per reason), never raised on. True when the observer took it."""
        source = m.get_type()
        got: VisionSample | str = vision_sample(m)
        if isinstance(got, str):
            reason: str | None = got
            n = self.vision.rejected[source][got] + 1
            short = "VPE" if source == "VISION_POSITION_ESTIMATE" else source
            self._security_text(f"vision-{short}-{got}", n, f"{short} dropped: {got} ({n})")
        else:
            ok = self.core.position_input(got.capture_usec, got.pos_ned_m, got.reset_counter,
                                          got.q_wxyz)
            reason = None if ok else "observer"
        self.vision.add(source, reason)
        return reason is None

    def handle_mission(self, m: mavlink.MAVLink_message) -> list[mavlink.MAVLink_message]:
        """Mission protocol messages; a new mission replaces the commander's legs."""
        srv = self.missions
        peer = (m.get_srcSystem(), m.get_srcComponent())
        now_s = self.time_usec * 1e-6
        mid = m.get_msgId()
        mtype = int(getattr(m, "mission_type", 0))
        if mid == mavlink.MAVLINK_MSG_ID_MISSION_COUNT:
            out = srv.on_count(int(m.count), mtype, peer, now_s)
        elif mid == mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT:
            out = srv.on_item_int(MissionItem.from_msg(m), peer, now_s)
            if srv.refusal:
                self.statustext(srv.refusal, severity=4)
        elif mid == mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST:
            out = srv.on_request_list(mtype, peer)
        elif mid == mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT:
            out = srv.on_request_int(int(m.seq), mtype, peer)
        elif mid in (mavlink.MAVLINK_MSG_ID_MISSION_REQUEST, mavlink.MAVLINK_MSG_ID_MISSION_ITEM):
            self.statustext("Mission: use the INT messages (MISSION_REQUEST_INT)", severity=4)
            out = srv.on_request_float(peer)
        elif mid == mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL:
            out = srv.on_clear_all(mtype, peer)
        elif mid == mavlink.MAVLINK_MSG_ID_MISSION_SET_CURRENT:
            out = srv.set_current(int(m.seq))
            self.core.commander.set_current_item(srv.current)
        else:  # MISSION_ACK from a ground station closing a download
            out = []
        if srv.changed:
            srv.changed = False
            self.policy.load_mission(srv.items)
        return out

    def _param_value(self, v: ParamValue, link: UdpLink | None) -> None:
        self.send(mavlink.MAVLink_param_value_message(
            v.param_id.encode(), v.value, v.param_type, v.count, v.index), link)

    def handle_param(self, m: mavlink.MAVLink_message, link: UdpLink) -> None:
        """Parameter protocol; a PARAM_SET takes effect in the running loop at once."""
        srv = self.param_server
        mid = m.get_msgId()
        if mid == mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            for v in srv.request_list():
                self._param_value(v, link)
        elif mid == mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            got = srv.request_read(m.param_id, int(m.param_index))
            if got is None:
                self.statustext(f"Parameter {m.param_id} unknown", severity=4)
            else:
                self._param_value(got, link)
        else:
            # in range but not a vehicle that flies (fuzzing found a rotor thrust that the
            # mixer cannot use): refused by the policy, the old value kept
            got, why = self.policy.set_param(srv, m.param_id, float(m.param_value),
                                             int(m.param_type), self.core.apply_params)
            if got is not None:
                # PX4 answers every PARAM_SET on every link, with the old value if refused.
                self._param_value(got, None)
            if why:
                self.statustext(why, severity=4)

    def command(self, m: mavlink.MAVLink_message, link: UdpLink) -> Outcome:
        """Execute one COMMAND_LONG / COMMAND_INT."""
        core = self.core
        cmd = core.commander
        c = m.command
        for i in INTEGER_PARAMS.get(c, ()):
            # fuzzing found NaN or inf here raising in int() and stopping the autopilot
            v = getattr(m, f"param{i}")
            if not (math.isfinite(v) and abs(v) < 2**31):
                return Outcome(Result.DENIED, f"Command {c}: param{i} is not a number")
        if c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if m.param1 >= 0.5:
                return cmd.arm(core.status())
            force = math.isfinite(m.param2) and round(m.param2) == FORCE_DISARM_MAGIC
            return cmd.disarm(force=force)
        if c == mavlink.MAV_CMD_NAV_TAKEOFF:
            return self.policy.takeoff(core.status(), m.param7 if mid_is_long(m) else m.z)
        if c == mavlink.MAV_CMD_NAV_LAND:
            return cmd.land()
        if c == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return cmd.rtl(core.status())
        if c == mavlink.MAV_CMD_DO_REPOSITION:
            return self.reposition(m)
        if c == mavlink.MAV_CMD_MISSION_START:
            return self.policy.start_mission(core.status(), m.param1)
        if c == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            return cmd.change_speed(float(m.param1), float(m.param2))
        if c == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            self.missions.set_current(int(m.param1))
            cmd.set_current_item(self.missions.current)
            return Outcome(Result.ACCEPTED)
        if c == mavlink.MAV_CMD_DO_SET_MODE:
            if not int(m.param1) & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return Outcome(Result.UNSUPPORTED, "Only PX4 custom modes are supported")
            return self.policy.set_mode(int(m.param2), int(m.param3), core.status())
        if c == mavlink.MAV_CMD_REQUEST_MESSAGE:
            return self.request_message(int(m.param1), link)
        if c == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self.request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, link)
        if c == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid = int(m.param1)
            if not (mid in (mavlink.MAVLINK_MSG_ID_HEARTBEAT,
                            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)
                    or self.telemetry.can_build(mid)):
                return Outcome(Result.UNSUPPORTED, f"Message {mid} cannot be streamed")
            if not math.isfinite(m.param2):
                return Outcome(Result.DENIED, "Interval is not a number")
            link.streams.set_interval(mid, m.param2)
            return Outcome(Result.ACCEPTED)
        return Outcome(Result.UNSUPPORTED, f"Command {c} not supported")

    def reposition(self, m: mavlink.MAVLink_message) -> Outcome:
        """MAV_CMD_DO_REPOSITION: the global position (COMMAND_LONG param5-7, COMMAND_INT
        x, y [degE7; 0 not set], z; NaN keeps a coordinate, as PX4 does) in local NED, to
        the policy with the heading param4 [deg]."""
        if mid_is_long(m):
            lat, lon, alt = float(m.param5), float(m.param6), float(m.param7)
        else:
            lat = m.x * 1e-7 if m.x != 0 else math.nan
            lon = m.y * 1e-7 if m.y != 0 else math.nan
            alt = float(m.z)
        tgt = self.telemetry.local_of(lat if math.isfinite(lat) else math.nan,
                                      lon if math.isfinite(lon) else math.nan,
                                      alt if math.isfinite(alt) else math.nan)
        return self.policy.reposition(self.core.status(), tgt, float(m.param4))

    # -- geofence (issue 8) --------------------------------------------------------------
    def _fence_item(self, item: MissionItem) -> int:
        """MissionServer's extra check of an uploaded item: MAV_MISSION_DENIED (with a
        STATUSTEXT saying why) when its target is outside the geofence."""
        fence = self.policy.check_item(item)
        if fence.inside:
            return int(mavlink.MAV_MISSION_ACCEPTED)
        self.statustext(fence.reason[:50], severity=4)
        return int(mavlink.MAV_MISSION_DENIED)

    def _security_text(self, kind: str, count: int, text: str) -> None:
        """A WARNING STATUSTEXT about refused input, at most one per kind per
        SECURITY_TEXT_PERIOD_US of sim time, and only when the count has grown."""
        last_count, last_t = self._texted.get(kind, (0, -SECURITY_TEXT_PERIOD_US))
        if count > last_count and self.time_usec - last_t >= SECURITY_TEXT_PERIOD_US:
            self._texted[kind] = (count, self.time_usec)
            self.statustext(text, severity=4)

    def _security_texts(self) -> None:
        for ln in self.links:
            if ln.verifier is not None and ln.refused:
                self._security_text(f"signing-{ln.name}", ln.refused,
                                    f"Signing: {ln.refused} unsigned/bad msgs refused")

    def request_message(self, msgid: int, link: UdpLink) -> Outcome:
        """MAV_CMD_REQUEST_MESSAGE: send ``msgid`` once on the asking link."""
        msg = self.build(msgid)
        if msg is None:
            return Outcome(Result.UNSUPPORTED, f"Message {msgid} cannot be requested")
        self._deferred.append((msg, link))  # after the COMMAND_ACK, as PX4 does
        return Outcome(Result.ACCEPTED)

    # -- outgoing ---------------------------------------------------------------------
    def statustext(self, text: str, severity: int = 6) -> None:
        """STATUSTEXT on every link (severity 6 = INFO, 4 = WARNING)."""
        self.send(mavlink.MAVLink_statustext_message(severity, text[:50].encode(), 0, 0))

    def heartbeat(self) -> None:
        """Send a HEARTBEAT on every link."""
        self.send(self.heartbeat_msg())

    def heartbeat_msg(self) -> mavlink.MAVLink_message:
        """PX4-style HEARTBEAT."""
        cmd = self.core.commander
        base = (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED
                | MAV_MODE_FLAG_GUIDED_ENABLED | MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
        if cmd.armed:
            base |= MAV_MODE_FLAG_SAFETY_ARMED
        state = (mavlink.MAV_STATE_ACTIVE if cmd.armed else mavlink.MAV_STATE_STANDBY)
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, cmd.custom_mode,
            state, 3)

    def extended_sys_state_msg(self) -> mavlink.MAVLink_message:
        """EXTENDED_SYS_STATE with the landed state."""
        cmd = self.core.commander
        if cmd.landed:
            ls = mavlink.MAV_LANDED_STATE_ON_GROUND
        elif cmd.sub_mode == 2:
            ls = mavlink.MAV_LANDED_STATE_TAKEOFF
        elif cmd.sub_mode == 6:
            ls = mavlink.MAV_LANDED_STATE_LANDING
        else:
            ls = mavlink.MAV_LANDED_STATE_IN_AIR
        return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_MC, ls)

    def build(self, msgid: int, link: UdpLink | None = None) -> mavlink.MAVLink_message | None:
        """Any message this autopilot streams or can be asked for (``link``: the link it is
        streamed on, for the messages that report over a link's interval)."""
        if msgid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return self.heartbeat_msg()
        if msgid == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return self.extended_sys_state_msg()
        if msgid == mavlink.MAVLINK_MSG_ID_MISSION_CURRENT:
            self.missions.current = min(self.core.commander.mission_idx,
                                        max(0, len(self.missions.items) - 1))
            return self.missions.mission_current()
        return self.telemetry.build(msgid, link.name if link is not None else None)

    def _telemetry(self) -> None:
        t = self.time_usec
        if self.ticks % 10 == 0:
            self.telemetry.battery.update(0.01, self.core.motors, self.core.commander.armed)
        for ln in self.links:
            streams = ln.streams
            if t < streams.next_due_usec:  # nothing due on this link (most ticks)
                continue
            for mid in streams.due(t):
                msg = self.build(mid, ln)
                if msg is not None:
                    self.send(msg, ln)

    def _actuators(self) -> bytes:
        """HIL_ACTUATOR_CONTROLS with the current motor outputs, stamped with the time of
        the sample they were computed from."""
        motors = self.core.motors
        controls = self._controls
        controls[: len(motors)] = motors
        mode = MAV_MODE_FLAG_SAFETY_ARMED if self.core.commander.armed else 0
        return self.enc.pack_fast(self._act_codec, self.time_usec, controls, mode, 0)

    def _send_hil(self, pkt: bytes) -> None:
        try:
            sent = self.hil.send(pkt)  # ~60 bytes: fits the socket buffer in one go
        except BlockingIOError:
            sent = 0
        if sent < len(pkt):
            self.hil.setblocking(True)
            self.hil.sendall(pkt[sent:])
            self.hil.setblocking(False)
        if self.tlog is not None:
            self.tlog.write(self.time_usec, pkt)

    # -- main loop --------------------------------------------------------------------
    def _on_sensor(self, m: mavlink.MAVLink_message) -> None:
        """One HIL_SENSOR message (see :meth:`_on_sample`)."""
        self._on_sample(m.time_usec, m.xacc, m.yacc, m.zacc, m.xgyro, m.ygyro, m.zgyro,
                        m.xmag, m.ymag, m.zmag, m.abs_pressure, m.diff_pressure,
                        m.pressure_alt, m.temperature, m.fields_updated)

    def _on_sample(self, time_usec: int, xacc: float, yacc: float, zacc: float,
                   xgyro: float, ygyro: float, zgyro: float, xmag: float, ymag: float,
                   zmag: float, abs_pressure: float, diff_pressure: float,
                   pressure_alt: float, temperature: float, fields_updated: int,
                   *_: object) -> None:
        """One HIL_SENSOR sample: its fields in declaration order (the 1 kHz fast path
        hands them straight from the frame, :meth:`FastCodec.values`)."""
        t0 = time.perf_counter()
        # Whatever arrived before this sample applies before this tick. Read before the
        # pipelined answer below: once answered, the sim steps on and wakes its sync clients,
        # whose messages would otherwise race this read and land one tick early in some runs
        # (a loaded CI machine preempting us here made camera runs differ in the 4th digit).
        # Already answered (run() does it as the sample arrives): read there, not here.
        if not self.pipeline or self._pending is not None:
            self.poll_udp()
        if self.pipeline and self._pending is not None:
            # Answer first, with the outputs already packed at the end of the last tick: the
            # sim steps while this sample is processed.
            self._send_hil(self._pending)
            self._pending = None
        self.time_usec = int(time_usec)
        s = SensorInput(self.time_usec, (xacc, yacc, zacc), (xgyro, ygyro, zgyro),
                        (xmag, ymag, zmag), bool(fields_updated & HIL_MAG_BITS),
                        pressure_alt, bool(fields_updated & HIL_BARO_BIT), abs_pressure,
                        temperature)
        self.core.tick(s)
        if self.pipeline:
            self._pending = self._actuators()
        else:
            self._send_hil(self._actuators())
        self.ticks += 1
        cmd = self.core.commander
        while cmd.events:
            self.statustext(cmd.events.pop(0))
        while cmd.reached:
            self.send(mavlink.MAVLink_mission_item_reached_message(cmd.reached.pop(0)))
            self.send(self.build(mavlink.MAVLINK_MSG_ID_MISSION_CURRENT))
        for out in self.missions.update(self.time_usec * 1e-6):
            self.send(out)
        if self.ticks % 100 == 0:
            self._security_texts()
        self._telemetry()
        for ln in self.links:  # self.flush(), inline: nothing queued on most ticks
            if ln.outbox:
                ln.flush()
        self.busy_s += time.perf_counter() - t0

    def run(self) -> None:
        """Serve until the simulator closes the link."""
        # Long-lived process, little cyclic garbage: keep the collector out of the 1 kHz loop.
        gc.collect()
        gc.freeze()
        gc.set_threshold(100_000, 50, 50)
        hil = self.hil
        parser = self.hil_parser
        spins = 0
        waitset = [hil] + [ln.sock for ln in self.links]
        sensor = self._sensor_codec
        tlog = self.tlog
        while True:
            try:
                data = hil.recv(65536)
            except BlockingIOError:
                spins += 1
                # UDP is served only between whole simulator frames: with a HIL_SENSOR half
                # received (a loaded machine can split it), a command or setpoint taken now
                # would act one tick earlier than in another run, and runs would not repeat.
                between = parser.at_frame_start
                if spins <= SPIN_BEFORE_BLOCK:
                    os.sched_yield()  # let a process waiting for this core (the sim) run
                    if spins & 7 == 0 and between:
                        self.poll_udp()
                else:
                    # The sim is paused or this machine is busy: block instead of spinning,
                    # so that the processes doing the work get the cores.
                    r, _, _ = select.select(waitset if between else [hil], [], [], 0.01)
                    if between and (len(r) > 1 or (r and r[0] is not hil)):
                        # a link has datagrams: serve them now (what comes after the
                        # select waits for the poll before the next sample, as before)
                        self.poll_udp()
                continue
            spins = 0
            if not data:
                log.info("simulator closed the link after %d ticks", self.ticks)
                return
            if (self._pending is not None and parser.at_frame_start and len(data) > 9
                    and data[0] == 0xFD and data[7] == HIL_SENSOR_ID_LO and data[8] == 0
                    and data[9] == 0):
                # A new HIL_SENSOR is arriving (the sim sends it first in each step): answer
                # before spending the decode on it; the lockstep accounting is unchanged.
                # UDP first, as in _on_sensor: after the answer the sim wakes its clients.
                self.poll_udp()
                self._send_hil(self._pending)
                self._pending = None
            n = sensor.whole_frame(data) if parser.at_frame_start else 0
            if n:
                # the usual case: a whole HIL_SENSOR first, taken at struct speed (what
                # the parser would give, without building its message)
                frame = data[:n]
                self._on_sample(*sensor.values(frame))
                if tlog is not None:
                    tlog.write(self.time_usec, frame)
                data = data[n:]
                if not data:
                    continue
            for m in parser.feed(data):
                if m.get_msgId() == mavlink.MAVLINK_MSG_ID_HIL_SENSOR:
                    self._on_sensor(m)
                self._log(m.get_msgbuf())

    def refusal_summary(self) -> str:
        """Per link: unknown message ids, oversized datagrams, signature refusals."""
        parts = []
        for ln in self.links:
            sig = (", signing " + " ".join(f"{a.value} {n}" for a, n in ln.verifier.counts.items()
                                           if n) if ln.verifier is not None else "")
            parts.append(f"{ln.name}: unknown ids {ln.parser.unknown_ids}, oversized "
                         f"{ln.oversized}{sig}")
        return "; ".join(parts)

    def forwarding_summary(self) -> str:
        """Per destination link: frames forwarded into it, and dropped over the bound."""
        return "; ".join(f"into {ln.name} {ln.fwd_sent}, dropped over the bound "
                         f"{ln.fwd_dropped} ({ln.fwd_dropped_bytes} B)" for ln in self.links)

    def close(self) -> None:
        """Close sockets and the log."""
        for ln in self.links:
            ln.sock.close()
        self._epoll.close()
        if getattr(self, "hil", None) is not None:
            self.hil.close()
        if self.tlog is not None:
            self.tlog.close()


# Command parameters read as integers: a command with NaN or inf there is denied.
INTEGER_PARAMS: dict[int, tuple[int, ...]] = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: (1,),
    mavlink.MAV_CMD_MISSION_START: (1,),
    mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: (1,),
    mavlink.MAV_CMD_DO_SET_MODE: (1, 2, 3),
    mavlink.MAV_CMD_REQUEST_MESSAGE: (1,),
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: (1,),
}
# Mission messages that change what is stored or flown: they must name this system.
MISSION_WRITES = {
    mavlink.MAVLINK_MSG_ID_MISSION_COUNT, mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT,
    mavlink.MAVLINK_MSG_ID_MISSION_ITEM, mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL,
    mavlink.MAVLINK_MSG_ID_MISSION_SET_CURRENT,
}
MISSION_MSGS = {
    mavlink.MAVLINK_MSG_ID_MISSION_COUNT, mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT,
    mavlink.MAVLINK_MSG_ID_MISSION_ITEM, mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,
    mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT, mavlink.MAVLINK_MSG_ID_MISSION_REQUEST,
    mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL, mavlink.MAVLINK_MSG_ID_MISSION_SET_CURRENT,
    mavlink.MAVLINK_MSG_ID_MISSION_ACK,
}


def attitude_target(m: mavlink.MAVLink_message, now_usec: int) -> AttitudeTarget | None:
    """SET_ATTITUDE_TARGET for the commander, or None if unusable (see
    :func:`autopilot_shim.setpoints.attitude_target`)."""
    return setpoints.attitude_target(now_usec, m.type_mask, m.q, m.thrust)


def offboard_setpoint(m: mavlink.MAVLink_message, now_usec: int, core: FlightCore
                      ) -> OffboardSetpoint | None:
    """SET_POSITION_TARGET_LOCAL_NED resolved to local NED, or None if it is unusable
    (see :func:`autopilot_shim.setpoints.position_target`)."""
    heading = setpoints.setpoint_heading(core.commander.yaw_sp_rad, quat_yaw(core.att.q_wxyz))
    return setpoints.position_target(
        now_usec, m.coordinate_frame, m.type_mask, (m.x, m.y, m.z), (m.vx, m.vy, m.vz),
        (m.afx, m.afy, m.afz), m.yaw, m.yaw_rate, heading, core.estimate()[0])


def mid_is_long(m: mavlink.MAVLink_message) -> bool:
    """True for COMMAND_LONG (param7 altitude), False for COMMAND_INT (z altitude)."""
    return bool(m.get_msgId() == mavlink.MAVLINK_MSG_ID_COMMAND_LONG)


def build_parser() -> argparse.ArgumentParser:
    """Command-line interface of ``python -m autopilot_shim``."""
    p = argparse.ArgumentParser(prog="python -m autopilot_shim", description=__doc__.split("\n")[0])
    p.add_argument("--params", action="append", default=[],
                   help="parameter file (JSON object NAME: value); may repeat, later wins")
    p.add_argument("--sim", default="127.0.0.1:4560", help="simulator TCP address")
    p.add_argument("--onboard-bind", default="127.0.0.1:14580")
    p.add_argument("--onboard-remote", default="127.0.0.1:14540")
    p.add_argument("--gcs-bind", default="127.0.0.1:18570")
    p.add_argument("--gcs-remote", default="127.0.0.1:14550")
    p.add_argument("--tlog", default=None, help="record every packet to this .tlog")
    p.add_argument("--tlog-base-usec", type=int, default=None,
                   help="tlog time base and the vehicle's Unix clock at boot (SYSTEM_TIME) "
                        "[us since epoch] (default: now)")
    p.add_argument("--no-pipeline", action="store_true",
                   help="answer each HIL_SENSOR with outputs from that same sample")
    p.add_argument("--connect-timeout", type=float, default=60.0)
    p.add_argument("--signing-key-file", default=None, metavar="FILE",
                   help="MAVLink 2 signing on the GCS link with the 32-byte key in FILE (64 "
                        "hex digits or base64; default: the environment variable "
                        "MONOFLIGHT_SIGNING_KEY, else no signing)")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m autopilot_shim``; returns the exit code."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="autopilot: %(message)s", stream=sys.stderr)
    try:
        params = load_params(*args.params)
    except ParamError as exc:
        print(f"autopilot: error: {exc}", file=sys.stderr)
        return 2
    try:
        key = load_key(args.signing_key_file)
    except SigningKeyError as exc:
        print(f"autopilot: error: signing key: {exc}", file=sys.stderr)
        return 2
    if key is not None:
        log.info("GCS link: MAVLink 2 signing on (unsigned and wrongly signed messages are "
                 "refused)")
    core = FlightCore(params)
    base = args.tlog_base_usec if args.tlog_base_usec is not None else int(time.time() * 1e6)
    tlog = TlogWriter(args.tlog, base) if args.tlog else None
    try:
        d = ShimDaemon(core, _hostport(args.sim), _hostport(args.onboard_bind),
                       _hostport(args.onboard_remote), _hostport(args.gcs_bind),
                       _hostport(args.gcs_remote), tlog, pipeline=not args.no_pipeline,
                       signing_key=key, boot_wall_usec=base)
    except OSError as exc:
        print(f"autopilot: error: cannot bind the MAVLink links: {exc}", file=sys.stderr)
        return 2
    print("autopilot: ready", flush=True)
    try:
        d.connect(args.connect_timeout)
        d.run()
    except LinkError as exc:
        print(f"autopilot: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    finally:
        d.close()
        log.info("ticks %d (%.1f us per tick), vision accepted %d rejected %d (%s), "
                 "bad packets: hil %d, %s", d.ticks, 1e6 * d.busy_s / max(1, d.ticks),
                 d.vision_accepted, d.vision_rejected, d.vision.summary(),
                 d.hil_parser.bad_packets,
                 ", ".join(f"{ln.name} {ln.parser.bad_packets}" for ln in d.links))
        log.info("refused: %s; setpoints rejected %d, outside the geofence %d; for other "
                 "systems %d", d.refusal_summary(), d.setpoints_rejected, d.geofence_rejected,
                 d.foreign_ignored)
        log.info("forwarded: %d messages; %s", d.forwarded, d.forwarding_summary())
    return 0

