"""Geofence: the pure core (table-driven and hypothesis) and the daemon's refusals of
mission items, DO_REPOSITION targets, take-off heights and OFFBOARD position setpoints."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot_shim.geofence import Geofence, GeofenceParams
from autopilot_shim.mission import EARTH_RADIUS_M, MissionItem
from tests.security.rig import Rig
from wire.mav import mavlink

M = mavlink
NAN = math.nan
FENCE = GeofenceParams(max_hor_dist_m=10.0, max_ver_dist_m=5.0)


@pytest.mark.parametrize("home, target, inside", [
    ((0, 0, 0), (3, 4, -2), True),  # 5 m out, 2 m up
    ((0, 0, 0), (6, 8, -2), True),  # exactly on the radius
    ((0, 0, 0), (6, 8.01, -2), False),
    ((0, 0, 0), (0, 0, -5), True),  # exactly at the ceiling
    ((0, 0, 0), (0, 0, -5.01), False),
    ((0, 0, 0), (0, 0, 3), True),  # below home is not fenced (the ground is)
    ((0, 0, 0), (NAN, NAN, -4), True),  # height-only target
    ((0, 0, 0), (NAN, NAN, -6), False),
    ((0, 0, 0), (12, NAN, NAN), False),  # one component known: it alone is out
    ((0, 0, 0), (NAN, NAN, NAN), True),  # "stay where you are"
    ((0, 0, 0), (math.inf, 0, 0), False),
    ((0, 0, 0), (0, 0, -math.inf), False),
    ((20, 0, -1), (25, 0, -5), True),  # about home, not the origin
    ((20, 0, -1), (0, 0, -1), False),
    ((20, 0, -1), (20, 0, -6.5), False),
])
def test_fence_table(home, target, inside):
    got = Geofence(FENCE, home).check(target)
    assert got.inside is inside
    assert (got.reason == "") is inside
    if not inside:
        assert got.reason.startswith("Geofence:")


@given(n=st.floats(-1e4, 1e4), e=st.floats(-1e4, 1e4), d=st.floats(-1e4, 1e4),
       r=st.floats(0.1, 1e3), h=st.floats(0.1, 1e3))
@settings(max_examples=300, deadline=None)
def test_inside_exactly_when_within_both_limits(n, e, d, r, h):
    got = Geofence(GeofenceParams(r, h)).check((n, e, d))
    assert got.inside == (math.hypot(n, e) <= r and -d <= h)


@given(target=st.tuples(*[st.floats(allow_nan=True, allow_infinity=True)] * 3))
@settings(max_examples=200, deadline=None)
def test_zero_limits_turn_the_fence_off(target):
    assert Geofence(GeofenceParams(0.0, 0.0)).check(target).inside


@pytest.mark.parametrize("bad", [-1.0, math.nan, math.inf])
def test_fence_params_must_be_finite_and_not_negative(bad):
    with pytest.raises(ValueError, match="max_hor_dist_m"):
        GeofenceParams(max_hor_dist_m=bad)


# -- daemon -----------------------------------------------------------------------------
@pytest.fixture
def rig():
    r = Rig({"GF_MAX_HOR_DIST": 10.0, "GF_MAX_VER_DIST": 5.0})
    yield r
    r.close()


def _global(n_m: float, e_m: float, lat0=47.397742, lon0=8.545594) -> tuple[int, int]:
    lat = lat0 + math.degrees(n_m / EARTH_RADIUS_M)
    lon = lon0 + math.degrees(e_m / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return int(round(lat * 1e7)), int(round(lon * 1e7))


def _item(seq, cmd, x=0, y=0, z=0.0, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
    return MissionItem(seq, frame, cmd, 0, 1, 0.0, 0.0, 0.0, NAN, x, y, z)


def _upload(r, items):
    r.gcs.send(M.MAVLink_mission_count_message(1, 1, len(items), 0))
    for it in items:
        req = r.wait_for(r.gcs, "MISSION_REQUEST_INT", lambda m, s=it.seq: m.seq == s)
        if req is None:
            break
        r.gcs.send(it.to_msg(1, 1))
        ack = r.gcs.take("MISSION_ACK")
        if ack:
            return ack[0]
    return r.wait_for(r.gcs, "MISSION_ACK")


def test_a_mission_with_a_waypoint_outside_is_refused_and_one_inside_accepted(rig):
    r = rig
    inside = [_item(0, M.MAV_CMD_NAV_TAKEOFF, z=2.0),
              _item(1, M.MAV_CMD_NAV_WAYPOINT, *_global(6.0, 6.0), z=4.0),
              _item(2, M.MAV_CMD_NAV_WAYPOINT, 80_000, -50_000, -3.0, M.MAV_FRAME_LOCAL_NED),
              _item(3, M.MAV_CMD_NAV_LAND)]
    ack = _upload(r, inside)
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
    assert len(r.d.core.commander.mission) == 4
    far = inside[:1] + [_item(1, M.MAV_CMD_NAV_WAYPOINT, *_global(9.0, 9.0), z=4.0)]
    ack = _upload(r, far)
    assert ack is not None and ack.type == M.MAV_MISSION_DENIED
    text = r.wait_for(r.gcs, "STATUSTEXT", lambda m: "Geofence" in m.text)
    assert text is not None and "item 1" in text.text
    assert len(r.d.core.commander.mission) == 4  # the old mission stays
    high = [_item(0, M.MAV_CMD_NAV_TAKEOFF, z=6.0)]
    ack = _upload(r, high)
    assert ack is not None and ack.type == M.MAV_MISSION_DENIED


def test_reposition_takeoff_and_setpoints_outside_are_refused(rig):
    r = rig
    r.fly()
    cmd = r.d.core.commander
    # DO_REPOSITION outside: DENIED with the reason
    lat, lon = _global(30.0, 0.0)
    r.gcs.send(M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_GLOBAL_INT,
                                             M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, NAN,
                                             lat, lon, 490.0))
    ack = r.wait_for(r.gcs, "COMMAND_ACK", lambda m: m.command == M.MAV_CMD_DO_REPOSITION)
    assert ack is not None and ack.result == M.MAV_RESULT_DENIED
    text = r.wait_for(r.gcs, "STATUSTEXT", lambda m: "Reposition denied" in m.text)
    assert text is not None and "Geofence" in text.text
    # inside: accepted
    lat, lon = _global(3.0, 0.0)
    r.gcs.send(M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_GLOBAL_INT,
                                             M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, NAN,
                                             lat, lon, 490.0))
    ack = r.wait_for(r.gcs, "COMMAND_ACK", lambda m: m.command == M.MAV_CMD_DO_REPOSITION)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    assert cmd.pos_cmd_ned_m[0] == pytest.approx(3.0, abs=0.01)
    # take-off above the ceiling: DENIED
    r.gcs.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, NAN,
                                              NAN, NAN, 488.0 + 8.0))
    ack = r.wait_for(r.gcs, "COMMAND_ACK", lambda m: m.command == M.MAV_CMD_NAV_TAKEOFF)
    assert ack is not None and ack.result == M.MAV_RESULT_DENIED
    # OFFBOARD position setpoints: outside ignored and counted, inside taken
    mask = 0b0000_1111_1111_1000  # position only
    good = M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask, 2.0, 1.0, -2.0, 0, 0, 0, 0, 0, 0, 0, 0)
    r.companion.send(good)
    r.step(3)
    assert cmd.offboard_sp is not None and cmd.offboard_sp.pos_ned_m == (2.0, 1.0, -2.0)
    for x, z in ((11.0, -2.0), (2.0, -5.5), (-8.0, -1.0)):  # out: radius, height, radius
        r.companion.send(M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask, x, 8.0 if x == -8.0 else 0.0, z,
            0, 0, 0, 0, 0, 0, 0, 0))
    r.step(3)
    assert r.d.geofence_rejected == 3
    assert cmd.offboard_sp.pos_ned_m == (2.0, 1.0, -2.0)  # the last good one stays
    texts = []
    for _ in range(400):
        texts += [m.text for m in r.gcs.take("STATUSTEXT") if "setpoint ignored" in m.text]
        r.step()
    assert len(texts) == 1  # rate-limited: one for the three


def test_a_mission_uploaded_inside_is_refused_at_start_when_home_moved_away(rig):
    """The fence is about home, which is set at arming: a mission checked against the
    origin at upload is checked again at start."""
    r = rig
    items = [_item(0, M.MAV_CMD_NAV_TAKEOFF, z=2.0),
             _item(1, M.MAV_CMD_NAV_WAYPOINT, 90_000, 0, -2.0, M.MAV_FRAME_LOCAL_NED)]
    assert _upload(r, items).type == M.MAV_MISSION_ACCEPTED
    for k in range(3000):  # align and arm 5 m away from the origin
        if r.d.core.att.converged and r.d.core.vision_ok:
            break
        if k % 20 == 0:
            r.vision((-5.0, 0.0, 0.0))
        r.step()
    for _ in range(100):
        r.vision((-5.0, 0.0, 0.0))
        r.step(20)
    r.gcs.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0,
                                              0, 0, 0, 0, 0))
    ack = r.wait_for(r.gcs, "COMMAND_ACK")
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    assert r.d.core.commander.home_ned_m[0] == pytest.approx(-5.0, abs=0.3)
    r.gcs.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0,
                                              0, 0, 0))
    ack = r.wait_for(r.gcs, "COMMAND_ACK", lambda m: m.command == M.MAV_CMD_MISSION_START)
    assert ack is not None and ack.result == M.MAV_RESULT_DENIED
    assert r.d.core.commander.landed
