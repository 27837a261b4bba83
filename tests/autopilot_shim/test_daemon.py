"""The autopilot's socket shell: lockstep answers, commands acknowledged, bad input counted.

A fake simulator (a TCP server in the test) drives the real ShimDaemon on loopback.
"""

import socket
import threading

import pytest

from autopilot_shim.daemon import ShimDaemon
from autopilot_shim.flight import FlightCore
from autopilot_shim.params import ParamStore
from wire.mav import Encoder, Parser, mavlink


def free_udp():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class FakeSim:
    """Accepts the autopilot and runs ``steps`` lockstep exchanges of level, still IMU data."""

    def __init__(self):
        self.srv = socket.socket()
        self.srv.bind(("127.0.0.1", 0))
        self.srv.listen(1)
        self.port = self.srv.getsockname()[1]
        self.enc = Encoder(1, 51)
        self.parser = Parser()
        self.answers = []

    def accept(self):
        self.conn, _ = self.srv.accept()
        self.conn.settimeout(10)

    def step(self, t_usec):
        self.conn.sendall(self.enc.pack(mavlink.MAVLink_hil_sensor_message(
            t_usec, 0.0, 0.0, -9.80665, 0.0, 0.0, 0.0, 0.21, 0.0, 0.43, 955.0, 0.0, 488.0,
            12.0, 0x1FFF, 0)))
        while True:
            got = [m for m in self.parser.feed(self.conn.recv(4096))
                   if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
            if got:
                assert len(got) == 1
                self.answers.append(got[0])
                return got[0]

    def close(self):
        self.conn.close()
        self.srv.close()


@pytest.fixture
def rig(tmp_path):
    sim = FakeSim()
    onboard, gcs = free_udp(), free_udp()
    d = ShimDaemon(FlightCore(ParamStore()), ("127.0.0.1", sim.port), ("127.0.0.1", onboard),
                   ("127.0.0.1", free_udp()), ("127.0.0.1", gcs), ("127.0.0.1", free_udp()))
    th = threading.Thread(target=lambda: (d.connect(5), d.run()), daemon=True)
    th.start()
    sim.accept()
    gcs_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs_sock.bind(("127.0.0.1", 0))
    gcs_sock.settimeout(5)
    _BACKLOG.pop(id(gcs_sock), None)
    d.thread = th
    yield sim, d, gcs_sock, gcs
    sim.close()
    th.join(5)
    d.close()
    gcs_sock.close()


def test_every_hil_sensor_gets_exactly_one_actuator_answer_in_order(rig):
    sim, d, _, _ = rig
    for k in range(1, 201):
        a = sim.step(k * 1000)
        # pipelined: each answer carries the outputs computed from the previous sample
        assert a.time_usec == (k - 1) * 1000 if k > 1 else a.time_usec == 0
    sim.conn.close()  # end of the run: the autopilot finishes its last tick and stops
    d.thread.join(5)
    assert d.ticks == 200
    assert all(m.mode & 128 == 0 for m in sim.answers)  # disarmed: not armed flag
    assert all(max(m.controls) == 0.0 for m in sim.answers)


_BACKLOG: dict[int, list] = {}


def test_a_message_sent_once_a_sample_is_answered_applies_after_that_samples_tick(rig):
    """GIVEN the pipelined answer (the sim steps on, and wakes its sync clients, as soon
    as a HIL_SENSOR is answered) WHEN a client's message arrives right after an answer
    THEN it is handled after the answered sample's tick, in every run: it never races
    the tick's own UDP read (the race made loaded CI runs differ)."""
    sim, d, gcs_sock, gcs = rig
    for k in range(1, 20):
        sim.step(k * 1000)
    enc = Encoder(255, 190)
    msg = enc.pack(mavlink.MAVLink_param_request_read_message(1, 1, b"MPC_XY_P", -1))
    injected: list[int] = []
    handled: list[int] = []
    send_hil, handle = d._send_hil, d.handle

    def send_then_wake_a_client(pkt):
        send_hil(pkt)
        if not injected:  # the fastest possible client: its datagram is in before we go on
            injected.append(d.ticks)
            gcs_sock.sendto(msg, ("127.0.0.1", gcs))

    def recording_handle(m, ln):
        if m.get_type() == "PARAM_REQUEST_READ":
            handled.append(d.ticks)
        return handle(m, ln)

    d._send_hil, d.handle = send_then_wake_a_client, recording_handle
    for k in range(20, 25):
        sim.step(k * 1000)
    assert _recv_type(gcs_sock, "PARAM_VALUE").param_id == "MPC_XY_P"
    assert injected and handled == [injected[0] + 1]


def _recv_type(sock, typ):
    """Next message of ``typ`` on ``sock``; the autopilot packs several per datagram, so
    messages read past are kept for the next call."""
    backlog = _BACKLOG.setdefault(id(sock), [])
    p = Parser()
    while True:
        while backlog:
            m = backlog.pop(0)
            if m.get_type() == typ:
                return m
        backlog.extend(p.feed(sock.recv(65536)))


def test_arm_without_position_is_denied_with_a_reason(rig):
    sim, d, gcs_sock, gcs = rig
    for k in range(1, 50):
        sim.step(k * 1000)
    enc = Encoder(255, 190)
    gcs_sock.sendto(enc.pack(mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)), ("127.0.0.1", gcs))
    sim.step(50_000)
    ack = _recv_type(gcs_sock, "COMMAND_ACK")
    assert ack.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    assert ack.result == mavlink.MAV_RESULT_DENIED
    text = _recv_type(gcs_sock, "STATUSTEXT")
    assert "denied" in text.text.lower()


