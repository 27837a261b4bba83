"""Mission protocol and mission execution."""

import math

import pytest

from autopilot_shim.commander import (
    AutoSubMode,
    Commander,
    CommanderParams,
    EstimateStatus,
    MainMode,
    Result,
)
from autopilot_shim.mission import MissionItem, MissionServer, check_item, to_targets
from wire.mav import mavlink as M

HOME = (47.397742, 8.545594, 488.0)
GCS = (255, 190)


def wp(seq, n_m, e_m, alt_m, cmd=M.MAV_CMD_NAV_WAYPOINT, hold=0.0,
       frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
    lat = HOME[0] + math.degrees(n_m / 6_371_000.0)
    lon = HOME[1] + math.degrees(e_m / (6_371_000.0 * math.cos(math.radians(HOME[0]))))
    return MissionItem(seq, frame, cmd, 0, 1, hold, 0.0, 0.0, math.nan,
                       int(round(lat * 1e7)), int(round(lon * 1e7)), alt_m)


def mission4():
    return [wp(0, 0, 0, 1.4, M.MAV_CMD_NAV_TAKEOFF), wp(1, 2, 0, 1.4, hold=1.0),
            wp(2, 2, 2, 1.4), wp(3, 0, 0, 0.0, M.MAV_CMD_NAV_LAND)]


def upload(srv, items):
    out = srv.on_count(len(items), M.MAV_MISSION_TYPE_MISSION, GCS, 0.0)
    for it in items:
        assert out[0].get_type() == "MISSION_REQUEST_INT" and out[0].seq == it.seq
        out = srv.on_item_int(it, GCS, 0.0)
    return out


def test_upload_then_download_gives_the_same_items():
    srv = MissionServer(1, 1)
    out = upload(srv, mission4())
    assert out[0].get_type() == "MISSION_ACK" and out[0].type == M.MAV_MISSION_ACCEPTED
    (count,) = srv.on_request_list(M.MAV_MISSION_TYPE_MISSION, GCS)
    assert count.count == 4
    back = [MissionItem.from_msg(srv.on_request_int(i, 0, GCS)[0]) for i in range(4)]
    assert [(b.command, b.x, b.y, b.z) for b in back] == [
        (a.command, a.x, a.y, a.z) for a in mission4()]


def test_out_of_order_item_is_re_requested_and_timeouts_retry_then_cancel():
    srv = MissionServer(1, 1)
    items = mission4()
    srv.on_count(4, 0, GCS, 0.0)
    out = srv.on_item_int(items[1], GCS, 0.1)  # skipped item 0
    assert out[0].get_type() == "MISSION_REQUEST_INT" and out[0].seq == 0
    assert srv.update(0.3) == []
    assert srv.update(0.6)[0].seq == 0  # re-request after the timeout
    # the GCS stays silent: a few more re-requests (at most 10 in this test's 10 s), then
    # the upload is cancelled with one MISSION_ACK to the GCS, and nothing after it
    sent = [m for k in range(20) for m in srv.update(1.0 + 0.5 * k)]
    kinds = [m.get_type() for m in sent]
    assert "MISSION_ACK" in kinds, kinds
    cut = kinds.index("MISSION_ACK")
    assert 1 <= cut <= 10 and kinds[:cut] == ["MISSION_REQUEST_INT"] * cut, kinds
    assert all(m.seq == 0 for m in sent[:cut])
    (ack,) = sent[cut:]
    assert ack.type == M.MAV_MISSION_OPERATION_CANCELLED
    assert (ack.target_system, ack.target_component) == GCS
    assert ack.mission_type == M.MAV_MISSION_TYPE_MISSION
    assert srv.items == []  # nothing half-stored
    assert srv.update(30.0) == []  # cancelled: no more requests


def test_unsupported_items_and_float_requests_are_refused():
    assert check_item(wp(0, 0, 0, 1.0, cmd=M.MAV_CMD_DO_SET_SERVO)) == M.MAV_MISSION_UNSUPPORTED
    bad_frame = wp(0, 0, 0, 1.0, frame=M.MAV_FRAME_BODY_FRD)
    assert check_item(bad_frame) == M.MAV_MISSION_UNSUPPORTED_FRAME
    srv = MissionServer(1, 1)
    (ack,) = srv.on_request_float(GCS)
    assert ack.type == M.MAV_MISSION_UNSUPPORTED
    srv.on_count(1, 0, GCS, 0.0)
    (ack,) = srv.on_item_int(wp(0, 0, 0, float("nan")), GCS, 0.0)
    assert ack.type == M.MAV_MISSION_INVALID_PARAM7


def test_clear_and_set_current():
    srv = MissionServer(1, 1)
    upload(srv, mission4())
    assert srv.set_current(2)[0].seq == 2
    srv.on_clear_all(0, GCS)
    assert srv.items == [] and srv.on_request_list(0, GCS)[0].count == 0


def test_items_become_local_ned_legs():
    legs = to_targets(mission4(), HOME, 0.2)
    assert [lg.kind for lg in legs] == ["takeoff", "waypoint", "waypoint", "land"]
    assert legs[1].target_ned_m == pytest.approx((2.0, 0.0, -1.4), abs=0.02)
    assert legs[2].target_ned_m == pytest.approx((2.0, 2.0, -1.4), abs=0.02)
    assert legs[1].hold_s == 1.0 and legs[1].acceptance_m == 0.2


def est(p, att=True):
    return EstimateStatus(attitude_ok=att, position_ok=True, pos_ned_m=p,
                          vel_ned_mps=(0.0, 0.0, 0.0), yaw_rad=0.0)


def test_mission_flies_its_legs_in_order_holds_then_lands():
    c = Commander(CommanderParams(acceptance_m=0.2))
    assert c.start_mission(est((0, 0, 0))).result == Result.DENIED  # no mission
    c.mission = to_targets(mission4(), HOME, 0.2)
    assert c.start_mission(est((0, 0, 0))).result == Result.DENIED  # disarmed
    c.arm(est((0.0, 0.0, 0.0)))
    assert c.start_mission(est((0, 0, 0))).ok
    assert (c.main_mode, c.sub_mode) == (MainMode.AUTO, AutoSubMode.MISSION)
    assert c.pos_cmd_ned_m[2] == pytest.approx(-1.4, abs=0.01)
    # fly perfectly: the vehicle is wherever it is commanded
    visited = []
    for _ in range(3000):
        here = c.pos_cmd_ned_m
        c.update(0.001, est(here), here)
        if not visited or visited[-1] != here:
            visited.append(here)
        if c.sub_mode == AutoSubMode.LAND:
            break
    assert c.reached == [0, 1, 2, 3]
    assert visited[1][:2] == pytest.approx((2.0, 0.0), abs=0.02)
    assert visited[2][:2] == pytest.approx((2.0, 2.0), abs=0.02)
    assert c.sub_mode == AutoSubMode.LAND
