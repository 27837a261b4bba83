"""Flight without x/y position: the baro height observer, ALTCTL, height-only OFFBOARD and
the position-loss failsafe (what the vehicle flies on before VSLAM is initialised)."""

from __future__ import annotations

import math

import pytest

from autopilot_shim.commander import (
    AutoSubMode,
    Commander,
    CommanderParams,
    EstimateStatus,
    MainMode,
    OffboardSetpoint,
    Result,
)
from autopilot_shim.flight import FlightCore, SensorInput
from autopilot_shim.observer import HeightObserver
from autopilot_shim.params import ParamStore
from autopilot_shim.quat import quat_to_euler

NAN = float("nan")


def est(position_ok=False, height_ok=True, p=(0.0, 0.0, 0.0), t_usec=0):
    return EstimateStatus(True, position_ok, p, (0.0, 0.0, 0.0), 0.0, height_ok, t_usec)


def sample(t_usec, alt_m=0.0, baro=False):
    return SensorInput(t_usec, (0.0, 0.0, -9.80665), (0.0, 0.0, 0.0), (0.21, 0.0, 0.43),
                       baro, alt_m, baro)


@pytest.mark.parametrize("alt_m", [0.5, 1.4, 3.3])
def test_height_observer_follows_the_pressure_height(alt_m):
    h = HeightObserver()
    h.set_ground(100.0)
    assert h.valid and h.z_ned_m == 0.0
    for k in range(8000):  # 8 s at 1 kHz, baro at 50 Hz
        if k % 20 == 0:
            h.add_pressure_alt(100.0 + alt_m)
        h.predict(0.001, 0.0)
    assert h.z_ned_m == pytest.approx(-alt_m, abs=0.01)
    # a fresh vision height 0.25 m below: the height is the vision's, carried on without it
    h.update(0.001, 0.0, None, False, -alt_m + 0.25)
    assert h.z_ned_m == pytest.approx(-alt_m + 0.25, abs=1e-9)
    h.update(0.001, 0.0, None, False, None)
    assert h.z_ned_m == pytest.approx(-alt_m + 0.25, abs=0.01)


def test_height_observer_ground_reference_follows_the_baro_only_on_the_ground():
    h = HeightObserver(ground_gain=0.5)
    h.update(0.001, 0.0, 100.0, True, None)  # the first sample on the ground sets it
    assert h.valid and h.ground_alt_m == 100.0 and h.z_ned_m == 0.0
    h.update(0.001, 0.0, 100.4, True, None)  # drift on the ground: half the way
    assert h.ground_alt_m == pytest.approx(100.2)
    h.update(0.001, 0.0, 101.0, False, None)  # in flight: the reference stays
    assert h.ground_alt_m == pytest.approx(100.2)
    h.update(0.001, 0.0, None, True, None)  # no baro sample: nothing to follow
    assert h.ground_alt_m == pytest.approx(100.2)


def test_height_observer_ignores_samples_before_a_ground_reference():
    h = HeightObserver()
    h.add_pressure_alt(12.0)
    h.predict(0.001, 1.0)
    assert not h.valid and h.z_ned_m == 0.0


@pytest.mark.parametrize("mode, position_ok, height_ok, ok", [
    (MainMode.POSCTL, False, True, False),
    (MainMode.ALTCTL, False, True, True),
    (MainMode.ALTCTL, False, False, False),
    (MainMode.POSCTL, True, True, True),
])
def test_arming_without_position_only_in_altitude_mode(mode, position_ok, height_ok, ok):
    c = Commander(CommanderParams())
    c.main_mode = mode
    assert c.arm(est(position_ok, height_ok)).ok is ok


def test_altctl_takeoff_climbs_and_holds_altitude_without_position():
    c = Commander(CommanderParams(takeoff_alt_m=1.1))
    assert c.set_mode(MainMode.ALTCTL, 0, est()).ok
    assert c.arm(est()).ok and c.takeoff(est()).ok
    assert c.main_mode == MainMode.AUTO and c.sub_mode == AutoSubMode.TAKEOFF
    assert c.pos_cmd_ned_m[2] == pytest.approx(-1.1)
    c.update(0.001, est(p=(0.3, 0.2, -1.1)), (0.0, 0.0, -1.1))
    assert c.main_mode == MainMode.ALTCTL and c.xy_free


def test_offboard_without_position_needs_a_height_only_setpoint():
    c = Commander(CommanderParams())
    c.main_mode = MainMode.ALTCTL
    assert c.arm(est()).ok and c.takeoff(est()).ok
    now = est(t_usec=1_000_000)
    c.offboard_input(OffboardSetpoint(now.time_usec, (1.0, 0.0, -1.4), (NAN,) * 3, NAN, NAN))
    out = c.set_mode(MainMode.OFFBOARD, 0, now)
    assert out.result == Result.DENIED and "position" in out.text
    c.offboard_input(OffboardSetpoint(now.time_usec, (NAN, NAN, -1.4), (NAN,) * 3, NAN, NAN))
    assert c.set_mode(MainMode.OFFBOARD, 0, now).ok and c.xy_free