def test_garbage_and_bad_crc_are_dropped_and_counted(rig):
    sim, d, gcs_sock, gcs = rig
    enc = Encoder(255, 190)
    good = enc.pack(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    bad = bytearray(good)
    bad[-1] ^= 0xFF
    gcs_sock.sendto(b"\xfd\x09garbage-not-mavlink" + bytes(bad), ("127.0.0.1", gcs))
    gcs_sock.sendto(good, ("127.0.0.1", gcs))
    for k in range(1, 20):
        sim.step(k * 1000)
    sim.conn.close()
    d.thread.join(5)
    link = d.links[1]
    assert link.parser.bad_packets >= 1
    assert link.received >= 1  # the good heartbeat still got through
    assert d.ticks == 19


def _send(sock, gcs, msg):
    sock.sendto(Encoder(255, 190).pack(msg), ("127.0.0.1", gcs))


def test_param_set_takes_effect_in_the_running_loop_and_refusals_echo_the_old_value(rig):
    sim, d, gcs_sock, gcs = rig
    _send(gcs_sock, gcs, mavlink.MAVLink_param_set_message(
        1, 1, b"MPC_XY_P", 7.25, mavlink.MAV_PARAM_TYPE_REAL32))
    sim.step(1000)
    v = _recv_type(gcs_sock, "PARAM_VALUE")
    assert v.param_id == "MPC_XY_P" and v.param_value == pytest.approx(7.25)
    assert d.core.ndi.params.kp_xy == pytest.approx(7.25)  # live in the NDI core
    _send(gcs_sock, gcs, mavlink.MAVLink_param_set_message(
        1, 1, b"MPC_XY_P", -3.0, mavlink.MAV_PARAM_TYPE_REAL32))
    sim.step(2000)
    v = _recv_type(gcs_sock, "PARAM_VALUE")
    assert v.param_value == pytest.approx(7.25)
    assert "MPC_XY_P" in _recv_type(gcs_sock, "STATUSTEXT").text
    assert d.core.ndi.params.kp_xy == pytest.approx(7.25)


def test_param_request_list_sends_every_parameter(rig):
    from autopilot_shim.params import PARAMS

    sim, d, gcs_sock, gcs = rig
    _send(gcs_sock, gcs, mavlink.MAVLink_param_request_list_message(1, 1))
    sim.step(1000)
    p = Parser()
    seen = set()
    while len(seen) < len(PARAMS):
        for m in p.feed(gcs_sock.recv(65536)):
            if m.get_type() == "PARAM_VALUE":
                assert m.param_count == len(PARAMS)
                seen.add(m.param_id)
    assert seen == set(PARAMS)


def test_request_message_and_set_message_interval_and_timesync(rig):
    sim, d, gcs_sock, gcs = rig
    _send(gcs_sock, gcs, mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
        0, 0, 0, 0, 0, 0))
    sim.step(1000)
    ack = _recv_type(gcs_sock, "COMMAND_ACK")
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    v = _recv_type(gcs_sock, "AUTOPILOT_VERSION")
    assert v.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    _send(gcs_sock, gcs, mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 99999, 1000, 0, 0, 0, 0, 0))
    sim.step(2000)
    assert _recv_type(gcs_sock, "COMMAND_ACK").result == mavlink.MAV_RESULT_UNSUPPORTED
    _send(gcs_sock, gcs, mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mavlink.MAVLINK_MSG_ID_HIGHRES_IMU,
        5000, 0, 0, 0, 0, 0))
    sim.step(3000)
    assert _recv_type(gcs_sock, "COMMAND_ACK").result == mavlink.MAV_RESULT_ACCEPTED
    assert d.links[1].streams.interval_us[mavlink.MAVLINK_MSG_ID_HIGHRES_IMU] == 5000
    _send(gcs_sock, gcs, mavlink.MAVLink_timesync_message(0, 12345))
    sim.step(4000)
    ts = _recv_type(gcs_sock, "TIMESYNC")
    # the autopilot's clock is sim time: the last sample it had seen when it answered
    assert ts.ts1 == 12345 and ts.tc1 in (3000 * 1000, 4000 * 1000)


