"""Flight policy on commands from the links: the checks and choices between a decoded
command and the commander (no I/O; the daemon decodes MAVLink, calls here, encodes answers).

What lives here, as PX4's commander and navigator hold it: the geofence about home
(``GF_MAX_HOR_DIST`` / ``GF_MAX_VER_DIST`` [m]) on every target the vehicle is told to fly
to (take-off height, DO_REPOSITION, mission items at upload, the stored mission at
MISSION_START and AUTO.MISSION, OFFBOARD position setpoints), the take-off height from an
AMSL altitude (``NAV_HOME_ALT``, default ``MIS_TAKEOFF_ALT``), the mission's conversion to
local legs (``NAV_HOME_*``, ``NAV_ACC_RAD``), where a mission starts, and the parameter
rules (no rotor geometry change while armed; a value the flight cores refuse is rolled
back).

Parameters are read, typed, from the store at each call (:func:`policy_params`), so a
PARAM_SET applies to the next command at once.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from autopilot_shim.commander import (
    Commander,
    EstimateStatus,
    OffboardSetpoint,
    Outcome,
    Result,
)
from autopilot_shim.geofence import INSIDE, FenceCheck, Geofence, GeofenceParams
from autopilot_shim.mission import MissionItem, to_targets
from autopilot_shim.param_protocol import ParamServer, ParamValue, clean_id
from autopilot_shim.params import PARAMS, ParamStore
from wire.px4_modes import AutoSubMode, MainMode

NAN = float("nan")
Vec3 = tuple[float, float, float]
REPOSITION_LIMIT_M = 10_000.0  # a reposition target farther from home is refused
ROTOR_GEOMETRY_PREFIX = "CA_"  # parameters refused while armed


@dataclass(frozen=True)
class PolicyParams:
    """Home (``NAV_HOME_LAT`` / ``_LON`` [deg], ``NAV_HOME_ALT`` [m AMSL]), the default
    take-off height ``MIS_TAKEOFF_ALT`` [m], the mission legs' acceptance radius
    ``NAV_ACC_RAD`` [m] and the geofence."""

    home_lat_deg: float
    home_lon_deg: float
    home_alt_m: float
    takeoff_alt_m: float
    acceptance_m: float
    fence: GeofenceParams

    @property
    def home(self) -> tuple[float, float, float]:
        """Home as (lat [deg], lon [deg], alt [m AMSL]), the mission items' reference."""
        return self.home_lat_deg, self.home_lon_deg, self.home_alt_m


def policy_params(p: ParamStore) -> PolicyParams:
    """The policy's parameters from NAV_HOME_*, MIS_TAKEOFF_ALT, NAV_ACC_RAD and GF_*."""
    return PolicyParams(
        home_lat_deg=p["NAV_HOME_LAT"], home_lon_deg=p["NAV_HOME_LON"],
        home_alt_m=p["NAV_HOME_ALT"], takeoff_alt_m=p["MIS_TAKEOFF_ALT"],
        acceptance_m=p["NAV_ACC_RAD"],
        fence=GeofenceParams(p["GF_MAX_HOR_DIST"], p["GF_MAX_VER_DIST"]))


