"""Flight policy (autopilot_shim.policy) on the commander directly, without the daemon:
the geofence on every target, the take-off height, where a mission starts, the mission's
legs and the parameter rules."""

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
from autopilot_shim.mission import MissionItem
from autopilot_shim.param_protocol import ParamServer, encode
from autopilot_shim.params import ParamStore
from autopilot_shim.policy import CommandPolicy, policy_params
from wire.mav import mavlink as M

NAN = math.nan


def est(p=(0.0, 0.0, 0.0), t_usec=0):
    return EstimateStatus(True, True, p, (0.0, 0.0, 0.0), 0.0, True, t_usec)


def local_wp(seq, n_m, e_m, d_m):
    """A waypoint item in MAV_FRAME_LOCAL_NED (x, y: metres * 1e4)."""
    return MissionItem(seq, M.MAV_FRAME_LOCAL_NED, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 0.0,
                       0.0, NAN, int(n_m * 1e4), int(e_m * 1e4), d_m)


def policy(**params):
    store = ParamStore(params)
    cmd = Commander(CommanderParams(takeoff_alt_m=store["MIS_TAKEOFF_ALT"]))
    return CommandPolicy(cmd, store), cmd, store


def flying(pol, cmd, here=(0.0, 0.0, -1.4)):
    assert cmd.arm(est((0.0, 0.0, 0.0))).ok
    assert cmd.takeoff(est((0.0, 0.0, 0.0))).ok
    cmd.update(0.001, est(here), here)  # take-off complete: holding
    assert cmd.sub_mode == AutoSubMode.LOITER


def test_params_are_typed_and_read_at_each_call():
    pol, _, store = policy(GF_MAX_VER_DIST=5.0)
    assert pol.p == policy_params(store)
    assert pol.p.fence.max_ver_dist_m == 5.0 and pol.p.home_alt_m == 488.0
    store.set("GF_MAX_VER_DIST", 7.0)
    assert pol.geofence().params.max_ver_dist_m == 7.0


def test_takeoff_altitude_is_amsl_above_home_and_nan_is_the_parameter():
    pol, cmd, _ = policy(MIS_TAKEOFF_ALT=1.2)
    assert cmd.arm(est()).ok
    assert pol.takeoff(est(), 490.5).ok  # NAV_HOME_ALT 488: 2.5 m up
    assert cmd.pos_cmd_ned_m[2] == pytest.approx(-2.5)
    pol, cmd, _ = policy(MIS_TAKEOFF_ALT=1.2)
    assert cmd.arm(est()).ok
    assert pol.takeoff(est(), NAN).ok
    assert cmd.pos_cmd_ned_m[2] == pytest.approx(-1.2)


def test_takeoff_above_the_fence_is_denied_before_the_commander_acts():
    pol, cmd, _ = policy(GF_MAX_VER_DIST=2.0, MIS_TAKEOFF_ALT=2.5)
    assert cmd.arm(est()).ok
    out = pol.takeoff(est(), NAN)  # the parameter's 2.5 m is above the fence
    assert out.result == Result.DENIED and out.text.startswith("Takeoff denied: Geofence")
    assert cmd.landed and cmd.sub_mode != AutoSubMode.TAKEOFF
    assert pol.takeoff(est(), 489.5).ok  # 1.5 m: inside


def test_reposition_checks_flying_range_and_fence_then_holds_with_the_heading():
    pol, cmd, _ = policy(GF_MAX_HOR_DIST=20.0)
    out = pol.reposition(est(), (1.0, 1.0, -1.0), NAN)
    assert out.result == Result.TEMPORARILY_REJECTED and "not flying" in out.text
    flying(pol, cmd)
    out = pol.reposition(est(), (20_000.0, 0.0, -1.0), NAN)
    assert out.result == Result.DENIED and "too far" in out.text
    out = pol.reposition(est(), (30.0, 0.0, -1.0), NAN)
    assert out.result == Result.DENIED and out.text.startswith("Reposition denied: Geofence")
    # inside: NaN keeps the vehicle's coordinate, the heading in degrees
    here = (0.5, -0.5, -1.4)
    assert pol.reposition(est(here), (3.0, NAN, NAN), 270.0).ok
    assert cmd.pos_cmd_ned_m == (3.0, -0.5, -1.4)
    assert cmd.yaw_sp_rad == pytest.approx(-math.pi / 2)
    assert (cmd.main_mode, cmd.sub_mode) == (MainMode.AUTO, AutoSubMode.LOITER)
    yaw = cmd.yaw_sp_rad
    assert pol.reposition(est(here), (2.0, 0.0, -1.4), NAN).ok
    assert cmd.yaw_sp_rad == yaw  # NaN heading: kept