def test_offboard_without_setpoints_is_denied_and_bad_setpoints_are_counted(rig):
    sim, d, gcs_sock, gcs = rig
    _send(gcs_sock, gcs, mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0))
    sim.step(1000)
    assert _recv_type(gcs_sock, "COMMAND_ACK").result == mavlink.MAV_RESULT_DENIED
    assert "Offboard denied" in _recv_type(gcs_sock, "STATUSTEXT").text
    nan = float("nan")
    _send(gcs_sock, gcs, mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b0000_1111_1111_1000, nan, 0.0, -1.0,
        0, 0, 0, 0, 0, 0, 0, 0))
    _send(gcs_sock, gcs, mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b0000_1111_1111_1000, 1e9, 0.0, -1.0,
        0, 0, 0, 0, 0, 0, 0, 0))
    _send(gcs_sock, gcs, mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b0000_1111_1111_1000, 2.0, 0.0, -1.0,
        0, 0, 0, 0, 0, 0, 0, 0))
    sim.step(2000)
    sim.step(3000)
    assert d.setpoints_rejected == 2
    sp = d.core.commander.offboard_sp
    assert sp is not None and sp.pos_ned_m == (2.0, 0.0, -1.0)


def test_mission_upload_download_over_udp_and_plain_mission_request_refused(rig):
    from tests.autopilot_shim.test_mission import mission4

    sim, d, gcs_sock, gcs = rig
    items = mission4()
    _send(gcs_sock, gcs, mavlink.MAVLink_mission_count_message(1, 1, len(items), 0))
    t = 1000
    for it in items:
        sim.step(t)
        t += 1000
        req = _recv_type(gcs_sock, "MISSION_REQUEST_INT")
        assert req.seq == it.seq
        _send(gcs_sock, gcs, it.to_msg(1, 1))
    sim.step(t)
    assert _recv_type(gcs_sock, "MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
    assert [lg.kind for lg in d.core.commander.mission] == ["takeoff", "waypoint", "waypoint",
                                                             "land"]
    _send(gcs_sock, gcs, mavlink.MAVLink_mission_request_list_message(1, 1, 0))
    sim.step(t + 1000)
    assert _recv_type(gcs_sock, "MISSION_COUNT").count == 4
    _send(gcs_sock, gcs, mavlink.MAVLink_mission_request_int_message(1, 1, 2, 0))
    sim.step(t + 2000)
    got = _recv_type(gcs_sock, "MISSION_ITEM_INT")
    assert (got.seq, got.x, got.y) == (2, items[2].x, items[2].y)
    assert got.z == pytest.approx(items[2].z, abs=1e-6)  # float32 on the wire
    _send(gcs_sock, gcs, mavlink.MAVLink_mission_request_message(1, 1, 0, 0))
    sim.step(t + 3000)
    assert _recv_type(gcs_sock, "MISSION_ACK").type == mavlink.MAV_MISSION_UNSUPPORTED


def test_messages_for_the_companion_are_forwarded_not_handled(rig):
    sim, d, gcs_sock, gcs = rig
    onboard_peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    onboard_peer.bind(("127.0.0.1", 0))
    onboard_peer.settimeout(5)
    onboard_port = d.links[0].sock.getsockname()[1]
    companion = Encoder(1, 197)
    # the companion makes itself known on the onboard link
    onboard_peer.sendto(companion.pack(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3)),
                        ("127.0.0.1", onboard_port))
    sim.step(1000)
    # a GCS command for component 197 (the companion) goes through, unanswered here
    _send(gcs_sock, gcs, mavlink.MAVLink_command_long_message(
        1, 197, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    sim.step(2000)
    fwd = _recv_type(onboard_peer, "COMMAND_LONG")
    assert fwd.target_component == 197 and fwd.get_srcSystem() == 255
    assert not d.core.commander.armed
    # the companion's broadcast heartbeat reaches the GCS link (known to the autopilot now)
    onboard_peer.sendto(companion.pack(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3)),
                        ("127.0.0.1", onboard_port))
    sim.step(3000)
    hb = _recv_type(gcs_sock, "HEARTBEAT")
    while hb.get_srcComponent() != 197:
        hb = _recv_type(gcs_sock, "HEARTBEAT")
    assert hb.type == 18
    assert d.forwarded >= 2
    onboard_peer.close()


def test_global_and_local_positions_convert_both_ways():
    from autopilot_shim.telemetry import Telemetry

    core = FlightCore(ParamStore())
    tel = Telemetry(core)
    n, e, dz = tel.local_of(*tel.global_of((3.0, -2.0, -1.5)))
    assert (n, e, dz) == pytest.approx((3.0, -2.0, -1.5), abs=1e-6)


def test_reposition_is_refused_on_the_ground(rig):
    sim, d, gcs_sock, gcs = rig
    _send(gcs_sock, gcs, mavlink.MAVLink_command_int_message(
        1, 1, mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0,
        float("nan"), 473977000, 85456000, 490.0))
    sim.step(1000)
    ack = _recv_type(gcs_sock, "COMMAND_ACK")
    assert ack.command == mavlink.MAV_CMD_DO_REPOSITION
    assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED


def test_attitude_targets_that_are_not_unit_quaternions_are_dropped_and_counted(rig):
    sim, d, gcs_sock, gcs = rig
    _send(gcs_sock, gcs, mavlink.MAVLink_set_attitude_target_message(
        0, 1, 1, 0b0000_0111, [2.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.5))
    _send(gcs_sock, gcs, mavlink.MAVLink_set_attitude_target_message(
        0, 1, 1, 0b0000_0111, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 1.5))
    _send(gcs_sock, gcs, mavlink.MAVLink_set_attitude_target_message(
        0, 1, 1, 0b0000_0111, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.5))
    sim.step(1000)
    sim.step(2000)
    assert d.setpoints_rejected == 2
    assert d.core.commander.attitude_sp is not None
    assert d.core.commander.attitude_sp.thrust_norm == 0.5