class CommandPolicy:
    """The rules between decoded commands and ``commander`` (see the module docstring);
    each method returns what the shell answers (an :class:`Outcome`, a
    :class:`FenceCheck`, or a parameter value and a refusal)."""

    def __init__(self, commander: Commander, params: ParamStore) -> None:
        self.cmd = commander
        self.params = params

    @property
    def p(self) -> PolicyParams:
        """The parameters now."""
        return policy_params(self.params)

    # -- geofence ----------------------------------------------------------------------
    def geofence(self) -> Geofence:
        """The geofence of the current parameters about the commander's home."""
        return Geofence(self.p.fence, self.cmd.home_ned_m)

    def mission_fence(self) -> FenceCheck:
        """The stored mission against the fence now (home may have moved at arming)."""
        fence = self.geofence()
        for leg in self.cmd.mission:
            got = fence.check(leg.target_ned_m)
            if not got.inside:
                return FenceCheck(False, f"item {leg.seq}: {got.reason}")
        return INSIDE

    def check_item(self, item: MissionItem) -> FenceCheck:
        """An uploaded mission item's target against the fence (the reason names it)."""
        leg = to_targets([item], self.p.home, 1.0)[0]
        fence = self.geofence().check(leg.target_ned_m)
        if fence.inside:
            return INSIDE
        return FenceCheck(False, f"Mission item {item.seq}: {fence.reason}")

    # -- commands ----------------------------------------------------------------------
    def takeoff(self, est: EstimateStatus, alt_amsl_m: float) -> Outcome:
        """MAV_CMD_NAV_TAKEOFF to ``alt_amsl_m`` [m AMSL] (NaN: ``MIS_TAKEOFF_ALT`` above
        home), refused when that height is outside the fence."""
        p = self.p
        rel = (alt_amsl_m - p.home_alt_m) if math.isfinite(alt_amsl_m) else math.nan
        climb = rel if math.isfinite(rel) else p.takeoff_alt_m
        fence = self.geofence().check((math.nan, math.nan, self.cmd.home_ned_m[2] - climb))
        if not fence.inside:
            return Outcome(Result.DENIED, f"Takeoff denied: {fence.reason}")
        return self.cmd.takeoff(est, rel)

    def start_mission(self, est: EstimateStatus, first_item: float) -> Outcome:
        """MAV_CMD_MISSION_START from item ``first_item`` (param1; out of range: the current
        item), refused when a stored item is outside the fence."""
        fenced = self.mission_fence()
        if not fenced.inside:
            return Outcome(Result.DENIED, f"Mission denied: {fenced.reason}")
        cmd = self.cmd
        if first_item >= 0 and int(first_item) < len(cmd.mission):
            cmd.set_current_item(int(first_item))
        return cmd.start_mission(est)

    def set_mode(self, main: int, sub: int, est: EstimateStatus) -> Outcome:
        """MAV_CMD_DO_SET_MODE to PX4's ``main`` / ``sub`` mode; AUTO.MISSION is refused
        when a stored item is outside the fence."""
        if (main, sub) == (MainMode.AUTO, AutoSubMode.MISSION):
            fenced = self.mission_fence()
            if not fenced.inside:
                return Outcome(Result.DENIED, f"Mission denied: {fenced.reason}")
        return self.cmd.set_mode(main, sub, est)

    def reposition(self, est: EstimateStatus, target_ned_m: Vec3, yaw_deg: float) -> Outcome:
        """MAV_CMD_DO_REPOSITION: hold (AUTO.LOITER) at ``target_ned_m`` [m, local NED; NaN
        keeps the vehicle's coordinate, as PX4], heading ``yaw_deg`` [deg] (NaN: kept).
        Refused when not flying, farther than 10 km from home, or outside the fence."""
        cmd = self.cmd
        if not cmd.armed or cmd.landed:
            return Outcome(Result.TEMPORARILY_REJECTED, "Reposition denied: not flying")
        tgt = target_ned_m
        if any(math.isfinite(v) and abs(v) > REPOSITION_LIMIT_M for v in tgt):
            return Outcome(Result.DENIED, "Reposition denied: target too far from home")
        fence = self.geofence().check(tgt)
        if not fence.inside:
            return Outcome(Result.DENIED, f"Reposition denied: {fence.reason}")
        here = est.pos_ned_m
        yaw = (math.remainder(math.radians(float(yaw_deg)), 2 * math.pi)
               if math.isfinite(yaw_deg) else NAN)
        return cmd.hold((here[0] if math.isnan(tgt[0]) else tgt[0],
                         here[1] if math.isnan(tgt[1]) else tgt[1],
                         here[2] if math.isnan(tgt[2]) else tgt[2]), yaw_rad=yaw)

    def offboard_input(self, sp: OffboardSetpoint) -> FenceCheck:
        """An OFFBOARD setpoint: to the commander when its position is inside the fence;
        outside, it is ignored (the last good one stays) and the check says why."""
        fence = self.geofence().check(sp.pos_ned_m)
        if fence.inside:
            self.cmd.offboard_input(sp)
        return fence

    # -- missions ----------------------------------------------------------------------
    def load_mission(self, items: list[MissionItem]) -> None:
        """A new stored mission: the commander's legs, from the first."""
        p = self.p
        self.cmd.set_mission(to_targets(items, p.home, p.acceptance_m))

    # -- parameters --------------------------------------------------------------------
    def set_param(self, server: ParamServer, param_id: str, wire_value: float,
                  param_type: int, apply: Callable[[], None]
                  ) -> tuple[ParamValue | None, str]:
        """PARAM_SET: the value to answer with (None: unknown) and the refusal ("" when
        taken). The rotor geometry (CA_*) is fixed while armed; a value in range that the
        cores refuse (``apply`` raises ValueError: not a vehicle that flies) is rolled
        back and ``apply`` called again with the old value."""
        name = clean_id(param_id)
        if self.cmd.armed and name.startswith(ROTOR_GEOMETRY_PREFIX) and name in PARAMS:
            return server.value(name), "Param refused: rotor geometry is fixed while armed"
        old = self.params[name] if name in PARAMS else math.nan
        got, why = server.set(param_id, wire_value, param_type)
        if got is not None and not why:
            try:
                apply()
            except ValueError as exc:
                self.params.set(name, old)
                apply()
                got, why = server.value(name), f"Param refused: {exc}"[:50]
        return got, why