def test_an_uploaded_item_outside_the_fence_is_refused_naming_it():
    pol, _, _ = policy(GF_MAX_HOR_DIST=10.0)
    assert pol.check_item(local_wp(3, 5.0, 0.0, -1.4)).inside
    got = pol.check_item(local_wp(4, 15.0, 0.0, -1.4))
    assert not got.inside and got.reason.startswith("Mission item 4: Geofence")


def test_a_stored_mission_is_fenced_again_at_start_and_starts_where_asked():
    pol, cmd, store = policy()
    flying(pol, cmd)
    pol.load_mission([local_wp(0, 1.0, 0.0, -1.4), local_wp(1, 15.0, 0.0, -1.4),
                      local_wp(2, 2.0, 0.0, -1.4)])
    assert len(cmd.mission) == 3 and cmd.mission_idx == 0
    assert cmd.mission[0].acceptance_m == store["NAV_ACC_RAD"]
    # the fence tightened after the upload: both ways of starting the mission are denied
    store.set("GF_MAX_HOR_DIST", 10.0)
    for out in (pol.start_mission(est(), 0.0),
                pol.set_mode(MainMode.AUTO, AutoSubMode.MISSION, est())):
        assert out.result == Result.DENIED and out.text.startswith("Mission denied: item 1")
    assert pol.set_mode(MainMode.POSCTL, 0, est()).ok  # other modes are not fenced
    store.set("GF_MAX_HOR_DIST", 0.0)
    assert pol.start_mission(est(), 2.0).ok  # param1: the item to start from
    assert cmd.mission_idx == 2 and cmd.pos_cmd_ned_m[0] == pytest.approx(2.0)
    cmd.set_current_item(1)
    assert pol.start_mission(est(), 7.0).ok  # out of range: the current item
    assert cmd.mission_idx == 1


def test_offboard_setpoints_outside_the_fence_never_reach_the_commander():
    pol, cmd, _ = policy(GF_MAX_HOR_DIST=10.0)
    inside = OffboardSetpoint(1000, (2.0, 0.0, -1.4), (NAN,) * 3, NAN, NAN)
    outside = OffboardSetpoint(2000, (12.0, 0.0, -1.4), (NAN,) * 3, NAN, NAN)
    assert pol.offboard_input(inside).inside and cmd.offboard_sp is inside
    got = pol.offboard_input(outside)
    assert not got.inside and "Geofence" in got.reason
    assert cmd.offboard_sp is inside  # the last good one stays
    velocity = OffboardSetpoint(3000, (NAN,) * 3, (1.0, 0.0, 0.0), NAN, NAN)
    assert pol.offboard_input(velocity).inside and cmd.offboard_sp is velocity


def _set(pol, srv, name, value, apply):
    wire, ptype = encode(name, value)
    return pol.set_param(srv, name, wire, ptype, apply)


def test_param_set_applies_refuses_rotor_geometry_while_armed_and_rolls_back():
    pol, cmd, store = policy()
    srv = ParamServer(store)
    applied = []
    # an ordinary value: taken and applied
    got, why = _set(pol, srv, "MPC_XY_P", 7.5, lambda: applied.append(store["MPC_XY_P"]))
    assert not why and got is not None and got.value == pytest.approx(7.5)
    assert applied == [7.5]
    # a value the cores refuse: the old one back, applied again, and the reason
    old = store["MPC_Z_P"]

    def picky():
        applied.append(store["MPC_Z_P"])
        if store["MPC_Z_P"] != old:
            raise ValueError("not a vehicle that flies")

    got, why = _set(pol, srv, "MPC_Z_P", old + 1.0, picky)
    assert why == "Param refused: not a vehicle that flies"
    assert store["MPC_Z_P"] == old and got is not None and got.value == pytest.approx(old)
    assert applied[-2:] == [old + 1.0, old]
    # rotor geometry while armed: refused, the store untouched, nothing applied
    assert cmd.arm(est()).ok
    ct = store["CA_ROTOR0_CT"]
    n = len(applied)
    got, why = _set(pol, srv, "CA_ROTOR0_CT", ct * 1.1, lambda: applied.append(0.0))
    assert why == "Param refused: rotor geometry is fixed while armed"
    assert store["CA_ROTOR0_CT"] == ct and got is not None and len(applied) == n
    # unknown: nothing to answer with
    got, why = pol.set_param(srv, "NO_SUCH", 1.0, M.MAV_PARAM_TYPE_REAL32, lambda: None)
    assert got is None and "unknown" in why
