"""A MAVSDK (4.x native binding) script written for PX4 flies this SITL unchanged.

GIVEN `sitl up --isolated --speed 1` and MAVSDK on the onboard/API link (udpin)
WHEN it reads telemetry and a parameter, sets one, arms, takes off to 1.4 m and lands
THEN every step succeeds, and the sim's ground truth in the tlog shows the climb to
     1.4 m above the arming height and the vehicle back on the ground, disarmed.
"""

import math
import re
import signal
import subprocess
import sys
import time

import pytest
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action.action import Action, ActionError
from mavsdk.plugins.param.param import Param
from mavsdk.plugins.telemetry.telemetry import FlightMode, LandedState, Telemetry
from pymavlink import mavutil


def until(cond, timeout_s, what):
    """Poll ``cond`` (MAVSDK's blocking getters) until true; fail with ``what``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.1)
    pytest.fail(f"timed out waiting for {what}")


def test_mavsdk_reads_sets_arms_takes_off_and_lands(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "sim.launcher", "up", "--isolated",
                             "--speed", "1", "--out", str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stderr.readline()
    m = re.search(r"onboard/API link: .* sends to (\d+);", line)
    if not m:
        proc.kill()
        pytest.fail(f"sitl up did not come up: {line}")
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        sdk.add_any_connection(f"udpin://127.0.0.1:{m.group(1)}")
        system = sdk.first_autopilot(20.0)
        assert system is not None
        tel, act, par = Telemetry(system), Action(system), Param(system)
        until(lambda: tel.flight_mode() == FlightMode.POSCTL, 10, "POSCTL")
        assert not tel.armed()
        until(lambda: tel.landed_state() == LandedState.ON_GROUND, 10, "on the ground")
        assert par.get_param_float("MPC_REF_W0") == pytest.approx(2.5)
        par.set_param_float("MPC_XY_VEL_P", 5.5)
        assert par.get_param_float("MPC_XY_VEL_P") == pytest.approx(5.5)
        assert par.get_param_int("CA_ROTOR_COUNT") == 4

        def try_arm():
            try:
                act.arm()
                return True
            except ActionError:  # denied until the attitude has converged
                return False

        until(try_arm, 20, "arming")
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
