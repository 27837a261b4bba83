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


def test_scaled_pressure_streams_each_barometer_sample_once_stamped_with_its_time():
    # GIVEN the core at 1 kHz with a 50 Hz barometer (a new reading every 20th sample), and
    #       two links streaming SCALED_PRESSURE at its default 100 Hz
    from autopilot_shim.flight import SensorInput

    core = FlightCore(ParamStore())
    tel = Telemetry(core)
    streams = {name: StreamSet({mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE: 100.0})
               for name in ("gcs", "onboard")}
    sent: dict[str, list[tuple[int, float]]] = {name: [] for name in streams}
    readings = []
    assert tel.build(mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE, "gcs") is None  # none yet
    for k in range(1, 1011):  # readings for 1 s, then 10 ms for the streams to catch up
        t_us = k * 1000
        new = k % 20 == 0 and k <= 1000
        p_hpa = 1000.0 + 0.001 * k if new else (readings[-1][1] if readings else 1000.0)
        if new:
            readings.append((t_us // 1000, p_hpa))
        core.tick(SensorInput(t_us, (0.0, 0.0, -9.81), (0.0, 0.0, 0.0), (0.2, 0.0, 0.4),
                              False, 0.0, new, p_hpa, 20.0))
        for name, st in streams.items():
            for mid in st.due(t_us):
                m = tel.build(mid, name)
                if m is not None:
                    sent[name].append((int(m.time_boot_ms), float(m.press_abs)))
    # THEN each link gets every reading exactly once, at the reading's own time
    for name in streams:
        assert sent[name] == readings
    assert len(readings) == 50
    # and a one-off request (no link) always answers with the newest reading
    m = tel.build(mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE)
    assert (m.time_boot_ms, m.press_abs) == pytest.approx(readings[-1])
