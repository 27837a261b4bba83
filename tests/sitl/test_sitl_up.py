"""`sitl up`: a long-running SITL that a plain MAVLink ground station can fly.

GIVEN `sitl up --isolated --speed 0`
WHEN a pymavlink ground station connects to the GCS link, arms and takes off
THEN the vehicle reports PX4 modes, arms, climbs into the air, answers a parameter read,
     and Ctrl-C stops every process.
"""

import signal
import time

import psutil
import pytest
from pymavlink import mavutil

from tests.sitl.sitl_up import start_up


@pytest.fixture
def sitl(tmp_path):
    proc, ports = start_up(tmp_path, speed=0)
    yield proc, ports.gcs_bind
    if proc.poll() is None:
        proc.kill()
        proc.wait()


def wait(conn, typ, cond=lambda m: True, timeout=30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = conn.recv_match(type=typ, blocking=True, timeout=0.5)
        if m is not None and m.get_srcComponent() == 1 and cond(m):
            return m
    pytest.fail(f"no {typ} within {timeout} s")


def test_a_mavlink_gcs_arms_takes_off_reads_a_parameter_and_ctrl_c_stops_all(sitl):
    proc, gcs_port = sitl
    kids = psutil.Process(proc.pid).children(recursive=True)
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{gcs_port}", source_system=255,
                                      source_component=190)
    conn.mav.heartbeat_send(6, 8, 0, 0, 0)  # so the autopilot knows where we are
    hb = wait(conn, "HEARTBEAT")
    assert hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
    assert hb.type == mavutil.mavlink.MAV_TYPE_QUADROTOR
    conn.target_system, conn.target_component = 1, 1
    assert conn.flightmode == "POSCTL"  # pymavlink decodes PX4 custom modes too
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:  # arming is refused until the attitude converges
        conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                   1, 0, 0, 0, 0, 0, 0)
        ack = wait(conn, "COMMAND_ACK", lambda m: m.command == 400)
        if ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED:
            break
        assert ack.result == mavutil.mavlink.MAV_RESULT_DENIED
        wait(conn, "HEARTBEAT")  # try again at the next heartbeat
    else:
        pytest.fail("never armed")
    conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0,
                               float("nan"), float("nan"), float("nan"), 488.0 + 1.4)
    assert wait(conn, "COMMAND_ACK", lambda m: m.command == 22).result == 0
    wait(conn, "EXTENDED_SYS_STATE",
         lambda m: m.landed_state == mavutil.mavlink.MAV_LANDED_STATE_IN_AIR, timeout=60)
    wait(conn, "LOCAL_POSITION_NED", lambda m: m.z < -1.2, timeout=60)
    conn.mav.param_request_read_send(1, 1, b"MPC_REF_W0", -1)
    pv = wait(conn, "PARAM_VALUE", lambda m: m.param_id == "MPC_REF_W0")
    assert pv.param_value == pytest.approx(2.5)
    proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=30)
    assert proc.returncode == 0
    for k in kids:
        assert not k.is_running() or k.status() == psutil.STATUS_ZOMBIE


def test_offboard_loss_holds_the_vehicle_in_place(tmp_path):
    """GIVEN a vehicle flying OFFBOARD from a pymavlink setpoint stream
    WHEN the stream stops
    THEN the autopilot says so, switches to AUTO.LOITER and holds where it was."""
    proc, ports = start_up(tmp_path)
    port = ports.gcs_bind
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255,
                                      source_component=190)
    try:
        conn.mav.heartbeat_send(6, 8, 0, 0, 0)
        wait(conn, "HEARTBEAT")
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            conn.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            if wait(conn, "COMMAND_ACK", lambda m: m.command == 400).result == 0:
                break
            wait(conn, "HEARTBEAT")  # refused (still aligning): try again next heartbeat
        conn.mav.command_long_send(1, 1, 22, 0, 0, 0, 0, float("nan"), float("nan"),
                                   float("nan"), 488.0 + 1.4)
        wait(conn, "LOCAL_POSITION_NED", lambda m: m.z < -1.35, timeout=30)

        def setpoint(north):
            conn.mav.set_position_target_local_ned_send(
                0, 1, 1, mavutil.mavlink.MAV_FRAME_LOCAL_NED, 0b0000_1111_1111_1000,
                north, 0.0, -1.5, 0, 0, 0, 0, 0, 0, 0, 0)

        setpoint(1.0)
        conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0,
                                   mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0,
                                   0, 0, 0, 0)
        assert wait(conn, "COMMAND_ACK", lambda m: m.command == 176).result == 0
        end = time.monotonic() + 4.0
        while time.monotonic() < end:  # stream at 20 Hz while it flies 1 m north
            setpoint(1.0)
            conn.recv_match(blocking=True, timeout=0.05)
        here = wait(conn, "LOCAL_POSITION_NED")
        assert here.x == pytest.approx(1.0, abs=0.15)
        # stop streaming: after COM_OF_LOSS_T the vehicle holds in place
        text = wait(conn, "STATUSTEXT", lambda m: "Offboard lost" in m.text, timeout=10)
        assert "holding" in text.text
        hb = wait(conn, "HEARTBEAT", lambda m: (m.custom_mode >> 16) & 0xFF == 4)
        assert (hb.custom_mode >> 24) & 0xFF == 3  # AUTO.LOITER
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            p = wait(conn, "LOCAL_POSITION_NED")
            assert p.x == pytest.approx(1.0, abs=0.2) and p.z == pytest.approx(-1.5, abs=0.2)
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=30)
