"""MAVSDK missions with speed, hold, yaw, acceptance radius, camera and gimbal items.

GIVEN `sitl up --isolated --speed 1` and MAVSDK (4.x) on the onboard/API link
WHEN it uploads a mission with a VTOL transition, then one whose items set speeds
     (1.0 m/s after A, 2.0 m/s after B), a fly-through B with a 0.5 m acceptance radius,
     at C a 90 deg yaw, a loiter time, a photo and a gimbal pitch, downloads it, flies it,
     then sets 0.8 m/s with Action.set_current_speed (DO_CHANGE_SPEED as a command), goes
     to E and lands
THEN the first upload is refused as unsupported, with the reason as a STATUSTEXT; the
     second is accepted and its download gives back the same mission items; and the sim's
     ground truth (in the autopilot's tlog) shows each leg flown at its commanded
     horizontal speed in its middle third, B passed without stopping and taken inside its
     acceptance radius, and the vehicle held at C, facing east, for the hold and loiter.
"""

import math
import signal
import time

import pytest
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action.action import Action, ActionError
from mavsdk.plugins.mission.mission import (
    Mission,
    MissionError,
    MissionItem,
    MissionPlan,
    MissionResult,
)
from mavsdk.plugins.telemetry.telemetry import Telemetry
from pymavlink import mavutil

from tests.sitl.sitl_up import arm_when_ready, start_up, until

R_EARTH_M = 6_371_000.0
ALT_M = 1.4
A, B, C, D = (0.0, 0.0), (4.0, 0.0), (10.0, 0.0), (10.0, 3.0)  # north, east [m] from home
E = (4.0, 3.0)  # the go-to after the mission
SPEED_AB_MPS, SPEED_BC_MPS, SPEED_DE_MPS = 1.0, 2.0, 0.8
B_ACCEPT_M = 0.5
C_HOLD_S = 0.5 + 2.0  # MAVSDK's hold for a stop waypoint + the loiter time (NAV_DELAY)
SPEED_TOL = 0.15  # flown within 15 % of commanded, sample by sample, in a leg's middle third


def latlon(home, north_m, east_m):
    lat = home.latitude_deg + math.degrees(north_m / R_EARTH_M)
    lon = home.longitude_deg + math.degrees(
        east_m / (R_EARTH_M * math.cos(math.radians(home.latitude_deg))))
    return lat, lon


def mission_item(home, ne, **kw):
    """A MAVSDK MissionItem at ``ne`` (north, east [m] from home), ALT_M above home."""
    nan = float("nan")
    lat, lon = latlon(home, *ne)
    args = dict(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=ALT_M,
                speed_m_s=nan, is_fly_through=False, gimbal_pitch_deg=nan, gimbal_yaw_deg=nan,
                camera_action=MissionItem.CameraAction.NONE, loiter_time_s=nan,
                camera_photo_interval_s=0.0, acceptance_radius_m=0.2, yaw_deg=nan,
                camera_photo_distance_m=nan, vehicle_action=MissionItem.VehicleAction.NONE)
    args.update(kw)
    return MissionItem(**args)


def plan(home):
    """A speed after A and after B, fly-through B, yaw, loiter, photo and gimbal at C."""
    return [mission_item(home, A, speed_m_s=SPEED_AB_MPS),
            mission_item(home, B, speed_m_s=SPEED_BC_MPS, is_fly_through=True,
                         acceptance_radius_m=B_ACCEPT_M),
            mission_item(home, C, yaw_deg=90.0, loiter_time_s=2.0, gimbal_pitch_deg=-90.0,
                         gimbal_yaw_deg=0.0, camera_action=MissionItem.CameraAction.TAKE_PHOTO),
            mission_item(home, D, acceptance_radius_m=0.3)]


def upload(mis, items):
    """Mission.upload_mission, again while MAVSDK is still closing a refused transfer."""
    deadline = time.monotonic() + 10.0
    while True:
        try:
            mis.upload_mission(MissionPlan(items))
            return
        except MissionError as exc:
            if exc.result != MissionResult.BUSY or time.monotonic() > deadline:
                raise
        time.sleep(0.1)


