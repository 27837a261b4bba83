"""Commander: pre-arm checks, take-off command, landing detection and auto-disarm."""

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


def est(att=True, pos=True, p=(0.0, 0.0, -0.1), v=(0.0, 0.0, 0.0), t_usec=0):
    return EstimateStatus(attitude_ok=att, position_ok=pos, pos_ned_m=p, vel_ned_mps=v,
                          yaw_rad=0.3, time_usec=t_usec)


@pytest.mark.parametrize("att, pos, result, words", [
    (False, True, Result.DENIED, "attitude"),
    (True, False, Result.DENIED, "position"),
    (True, True, Result.ACCEPTED, ""),
])
def test_arming_runs_the_pre_arm_checks(att, pos, result, words):
    c = Commander(CommanderParams())
    out = c.arm(est(att, pos))
    assert out.result == result
    assert words in out.text
    assert c.armed == (result == Result.ACCEPTED)


def test_takeoff_commands_the_takeoff_height_above_the_arming_point():
    c = Commander(CommanderParams(takeoff_alt_m=1.4))
    assert c.takeoff(est()).result == Result.DENIED  # disarmed
    c.arm(est(p=(0.2, -0.1, -0.1)))
    assert c.takeoff(est(p=(0.2, -0.1, -0.1))).ok
    assert c.pos_cmd_ned_m == pytest.approx((0.2, -0.1, -1.5))
    assert c.yaw_sp_rad == pytest.approx(0.3)
    assert (c.main_mode, c.sub_mode) == (MainMode.AUTO, AutoSubMode.TAKEOFF)
    assert c.custom_mode == (4 << 16) | (2 << 24)
    c.update(0.001, est(p=(0.2, -0.1, -1.45)), (0.2, -0.1, -1.45))
    assert c.sub_mode == AutoSubMode.LOITER


def test_takeoff_with_nan_altitude_uses_the_parameter_and_refuses_silly_heights():
    c = Commander(CommanderParams(takeoff_alt_m=2.0))
    c.arm(est())
    assert c.takeoff(est(), 500.0).result == Result.DENIED
    assert c.takeoff(est(), math.nan).ok
    assert c.pos_cmd_ned_m[2] == pytest.approx(-2.1)


def test_landing_descends_then_detects_touchdown_and_disarms():
    c = Commander(CommanderParams(land_speed_mps=0.5, disarm_after_land_s=2.0))
    c.arm(est())
    c.takeoff(est())
    assert c.disarm().result == Result.DENIED  # in flight
    assert c.land().ok
    ref_z = -1.4
    c.update(0.001, est(p=(0, 0, -1.4), v=(0, 0, 0.5)), (0, 0, ref_z))
    assert c.pos_cmd_ned_m[2] > ref_z  # commanded below the reference: descending
    assert not c.landed
    # On the ground: no vertical speed near the arming height.
    for _ in range(600):
        c.update(0.001, est(p=(0, 0, -0.1)), (0, 0, 0.2))
    assert c.landed and c.armed and not c.controller_active
    for _ in range(2100):
        c.update(0.001, est(p=(0, 0, -0.1)), (0, 0, 0.2))
    assert not c.armed
    assert "Disarmed after landing" in c.events


def test_forced_disarm_in_flight_is_allowed():
    c = Commander(CommanderParams())
    c.arm(est())
    c.takeoff(est())
    assert c.disarm(force=True).ok
    assert not c.armed


from autopilot_shim.commander import OffboardSetpoint  # noqa: E402

NAN = float("nan")


def flying():
    c = Commander(CommanderParams(offboard_loss_s=1.0, offboard_land_s=5.0, rtl_alt_m=3.0))
    c.arm(est())
    c.takeoff(est())
    c.update(0.001, est(p=(0, 0, -1.5)), (0, 0, -1.5))
    return c


def stream(c, t0_us, n, pos=(2.0, 0.0, -1.5), every_us=50_000):
    """``n`` setpoints from ``t0_us`` on; returns the time of the last [us]."""
    t = t0_us
    for k in range(n):
        t = t0_us + k * every_us
        c.offboard_input(OffboardSetpoint(t, pos, (NAN, NAN, NAN), NAN, NAN))
    return t


