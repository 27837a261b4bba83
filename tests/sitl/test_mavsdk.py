"""A MAVSDK (4.x native binding) script written for PX4 flies this SITL unchanged.

GIVEN `sitl up --isolated --speed 1` and MAVSDK on the onboard/API link (udpin)
WHEN it reads telemetry and a parameter, sets one, arms, takes off to 1.4 m and lands
THEN every step succeeds, and the sim's ground truth in the tlog shows the climb to
     1.4 m above the arming height and the vehicle back on the ground, disarmed.
"""

import math
import signal

import pytest
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action.action import Action, ActionError
from mavsdk.plugins.param.param import Param
from mavsdk.plugins.telemetry.telemetry import FlightMode, LandedState, Telemetry
from pymavlink import mavutil

from tests.sitl.sitl_up import arm_when_ready, start_up, until


def test_mavsdk_reads_sets_arms_takes_off_and_lands(tmp_path):
    proc, ports = start_up(tmp_path)
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        sdk.add_any_connection(f"udpin://127.0.0.1:{ports.onboard_remote}")
        system = sdk.first_autopilot(20.0)
        assert system is not None
        tel, act, par = Telemetry(system), Action(system), Param(system)
        until(lambda: tel.flight_mode() == FlightMode.POSCTL, 10, "POSCTL")
        assert not tel.armed()
        until(lambda: tel.landed_state() == LandedState.ON_GROUND, 10, "on the ground")
        until(lambda: tel.health().is_armable, 20, "armable health")
        h = tel.health()
        assert h.is_gyrometer_calibration_ok and h.is_accelerometer_calibration_ok
        assert h.is_magnetometer_calibration_ok and h.is_local_position_ok
        assert not h.is_global_position_ok  # no GNSS on this vehicle, as in the paper
        assert par.get_param_float("MPC_REF_W0") == pytest.approx(2.5)
        par.set_param_float("MPC_XY_VEL_P", 5.5)
        assert par.get_param_float("MPC_XY_VEL_P") == pytest.approx(5.5)
        assert par.get_param_int("CA_ROTOR_COUNT") == 4
        arm_when_ready(act, ActionError)
        act.set_takeoff_altitude(1.4)
        act.takeoff()
        until(lambda: tel.position_velocity_ned().position.down_m < -1.35, 20, "1.4 m")
        assert tel.in_air()
        q = tel.attitude_quaternion()
        assert math.isclose(q.w ** 2 + q.x ** 2 + q.y ** 2 + q.z ** 2, 1.0, rel_tol=1e-3)
        act.land()
        until(lambda: not tel.armed(), 30, "landing and auto-disarm")
        assert tel.landed_state() == LandedState.ON_GROUND
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=30)
    # the truth the sim sent to the autopilot, as the autopilot logged it
    log = mavutil.mavlink_connection(str(tmp_path / "flight.tlog"))
    alts = []
    while (msg := log.recv_match(type="HIL_STATE_QUATERNION")) is not None:
        alts.append(msg.alt / 1000.0)
    ground = alts[0]
    assert max(alts) - ground == pytest.approx(1.4, abs=0.15)
    assert alts[-1] - ground < 0.05


def test_mavsdk_offboard_mission_and_return_to_launch(tmp_path):
    from mavsdk.plugins.mission.mission import Mission, MissionItem, MissionPlan
    from mavsdk.plugins.offboard.offboard import Offboard, PositionNedYaw

    proc, ports = start_up(tmp_path)
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        sdk.add_any_connection(f"udpin://127.0.0.1:{ports.onboard_remote}")
        system = sdk.first_autopilot(20.0)
        tel, act = Telemetry(system), Action(system)
        off, mis = Offboard(system), Mission(system)

        def try_arm():
            try:
                act.arm()
                return True
            except ActionError:
                return False

        until(try_arm, 20, "arming")
        act.set_takeoff_altitude(1.4)
        act.takeoff()
        until(lambda: tel.position_velocity_ned().position.down_m < -1.35, 20, "1.4 m")
        # offboard: stream first, then switch; 2 m north and back
        off.set_position_ned(PositionNedYaw(0.0, 0.0, -1.5, 0.0))
        off.start()
        until(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 5, "OFFBOARD")
        off.set_position_ned(PositionNedYaw(2.0, 0.0, -1.5, 0.0))
        until(lambda: tel.position_velocity_ned().position.north_m > 1.9, 15, "2 m north")
        off.set_position_ned(PositionNedYaw(0.0, 0.0, -1.5, 0.0))
        until(lambda: abs(tel.position_velocity_ned().position.north_m) < 0.1, 15, "back")
        off.stop()
        # a four-waypoint mission, downloaded again unchanged, then flown
        home = tel.home()
        items = []
        for n, e in ((1.5, 0.0), (1.5, 1.5), (0.0, 1.5), (0.0, 0.0)):
            lat = home.latitude_deg + math.degrees(n / 6_371_000.0)
            lon = home.longitude_deg + math.degrees(
                e / (6_371_000.0 * math.cos(math.radians(home.latitude_deg))))
            items.append(MissionItem(latitude_deg=lat, longitude_deg=lon,
                                     relative_altitude_m=1.4, is_fly_through=False,
                                     acceptance_radius_m=0.2))
        mis.upload_mission(MissionPlan(items))
        back = mis.download_mission().mission_items
        assert len(back) == 4
        for a, b in zip(items, back, strict=True):
            assert b.latitude_deg == pytest.approx(a.latitude_deg, abs=1e-6)
            assert b.longitude_deg == pytest.approx(a.longitude_deg, abs=1e-6)
            assert b.relative_altitude_m == pytest.approx(a.relative_altitude_m, abs=0.01)
        mis.start_mission()
        until(mis.is_mission_finished, 60, "the mission")
        act.return_to_launch()
        until(lambda: not tel.armed(), 60, "return, landing and auto-disarm")
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=30)
    log = mavutil.mavlink_connection(str(tmp_path / "flight.tlog"))
    north = []
    while (msg := log.recv_match(type="HIL_STATE_QUATERNION")) is not None:
        north.append(msg.lat * 1e-7)
    lat0 = north[0]
    north_m = [math.radians(v - lat0) * 6_371_000.0 for v in north]
    assert max(north_m) == pytest.approx(2.0, abs=0.2)  # the offboard leg, in truth
    assert abs(north_m[-1]) < 0.3  # back home
