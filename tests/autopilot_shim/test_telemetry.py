"""Telemetry: stream intervals, the battery, and what each message says."""

import pytest

from autopilot_shim.flight import FlightCore
from autopilot_shim.params import ParamStore
from autopilot_shim.telemetry import Battery, StreamSet, Telemetry
from wire.mav import mavlink

HB = mavlink.MAVLINK_MSG_ID_HEARTBEAT
ATT = mavlink.MAVLINK_MSG_ID_ATTITUDE


def count(streams, msgid, seconds):
    return sum(msgid in streams.due(t * 1000) for t in range(int(seconds * 1000)))


def test_streams_run_at_their_default_rates_and_intervals_can_be_changed():
    s = StreamSet({HB: 1.0, ATT: 20.0})
    assert count(s, ATT, 2.0) == 40
    assert s.set_interval(ATT, 10_000)  # 100 Hz
    assert count(StreamSet({ATT: 20.0}), ATT, 1.0) == 20
    s2 = StreamSet({HB: 1.0, ATT: 20.0})
    s2.set_interval(ATT, 10_000)
    assert count(s2, ATT, 1.0) == 100
    s2.set_interval(ATT, -1)  # stop
    assert count(s2, ATT, 1.0) == 0
    s2.set_interval(ATT, 0)  # back to the default
    assert count(s2, ATT, 1.0) == 20


def test_battery_drains_faster_with_the_motors_running_and_sags_under_load():
    idle, flying = Battery(), Battery()
    for _ in range(600):
        idle.update(0.1, (0.0,) * 4, False)
        flying.update(0.1, (0.63,) * 4, True)
    assert 0.0 < flying.remaining < idle.remaining < 1.0
    assert flying.voltage_v < idle.voltage_v
    assert 15.0 < Battery().voltage_v <= 16.8


def test_global_position_is_home_plus_the_local_offset():
    p = ParamStore()
    tel = Telemetry(FlightCore(p))
    lat, lon, alt = tel.global_of((111.2, 0.0, -10.0))
    assert lat == pytest.approx(p["NAV_HOME_LAT"] + 0.001, abs=1e-5)
    assert lon == pytest.approx(p["NAV_HOME_LON"])
    assert alt == pytest.approx(p["NAV_HOME_ALT"] + 10.0)


def test_autopilot_version_advertises_the_px4_capabilities():
    v = Telemetry(FlightCore(ParamStore())).build(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    for cap in (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
                mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
                mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
                mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED):
        assert v.capabilities & cap


def test_sys_status_reports_prearm_unhealthy_until_attitude_and_position_are_good():
    core = FlightCore(ParamStore())
    st = Telemetry(core).build(mavlink.MAVLINK_MSG_ID_SYS_STATUS)
    pre = mavlink.MAV_SYS_STATUS_PREARM_CHECK
    assert st.onboard_control_sensors_present & pre
    assert not st.onboard_control_sensors_health & pre