def test_offboard_is_refused_without_a_setpoint_stream_and_accepted_with_one():
    c = flying()
    out = c.set_mode(MainMode.OFFBOARD, 0, est(p=(0, 0, -1.5), t_usec=5_000_000))
    assert out.result == Result.DENIED and "setpoint" in out.text
    t = stream(c, 5_000_000, 5)
    assert c.set_mode(MainMode.OFFBOARD, 0, est(p=(0, 0, -1.5), t_usec=t)).ok
    c.update(0.001, est(p=(0, 0, -1.5), t_usec=t), (0, 0, -1.5))
    assert c.pos_cmd_ned_m == pytest.approx((2.0, 0.0, -1.5))


def test_offboard_is_refused_once_the_stream_is_older_than_the_loss_time():
    c = flying()
    t = stream(c, 5_000_000, 5)
    late = t + 1_000_001  # COM_OF_LOSS_T = 1 s
    out = c.set_mode(MainMode.OFFBOARD, 0, est(p=(0, 0, -1.5), t_usec=late))
    assert out.result == Result.DENIED and "setpoint" in out.text
    assert c.set_mode(MainMode.OFFBOARD, 0, est(p=(0, 0, -1.5), t_usec=late - 1)).ok


def test_offboard_loss_fails_safe_to_hold_then_lands():
    c = flying()
    t = stream(c, 5_000_000, 5)
    c.set_mode(MainMode.OFFBOARD, 0, est(p=(0, 0, -1.5), t_usec=t))
    here = (1.0, 0.2, -1.5)
    t += 1_500_000  # the stream stopped 1.5 s ago
    c.update(0.001, est(p=here, t_usec=t), here)
    assert (c.main_mode, c.sub_mode) == (MainMode.AUTO, AutoSubMode.LOITER)
    assert "Offboard lost: holding position" in c.events
    for _ in range(5100):
        t += 1000
        c.update(0.001, est(p=here, t_usec=t), here)
    assert c.sub_mode == AutoSubMode.LAND


def test_velocity_setpoints_move_the_command_at_that_speed():
    c = flying()
    t = 5_000_000
    for _ in range(3):
        t += 50_000
        c.offboard_input(OffboardSetpoint(t, (NAN, NAN, NAN), (1.0, 0.0, NAN), NAN, 0.5))
    c.set_mode(MainMode.OFFBOARD, 0, est(p=(0, 0, -1.5), t_usec=t))
    for _ in range(500):
        c.update(0.001, est(p=(0, 0, -1.5), t_usec=t), (0, 0, -1.5))
    assert c.pos_cmd_ned_m[0] == pytest.approx(0.5, abs=1e-6)
    assert c.yaw_sp_rad == pytest.approx(0.3 + 0.25, abs=1e-6)


def test_rtl_climbs_returns_home_and_lands():
    c = flying()
    far = (4.0, -3.0, -1.5)
    c.hold(far)
    assert c.rtl(est(p=far)).ok
    assert c.pos_cmd_ned_m == pytest.approx((4.0, -3.0, -3.1))  # 3 m above home
    up = (4.0, -3.0, -3.1)
    c.update(0.001, est(p=up), up)
    assert c.pos_cmd_ned_m == pytest.approx((0.0, 0.0, -3.1))
    home = (0.0, 0.0, -3.1)
    c.update(0.001, est(p=home), home)
    # PX4: the descent is RTL's land stage; the mode stays AUTO.RTL until the disarm
    assert (c.main_mode, c.sub_mode) == (MainMode.AUTO, AutoSubMode.RTL) and c.landing
    c.update(0.001, est(p=home), home)
    assert c.pos_cmd_ned_m[2] > home[2] + 0.1  # the command leads the vehicle down
    ground = (0.0, 0.0, 0.0)
    for _ in range(3000):  # on the ground, not descending: touchdown, then the disarm
        c.update(0.001, est(p=ground), ground)
        if not c.armed:
            break
    assert c.landed and not c.armed
    assert "Landing" in c.events and "Landing detected" in c.events


@pytest.mark.parametrize("main, sub, result", [
    (MainMode.AUTO, AutoSubMode.MISSION, Result.DENIED),
    (MainMode.MANUAL, 0, Result.UNSUPPORTED),
    (99, 0, Result.DENIED),
    (MainMode.AUTO, AutoSubMode.LOITER, Result.ACCEPTED),
    (MainMode.POSCTL, 0, Result.ACCEPTED),
])
def test_set_mode_results(main, sub, result):
    assert flying().set_mode(main, sub, est(p=(0, 0, -1.5))).result == result


from autopilot_shim.commander import AttitudeTarget  # noqa: E402


