"""Geofence: a cylinder about home that targets must stay inside (pure, no I/O).

PX4's parameters: ``GF_MAX_HOR_DIST`` [m], the largest horizontal distance of a target
from home, and ``GF_MAX_VER_DIST`` [m], the largest height of a target above home; 0
turns either limit off. Home is the commander's home in local NED (the local origin until
the vehicle is armed, then the point where it was armed).

The fence is checked on what the vehicle is *told* to fly to (mission items, reposition
targets, offboard position setpoints), before it is accepted: a target outside is refused,
so the vehicle never starts towards it. A target component that is NaN ("keep the current
value", as in PX4 setpoints) is not checked on its axis; an infinite one is outside.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class GeofenceParams:
    """Horizontal radius [m] and height above home [m] of the fence; 0 = no limit."""

    max_hor_dist_m: float = 0.0
    max_ver_dist_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("max_hor_dist_m", "max_ver_dist_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")

    @property
    def enabled(self) -> bool:
        """True when either limit is on."""
        return self.max_hor_dist_m > 0.0 or self.max_ver_dist_m > 0.0


@dataclass(frozen=True)
class FenceCheck:
    """Outcome of a check: inside (or not checked), and the reason when outside."""

    inside: bool
    reason: str = ""


INSIDE = FenceCheck(True)


class Geofence:
    """The fence about ``home_ned_m`` (local NED [m]); :meth:`check` a target."""

    def __init__(self, params: GeofenceParams, home_ned_m: Vec3 = (0.0, 0.0, 0.0)) -> None:
        self.params = params
        self.home_ned_m = home_ned_m

    def check(self, target_ned_m: Vec3) -> FenceCheck:
        """Is the target (local NED [m]; NaN components not set) inside the fence?"""
        p = self.params
        if not p.enabled:
            return INSIDE
        if any(math.isinf(v) for v in target_ned_m):
            return FenceCheck(False, "Geofence: target not finite")
        h = self.home_ned_m
        n, e, d = target_ned_m
        if p.max_hor_dist_m > 0.0 and not (math.isnan(n) or math.isnan(e)):
            dist = math.hypot(n - h[0], e - h[1])
            if dist > p.max_hor_dist_m:
                return FenceCheck(False, f"Geofence: {dist:.0f} m from home > "
                                         f"{p.max_hor_dist_m:g} m")
        elif p.max_hor_dist_m > 0.0 and not (math.isnan(n) and math.isnan(e)):
            # one horizontal component given: the other is unknown here, check the one
            known = n - h[0] if not math.isnan(n) else e - h[1]
            if abs(known) > p.max_hor_dist_m:
                return FenceCheck(False, f"Geofence: {abs(known):.0f} m from home > "
                                         f"{p.max_hor_dist_m:g} m")
        if p.max_ver_dist_m > 0.0 and not math.isnan(d):
            height = h[2] - d
            if height > p.max_ver_dist_m:
                return FenceCheck(False, f"Geofence: {height:.1f} m above home > "
                                         f"{p.max_ver_dist_m:g} m")
        return INSIDE