FIELDS = ("latitude_deg", "longitude_deg", "relative_altitude_m", "speed_m_s",
          "is_fly_through", "gimbal_pitch_deg", "gimbal_yaw_deg", "camera_action",
          "loiter_time_s", "acceptance_radius_m", "yaw_deg")


def assert_same_items(sent, back):
    assert len(back) == len(sent)
    for i, (a, b) in enumerate(zip(sent, back, strict=True)):
        for f in FIELDS:
            va, vb = getattr(a, f), getattr(b, f)
            if isinstance(va, float):
                tol = 1e-7 if f.endswith("_deg") and "itude" in f else 1e-4
                assert vb == pytest.approx(va, abs=tol, nan_ok=True), (i, f, va, vb)
            else:
                assert vb == va, (i, f, va, vb)


def read_tlog(path):
    """Truth samples (t [s], north [m], east [m], horizontal speed [m/s], yaw [rad]) and
    the MISSION_ITEM_REACHED seqs with their time [s], from the autopilot's tlog."""
    log = mavutil.mavlink_connection(str(path))
    truth, reached, origin = [], [], None
    while (m := log.recv_match(type=["HIL_STATE_QUATERNION", "MISSION_ITEM_REACHED"])
           ) is not None:
        t = m._timestamp
        if m.get_type() == "MISSION_ITEM_REACHED":
            reached.append((t, m.seq))
            continue
        lat, lon = m.lat * 1e-7, m.lon * 1e-7
        if origin is None:
            origin = (lat, lon)
        n = math.radians(lat - origin[0]) * R_EARTH_M
        e = math.radians(lon - origin[1]) * R_EARTH_M * math.cos(math.radians(origin[0]))
        w, x, y, z = m.attitude_quaternion
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        truth.append((t, n, e, math.hypot(m.vx, m.vy) / 100.0, yaw))
    return truth, reached


