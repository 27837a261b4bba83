"""Waypoint navigator: the companion's OFFBOARD setpoint stream, following PX4's rules.

PX4 accepts OFFBOARD only while setpoints arrive (COM_OF_LOSS_T), so the companion streams
first, then asks for the mode, then keeps streaming at ``rate_hz`` (>= 20 Hz is safe with
PX4's 0.5 s default; the shim's default loss time is 1 s). The navigator is pure: the
shell calls :meth:`update` at the frame rate and sends what it returns.

Waypoints are local NED [m] with a hold time [s]. The setpoint is the current waypoint (the
autopilot's reference model shapes the motion, paper eq. 15); a waypoint is reached when
the vehicle is within ``acceptance_m`` of it, then held for its hold time; after the last
one the navigator holds there. Streaming stops when the ground says stop or the vision is
lost (the autopilot then fails safe on its own: hold, land after COM_OF_LAND_T).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

NAN = float("nan")
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Waypoint:
    """A target: position [m, local NED], hold time [s] once reached, yaw [rad] (NaN:
    keep)."""

    pos_ned_m: Vec3
    hold_s: float = 0.0
    yaw_rad: float = NAN

    def __post_init__(self) -> None:
        if len(self.pos_ned_m) != 3 or not all(math.isfinite(c) for c in self.pos_ned_m):
            raise ValueError(f"waypoint position must be 3 finite numbers, got {self.pos_ned_m}")
        if not (math.isfinite(self.hold_s) and 0.0 <= self.hold_s <= 3600.0):
            raise ValueError(f"waypoint hold must be in [0, 3600] s, got {self.hold_s}")
        if any(abs(c) > 10_000.0 for c in self.pos_ned_m):
            raise ValueError(f"waypoint {self.pos_ned_m} is more than 10 km from the origin")


@dataclass(frozen=True)
class Setpoint:
    """One SET_POSITION_TARGET_LOCAL_NED: position [m, NED] (x/y NaN: height only) and yaw
    [rad] (NaN: not set)."""

    pos_ned_m: Vec3
    yaw_rad: float = NAN

    @property
    def height_only(self) -> bool:
        """True when only z is set."""
        return math.isnan(self.pos_ned_m[0]) and math.isnan(self.pos_ned_m[1])


class Navigator:
    """Holds a position or flies a list of waypoints (see module docstring)."""

    def __init__(self, acceptance_m: float = 0.15) -> None:
        self.acceptance_m = acceptance_m
        self.waypoints: list[Waypoint] = []
        self.index = 0
        self.active = False  # flying the waypoint list
        self.streaming = False
        self.hold_ned_m: Vec3 = (NAN, NAN, NAN)
        self.reached: list[int] = []  # indices reached, drained by the shell
        self._held_s = -1.0

    def upload(self, waypoints: list[Waypoint]) -> None:
        """Replace the list (not started)."""
        self.waypoints = list(waypoints)
        self.index = 0
        self.active = False

    def start(self) -> str:
        """Fly the list from the first waypoint; returns "" or the reason it cannot."""
        if not self.waypoints:
            return "no waypoints uploaded"
        if not self.streaming:
            return "not streaming setpoints (VSLAM not initialised?)"
        self.index = 0
        self.active = True
        self._held_s = -1.0
        return ""

    def stop(self) -> None:
        """Stop streaming (the ground said stop, or the vision is lost)."""
        self.streaming = False
        self.active = False

    def hold(self, pos_ned_m: Vec3) -> None:
        """Stream a hold at ``pos_ned_m`` (x/y NaN: height only)."""
        self.hold_ned_m = pos_ned_m
        self.active = False
        self.streaming = True

    def update(self, dt_s: float, pos_ned_m: Vec3) -> Setpoint | None:
        """The setpoint to send now, given the vehicle's position [m, NED]; None when not
        streaming."""
        if not self.streaming:
            return None
        if not self.active or self.index >= len(self.waypoints):
            return Setpoint(self.hold_ned_m)
        wp = self.waypoints[self.index]
        d = math.dist(wp.pos_ned_m, pos_ned_m)
        if d <= self.acceptance_m:
            self._held_s = max(self._held_s, 0.0) + dt_s
            if self._held_s >= wp.hold_s - 1e-9:  # sums of frame periods round down
                self.reached.append(self.index)
                self._held_s = -1.0
                self.index += 1
                if self.index >= len(self.waypoints):
                    self.active = False
                    self.hold_ned_m = wp.pos_ned_m
        return Setpoint(wp.pos_ned_m, wp.yaw_rad)
