"""gcs_cli.mission against the in-memory vehicle: the mission protocol's messages in order
and the typed outcome of upload, download, clear and start, accepted, refused and silent.

GIVEN a scripted autopilot (and companion) behind an in-memory link
WHEN Mission uploads, downloads, clears or starts a mission
THEN the ground station sends MISSION_COUNT then one MISSION_ITEM_INT per request, or
     MISSION_REQUEST_LIST, MISSION_REQUEST_INT per item and its MISSION_ACK, or
     MISSION_CLEAR_ALL, or MISSION_START; gets a MissionReport (or the items back as
     uploaded); and raises MissionError DENIED with the refusal's name and the vehicle's
     STATUSTEXT, or TIMEOUT after re-sending.
"""

import pytest

from gcs_cli import plan
from gcs_cli.connection import MAV_COMP_ID_VIO, M, Result
from gcs_cli.mission import Mission, MissionError, MissionReport
from gcs_cli.vslam import Vslam
from tests.gcs_cli.fake_link import FakeVehicle, connect


def local_items():
    return [plan.Item(plan.MAV_CMD_NAV_WAYPOINT, plan.MAV_FRAME_LOCAL_NED, 1.0, 0.1, 0.0,
                      float("nan"), n, e, -1.5, True) for n, e in ((0, 0), (2, 0), (2, 1.5))]


def mission_types(link):
    return [t for t in link.sent_types() if t.startswith("MISSION")]


def test_upload_then_download_round_trips_the_items_in_protocol_order():
    v = FakeVehicle()
    conn, link = connect(v)
    items = local_items()
    rep = Mission(conn).upload(items, timeout_s=5.0)
    assert rep == MissionReport("uploaded 3 items to the autopilot", 3)
    assert mission_types(link) == ["MISSION_COUNT"] + ["MISSION_ITEM_INT"] * 3
    sent = link.sent_of("MISSION_ITEM_INT")
    assert [(m.seq, m.current, m.target_component) for m in sent] == [(0, 1, 1), (1, 0, 1),
                                                                      (2, 0, 1)]
    assert (sent[1].x, sent[1].y, sent[1].z) == (20000, 0, -1.5)  # local m * 1e4
    del link.sent[:]
    back = Mission(conn).download(timeout_s=5.0)
    assert mission_types(link) == ["MISSION_REQUEST_LIST", "MISSION_REQUEST_INT",
                                   "MISSION_REQUEST_INT", "MISSION_REQUEST_INT",
                                   "MISSION_ACK"]
    assert [m.seq for m in link.sent_of("MISSION_REQUEST_INT")] == [0, 1, 2]
    assert [(b.x, b.y, b.z, b.param1) for b in back] == [(i.x, i.y, i.z, i.param1)
                                                         for i in items]


def test_upload_refused_names_the_mission_result_and_the_reason():
    v = FakeVehicle()
    v.mission_result = M.MAV_MISSION_UNSUPPORTED
    conn, link = connect(v)
    with pytest.raises(MissionError) as err:
        Mission(conn).upload(local_items(), timeout_s=3.0)
    e = err.value
    assert (e.result, e.message, e.reason) == (
        Result.DENIED, "upload of 3 items refused by the autopilot (UNSUPPORTED)",
        "Mission rejected: item 0 unsupported")
    assert mission_types(link) == ["MISSION_COUNT"]


def test_a_silent_vehicle_times_out_after_resending_mission_count():
    v = FakeVehicle()
    v.silent = True
    conn, link = connect(v)
    with pytest.raises(MissionError) as err:
        Mission(conn).upload(local_items(), timeout_s=2.5)
    assert err.value.result is Result.TIMEOUT
    assert err.value.message == "no answer to MISSION_COUNT from the autopilot"
    assert set(mission_types(link)) == {"MISSION_COUNT"} and len(mission_types(link)) >= 2


def test_clear_and_an_empty_upload():
    v = FakeVehicle()
    v.mission = ["old"]
    conn, link = connect(v)
    assert Mission(conn).clear(timeout_s=3.0) == MissionReport(
        "cleared the mission on the autopilot", 0)
    assert mission_types(link) == ["MISSION_CLEAR_ALL"] and v.mission == []
    assert Mission(conn).upload([], timeout_s=3.0).count == 0


def test_start_commands_mission_start_and_waits_for_auto_mission():
    v = FakeVehicle()
    conn, link = connect(v)
    rep = Mission(conn).start(first=1, timeout_s=3.0)
    assert (rep.summary, rep.mode, rep.count) == (
        "mission started on the autopilot (AUTO.MISSION)", "AUTO.MISSION", -1)
    (cmd,) = link.sent_of("COMMAND_LONG")
    assert (cmd.command, cmd.target_component, cmd.param1) == (M.MAV_CMD_MISSION_START, 1, 1.0)


def test_start_refused():
    v = FakeVehicle()
    v.answers[M.MAV_CMD_MISSION_START] = M.MAV_RESULT_DENIED
    v.reasons[M.MAV_CMD_MISSION_START] = "Mission start denied: no mission"
    conn, _ = connect(v)
    with pytest.raises(MissionError) as err:
        Mission(conn).start(timeout_s=3.0)
    assert (err.value.result, err.value.message, err.value.reason) == (
        Result.DENIED, "mission start on the autopilot refused (DENIED)",
        "Mission start denied: no mission")


def test_the_companions_waypoints_go_to_component_197():
    v = FakeVehicle(companion=True)
    conn, link = connect(v)
    wp = Vslam(conn).waypoints
    assert (wp.component, wp.who) == (MAV_COMP_ID_VIO, "the companion")
    assert wp.upload(local_items(), timeout_s=5.0).summary == "uploaded 3 items to the companion"
    assert {m.target_component for m in link.sent
            if m.get_type().startswith("MISSION")} == {MAV_COMP_ID_VIO}
    assert len(v.companion_mission) == 3 and v.mission == []
    rep = wp.start(timeout_s=3.0)
    assert rep.mode == "OFFBOARD"


def test_no_companion_times_out():
    conn, _ = connect(FakeVehicle(companion=False))
    with pytest.raises(MissionError) as err:
        Mission(conn, MAV_COMP_ID_VIO).clear(timeout_s=1.5)
    assert (err.value.result, err.value.message) == (
        Result.TIMEOUT, "no MISSION_ACK from the companion")