def _aligned_core():
    core = FlightCore(ParamStore())
    t = 0
    for _ in range(2500):
        t += 1000
        core.tick(sample(t, 0.0, t % 20_000 == 0))
    return core, t


def test_flight_core_flies_level_on_the_baro_height_before_vision():
    # GIVEN an aligned core with no position input, armed in ALTCTL and taking off
    core, t = _aligned_core()
    cmd = core.commander
    assert not core.status().position_ok and core.status().height_ok
    assert cmd.set_mode(MainMode.ALTCTL, 0, core.status()).ok
    assert cmd.arm(core.status()).ok and cmd.takeoff(core.status(), 1.0).ok
    # WHEN it ticks with the baro still on the ground (the plant is not simulated)
    for _ in range(500):
        t += 1000
        core.tick(sample(t, 0.0, t % 20_000 == 0))
    # THEN it commands a climb with a level attitude (no x/y control without position)
    roll, pitch, _ = quat_to_euler(core.last_q_sp)
    assert abs(roll) < 1e-6 and abs(pitch) < 1e-6
    assert core.last_ref is not None and core.last_ref.vel_ned_mps[2] < -0.1
    assert core.last_thrust_n > 9.80665 * core.params["VEH_MASS_KG"]


def test_vision_loss_levels_then_lands_and_the_height_does_not_jump():
    core, t = _aligned_core()
    cmd = core.commander
    core.params.set("COM_POS_LAND_T", 3.0)
    core.params.set("OBS_DR_TOUT", 1.0)
    core.apply_params()
    for _ in range(1000):  # vision at 10 Hz on the ground
        t += 1000
        core.tick(sample(t, 0.0, t % 20_000 == 0))
        if t % 100_000 == 0:
            core.position_input(t, (0.0, 0.0, 0.05), 0)
    assert cmd.arm(core.status()).ok and cmd.takeoff(core.status(), 1.0).ok
    cmd.hold((0.0, 0.0, NAN))
    z_before = core.estimate()[0][2]
    events = []
    # vision stops: dead reckoning for OBS_DR_TOUT, then level; land after COM_POS_LAND_T
    for k in range(4500):
        t += 1000
        core.tick(sample(t, 0.0, t % 20_000 == 0))
        events += cmd.events
        cmd.events.clear()
        if k == 10:
            assert abs(core.estimate()[0][2] - z_before) < 0.02  # baro + carried offset
        if k == 1500:
            assert not core.xy_ok
            roll, pitch, _ = quat_to_euler(core.last_q_sp)
            assert abs(roll) < 1e-6 and abs(pitch) < 1e-6
    assert "Position lost: level, holding height" in events
    assert "Position lost: landing" in events
    assert cmd.sub_mode == AutoSubMode.LAND or not cmd.armed
    assert math.isfinite(core.estimate()[0][2])


@pytest.mark.parametrize("fwd, right, sign_pitch, sign_roll", [
    (0.5, 0.0, -1, 0), (-0.5, 0.0, 1, 0), (0.0, 0.5, 0, 1), (0.0, -0.5, 0, -1)])
def test_safety_pilot_sticks_fly_the_free_axes(fwd, right, sign_pitch, sign_roll):
    # GIVEN a core flying ALTCTL without position (heading north)
    core, t = _aligned_core()
    cmd = core.commander
    assert cmd.set_mode(MainMode.ALTCTL, 0, core.status()).ok
    assert cmd.arm(core.status()).ok and cmd.takeoff(core.status(), 1.0).ok
    # WHEN a pilot's MANUAL_CONTROL sticks arrive
    for _ in range(100):
        t += 1000
        cmd.manual_input(fwd, right, core.time_usec)
        core.tick(sample(t, 0.0, t % 20_000 == 0))
    # THEN the attitude setpoint tilts that way (forward stick: nose down, right: roll right)
    roll, pitch, _ = quat_to_euler(core.last_q_sp)
    for angle, sign in ((pitch, sign_pitch), (roll, sign_roll)):
        if sign == 0:
            assert abs(angle) < 1e-6
        else:
            assert sign * angle > math.radians(5)
    # AND released sticks (none for 0.5 s) level it again
    for _ in range(600):
        t += 1000
        core.tick(sample(t, 0.0, t % 20_000 == 0))
    roll, pitch, _ = quat_to_euler(core.last_q_sp)
    assert abs(roll) < 1e-6 and abs(pitch) < 1e-6