def test_attitude_targets_fly_offboard_until_a_position_setpoint_is_newer():
    c = flying()
    q = (0.9962, 0.0872, 0.0, 0.0)
    t = 5_000_000
    for k in range(3):
        t = 5_000_000 + k * 50_000
        c.attitude_input(AttitudeTarget(t, q, 0.45))
    assert c.set_mode(MainMode.OFFBOARD, 0, est(p=(0, 0, -1.5), t_usec=t)).ok
    c.update(0.001, est(p=(0, 0, -1.5), t_usec=t), (0, 0, -1.5))
    got = c.attitude_target()
    assert got is not None and got.q_wxyz == q and got.thrust_norm == 0.45
    t += 50_000
    c.offboard_input(OffboardSetpoint(t, (1.0, 0.0, -1.5), (NAN, NAN, NAN), NAN, NAN))
    assert c.attitude_target() is None  # back to position control


def still(t_usec, new_mag_baro=False):
    """One IMU sample of a level vehicle at rest."""
    from autopilot_shim.flight import SensorInput

    return SensorInput(t_usec, (0.0, 0.0, -9.80665), (0.0, 0.0, 0.0), (0.21, 0.0, 0.43),
                       new_mag_baro, 0.0, new_mag_baro)


def airborne_core():
    """A flight core aligned on the ground for 2.5 s, armed and taking off; (core, time)."""
    from autopilot_shim.flight import FlightCore
    from autopilot_shim.params import ParamStore

    core = FlightCore(ParamStore())
    t = 0
    for _ in range(2500):
        t += 1000
        core.tick(still(t, True))
        if t % 100_000 == 0:
            core.position_input(t, (0.0, 0.0, -0.1), 0)
    assert core.commander.arm(core.status()).ok and core.commander.takeoff(core.status()).ok
    return core, t


def test_flight_core_passes_an_attitude_target_straight_to_the_attitude_loop():
    from autopilot_shim.flight import max_thrust_n

    core, t = airborne_core()
    cmd = core.commander
    q = (0.9962, 0.0, 0.0872, 0.0)
    for k in range(3):
        cmd.attitude_input(AttitudeTarget(t + k, q, 0.5))
    assert cmd.set_mode(MainMode.OFFBOARD, 0, core.status()).ok
    core.tick(still(t + 1000))
    assert core.last_q_sp == q
    assert core.last_thrust_n == pytest.approx(0.5 * max_thrust_n(core.params))


def test_acceleration_setpoints_become_the_pseudo_control():
    core, t = airborne_core()
    cmd = core.commander
    a = (0.5, -0.3, 0.0)
    cmd.offboard_input(OffboardSetpoint(t, (NAN, NAN, NAN), (NAN, NAN, NAN), NAN, NAN, a))
    assert cmd.set_mode(MainMode.OFFBOARD, 0, core.status()).ok
    core.tick(still(t + 1000))
    assert core.last_ref is not None and core.last_ref.acc_ned_mps2 == a
    # the thrust tilts toward the commanded horizontal acceleration
    w, x, y, z = core.last_q_sp
    assert y < 0 and x < 0  # pitch forward (north) and roll left (west)


@pytest.mark.parametrize("yaw, fwd, right, north, east", [
    (0.0, 1.0, 0.0, 4.0, 0.0),
    (0.0, 0.0, -0.5, 0.0, -2.0),
    (math.pi / 2, 1.0, 0.0, 0.0, 4.0),  # heading east: forward is east
    (math.pi / 2, 0.0, 1.0, -4.0, 0.0),  # and right is south
])
def test_sticks_are_an_acceleration_in_the_heading_frame_while_fresh(yaw, fwd, right, north,
                                                                     east):
    c = Commander(CommanderParams(xy_acc_max_mps2=4.0))
    assert c.manual_acceleration_ned(0, yaw) == (0.0, 0.0)  # no sticks yet
    c.manual_input(fwd, right, 1_000_000)
    a = c.manual_acceleration_ned(1_500_000, yaw)
    assert a == pytest.approx((north, east), abs=1e-12)
    assert c.manual_acceleration_ned(1_500_001, yaw) == (0.0, 0.0)  # released after 0.5 s


def test_sticks_are_clamped_and_nan_is_centred():
    c = Commander(CommanderParams())
    c.manual_input(3.0, math.nan, 0)
    assert c.manual_xy == (1.0, 0.0) and c.manual_fresh(0)
