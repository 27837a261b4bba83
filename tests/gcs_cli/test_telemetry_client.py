"""gcs_cli.telemetry against the in-memory vehicle: status, home, mode, armed, position,
status texts and the companion's values.

GIVEN a scripted autopilot (and companion) behind an in-memory link
WHEN Telemetry is asked for them
THEN it returns typed values from the vehicle's messages, asks for HOME_POSITION with
     MAV_CMD_REQUEST_MESSAGE only when none was received, and raises TelemetryError
     (DENIED, TIMEOUT) or LinkError NO_VEHICLE when the vehicle does not give them.
"""

import pytest

from gcs_cli.connection import LinkError, M, Result
from gcs_cli.telemetry import Home, Telemetry, TelemetryError, VehicleStatus
from tests.gcs_cli.fake_link import HOME, FakeVehicle, connect
from wire.vio import VS_STATE_CODES


def test_status_collects_mode_armed_landed_and_position():
    v = FakeVehicle()
    v.armed, v.pos = True, [1.0, 2.0, -3.0]
    conn, _ = connect(v)
    st = Telemetry(conn).status(timeout_s=1.0)  # no SYS_STATUS: battery and health None
    assert isinstance(st, VehicleStatus)
    assert (st.mode, st.armed, st.landed, st.position_ned_m, st.velocity_ned_mps) == (
        "POSCTL", True, "on ground", (1.0, 2.0, -3.0), (0.0, 0.0, 0.0))
    assert (st.battery, st.health, st.vslam) == (None, None, None)


def test_status_includes_the_companions_vslam_state():
    v = FakeVehicle(companion=True)
    v.vs_state = VS_STATE_CODES["tracking"]
    conn, _ = connect(v)
    st = Telemetry(conn).status(timeout_s=1.0)
    assert st.vslam is not None and st.vslam.state == "tracking"
    assert Telemetry(conn).companion_values()["VS_STATE"].value == VS_STATE_CODES["tracking"]


def test_home_is_requested_once_then_taken_from_the_cache():
    conn, link = connect(FakeVehicle())
    t = Telemetry(conn)
    home = t.home(timeout_s=3.0)
    assert isinstance(home, Home)
    assert home.as_tuple == pytest.approx(HOME) and home.local_ned_m == (0.0, 0.0, 0.0)
    t.home(timeout_s=3.0)
    (req,) = link.sent_of("COMMAND_LONG")
    assert (req.command, req.param1) == (M.MAV_CMD_REQUEST_MESSAGE,
                                         M.MAVLINK_MSG_ID_HOME_POSITION)


def test_a_refused_home_request_is_a_telemetry_error():
    v = FakeVehicle()
    v.answers[M.MAV_CMD_REQUEST_MESSAGE] = M.MAV_RESULT_UNSUPPORTED
    conn, _ = connect(v)
    with pytest.raises(TelemetryError) as err:
        Telemetry(conn).home(timeout_s=2.0)
    assert (err.value.result, err.value.message) == (
        Result.UNSUPPORTED, "HOME_POSITION request refused (UNSUPPORTED)")


def test_mode_armed_position_and_status_texts():
    v = FakeVehicle()
    conn, _ = connect(v)
    t = Telemetry(conn)
    assert (t.mode(1.0), t.armed(1.0)) == ("POSCTL", False)
    assert t.position_ned(1.0) == (0.0, 0.0, 0.0)
    v.text("Preflight Fail: baro", M.MAV_SEVERITY_CRITICAL)
    conn.recv(0.1)
    (st,) = t.status_texts()
    assert (st.severity, st.text, st.component) == (M.MAV_SEVERITY_CRITICAL,
                                                   "Preflight Fail: baro", 1)


def test_no_vehicle_and_no_position():
    conn, _ = connect(FakeVehicle(heartbeat=False))
    with pytest.raises(LinkError) as err:
        Telemetry(conn).status(timeout_s=0.3)
    assert err.value.result is Result.NO_VEHICLE
    with pytest.raises(TelemetryError) as err2:
        Telemetry(conn).position_ned(0.3)
    assert (err2.value.result, err2.value.message) == (Result.TIMEOUT,
                                                      "no LOCAL_POSITION_NED within 0.3 s")