def test_mavsdk_mission_speeds_hold_yaw_acceptance_and_camera_items(tmp_path):
    proc, ports = start_up(tmp_path)
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    system = tel = act = mis = None
    try:
        sdk.add_any_connection(f"udpin://127.0.0.1:{ports.onboard_remote}")
        system = sdk.first_autopilot(20.0)
        assert system is not None
        tel, act, mis = Telemetry(system), Action(system), Mission(system)
        until(lambda: tel.health().is_armable, 30, "armable health")
        until(lambda: abs(tel.home().latitude_deg) > 1e-3, 10, "the home position")
        home = tel.home()
        # an item this vehicle cannot fly: refused, with the reason as a STATUSTEXT
        vtol = [mission_item(home, A),
                mission_item(home, B, vehicle_action=MissionItem.VehicleAction.TRANSITION_TO_FW)]
        with pytest.raises(MissionError) as refused:
            mis.upload_mission(MissionPlan(vtol))
        assert refused.value.result == MissionResult.UNSUPPORTED
        until(lambda: "item 2: DO_VTOL_TRANSITION unsupported" in tel.status_text().text, 5,
              "the reason of the refusal")
        items = plan(home)
        upload(mis, items)  # raises MissionError if refused
        assert_same_items(items, mis.download_mission().mission_items)
        # MAVSDK's download leaves the gimbal-configure items out of its progress index, so
        # that its is_mission_finished would say so two items early: upload it again
        upload(mis, items)
        arm_when_ready(act, ActionError)
        act.set_takeoff_altitude(ALT_M)
        act.takeoff()
        until(lambda: tel.position_velocity_ned().position.down_m < -ALT_M + 0.05, 20,
              "the take-off height")
        mis.start_mission()
        until(mis.is_mission_finished, 90, "the mission")
        # DO_CHANGE_SPEED as a command (MAVSDK: COMMAND_LONG), then a go-to (reposition)
        act.set_current_speed(SPEED_DE_MPS)
        lat, lon = latlon(home, *E)
        act.goto_location(lat, lon, home.absolute_altitude_m + ALT_M, float("nan"))

        def at_e():
            p = tel.position_velocity_ned().position
            return math.hypot(p.north_m - E[0], p.east_m - E[1]) < 0.2

        until(at_e, 60, "the go-to point E")
        act.land()
        until(lambda: not tel.armed(), 30, "landing and auto-disarm")
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=30)
        # the plugins and the System before the Mavsdk instance (else MAVSDK aborts)
        system = tel = act = mis = None
        sdk = None
    truth, reached = read_tlog(tmp_path / "flight.tlog")
    # the uploaded items: A, speed 1.0, B, speed 2.0, C, gimbal configure + pitch/yaw,
    # delay, photo, D, gimbal release; every one reported reached, in order
    seqs = [s for _, s in reached]
    assert seqs[-11:] == list(range(11))
    t_reached = {s: t for t, s in reached[-11:]}

    def leg_speeds(start, end, t0, t1):
        """Horizontal speeds [m/s] flown in the middle third of the leg start -> end."""
        (n0, e0), (n1, e1) = start, end
        length = math.hypot(n1 - n0, e1 - e0)
        out = []
        for t, n, e, v, _ in truth:
            s = ((n - n0) * (n1 - n0) + (e - e0) * (e1 - e0)) / length
            if t0 <= t <= t1 and length / 3 <= s <= 2 * length / 3:
                out.append(v)
        return out

    flown = {}
    for (start, end, t0, t1), v_cmd in (
            ((A, B, t_reached[1], t_reached[2]), SPEED_AB_MPS),
            ((B, C, t_reached[3], t_reached[4]), SPEED_BC_MPS),
            ((D, E, t_reached[10], math.inf), SPEED_DE_MPS)):
        v = leg_speeds(start, end, t0, t1)
        assert len(v) > 20, "too few truth samples in the leg's middle third"
        flown[v_cmd] = (round(min(v), 3), round(sum(v) / len(v), 3), round(max(v), 3))
        print(f"commanded {v_cmd} m/s: flown (min, mean, max) {flown[v_cmd]} m/s")
        assert all(abs(x - v_cmd) <= SPEED_TOL * v_cmd for x in v), (v_cmd, flown[v_cmd])
        assert sum(v) / len(v) == pytest.approx(v_cmd, rel=0.05)
    # B: flown through (no stop), taken inside its acceptance radius, not the default's
    near_b = [(math.hypot(n - B[0], e - B[1]), v) for t, n, e, v, _ in truth
              if t_reached[1] < t <= t_reached[4]]  # from A to C
    closest_m = min(d for d, _ in near_b)
    speed_at_b = min(v for d, v in near_b if d <= B_ACCEPT_M)
    at_reached = min(truth, key=lambda s: abs(s[0] - t_reached[2]))
    d_reached = math.hypot(at_reached[1] - B[0], at_reached[2] - B[1])
    print(f"B: closest {closest_m:.2f} m, taken at {d_reached:.2f} m, "
          f"slowest inside its radius {speed_at_b:.2f} m/s")
    assert speed_at_b > 0.7 * SPEED_AB_MPS
    assert 0.25 <= d_reached <= B_ACCEPT_M + 0.1
    # C: held there (hold + loiter, from entering its acceptance radius) facing east
    at_c = [(t, yaw) for t, n, e, v, yaw in truth
            if math.hypot(n - C[0], e - C[1]) < 0.25 and t_reached[3] < t <= t_reached[9]]
    dwell_s = at_c[-1][0] - at_c[0][0]
    print(f"C: within 0.25 m for {dwell_s:.2f} s (hold + loiter {C_HOLD_S} s), "
          f"yaw at the end {math.degrees(at_c[-1][1]):.1f} deg")
    assert C_HOLD_S <= dwell_s <= C_HOLD_S + 2.0
    assert math.degrees(at_c[-1][1]) == pytest.approx(90.0, abs=12.0)
