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


def est(att=True, pos=True, p=(0.0, 0.0, -0.1), v=(0.0, 0.0, 0.0)):
    return EstimateStatus(attitude_ok=att, position_ok=pos, pos_ned_m=p, vel_ned_mps=v,
                          yaw_rad=0.3)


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
