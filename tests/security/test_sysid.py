"""Messages for another system id are never acted on (only forwarded); a broadcast
(target_system 0) may ask for information but not change the flight, the parameters or the
mission (as PX4)."""

import math

import pytest

from tests.security.rig import Rig
from wire.mav import mavlink

M = mavlink
NAN = math.nan
MASK_POS = 0b0000_1111_1111_1000


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def _arm(target_system):
    return M.MAVLink_command_long_message(target_system, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                          1, 0, 0, 0, 0, 0, 0)


@pytest.mark.parametrize("target_system", [2, 0])
def test_commands_for_another_system_or_all_systems_do_not_arm(rig, target_system):
    r = rig
    for k in range(3000):
        if r.d.core.att.converged and r.d.core.vision_ok:
            break
        if k % 20 == 0:
            r.vision()
        r.step()
    r.gcs.send(_arm(target_system))
    r.step(30)
    assert not r.d.core.commander.armed
    assert r.gcs.take("COMMAND_ACK") == []  # not ours: no answer either
    assert r.d.foreign_ignored >= 1
    r.gcs.send(_arm(1))  # the same command for this system arms
    ack = r.wait_for(r.gcs, "COMMAND_ACK")
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    assert r.d.core.commander.armed


def test_a_broadcast_request_for_information_is_answered(rig):
    r = rig
    r.gcs.send(M.MAVLink_command_long_message(0, 0, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                              M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0,
                                              0, 0))
    ack = r.wait_for(r.gcs, "COMMAND_ACK")
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    assert r.wait_for(r.gcs, "AUTOPILOT_VERSION") is not None


@pytest.mark.parametrize("target_system", [2, 0])
def test_parameter_writes_need_this_system_id(rig, target_system):
    r = rig
    r.gcs.send(M.MAVLink_param_set_message(target_system, 1, b"MPC_XY_P", 9.0,
                                           M.MAV_PARAM_TYPE_REAL32))
    r.step(20)
    assert r.d.core.params["MPC_XY_P"] == pytest.approx(6.0)
    assert r.gcs.take("PARAM_VALUE") == []
    r.gcs.send(M.MAVLink_param_set_message(1, 1, b"MPC_XY_P", 9.0, M.MAV_PARAM_TYPE_REAL32))
    v = r.wait_for(r.gcs, "PARAM_VALUE", lambda m: m.param_id == "MPC_XY_P")
    assert v is not None and r.d.core.params["MPC_XY_P"] == pytest.approx(9.0)


def test_parameter_reads_may_be_broadcast_but_not_for_another_system(rig):
    r = rig
    r.gcs.send(M.MAVLink_param_request_read_message(2, 1, b"MPC_XY_P", -1))
    r.step(20)
    assert r.gcs.take("PARAM_VALUE") == []
    r.gcs.send(M.MAVLink_param_request_read_message(0, 0, b"MPC_XY_P", -1))
    assert r.wait_for(r.gcs, "PARAM_VALUE", lambda m: m.param_id == "MPC_XY_P") is not None


@pytest.mark.parametrize("target_system", [2, 0])
def test_mission_changes_need_this_system_id(rig, target_system):
    r = rig
    r.gcs.send(M.MAVLink_mission_count_message(target_system, 1, 3, 0))
    r.step(30)
    assert r.gcs.take("MISSION_REQUEST_INT") == []
    r.gcs.send(M.MAVLink_mission_clear_all_message(target_system, 1, 0))
    r.step(30)
    assert r.gcs.take("MISSION_ACK") == []
    r.gcs.send(M.MAVLink_mission_count_message(1, 1, 3, 0))
    req = r.wait_for(r.gcs, "MISSION_REQUEST_INT")
    assert req is not None and req.seq == 0


def test_setpoints_for_another_system_are_ignored(rig):
    r = rig
    cmd = r.d.core.commander
    r.companion.send(M.MAVLink_set_position_target_local_ned_message(
        0, 2, 1, M.MAV_FRAME_LOCAL_NED, MASK_POS, 5.0, 0.0, -1.0, 0, 0, 0, 0, 0, 0, 0, 0))
    r.companion.send(M.MAVLink_set_attitude_target_message(
        0, 2, 1, 0b0000_0111, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.5))
    r.step(10)
    assert cmd.offboard_sp is None and cmd.attitude_sp is None
    assert r.d.foreign_ignored == 2
    r.companion.send(M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, MASK_POS, 5.0, 0.0, -1.0, 0, 0, 0, 0, 0, 0, 0, 0))
    r.step(10)
    assert cmd.offboard_sp is not None and cmd.offboard_sp.pos_ned_m == (5.0, 0.0, -1.0)


def test_messages_for_another_system_are_forwarded_to_the_other_link(rig):
    """Routing, as PX4: another vehicle's command reaches the other side, untouched."""
    r = rig
    r.companion.send(M.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))  # a peer there
    r.step(3)
    r.gcs.send(_arm(2))
    fwd = r.wait_for(r.companion, "COMMAND_LONG")
    assert fwd is not None and fwd.target_system == 2
    assert not r.d.core.commander.armed
