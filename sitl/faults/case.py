"""The vocabulary of a fault case: :class:`FaultCase` (how the fault is made, what is
expected, the case's own checks), the driver's :class:`Action`, the asserted :class:`Check`
with its builders (:func:`at_most`, :func:`at_least`, :func:`within`, :func:`holds`), a
flown case's :class:`CaseResult`, and what the cases share (the base scenario document,
the gentle legs flown on the camera)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sitl.faults.flight import Flight

# Legs flown on the camera: gentle. At the autopilot's defaults (3 m/s, 4 m/s^2) a 2 m leg
# reaches ~1.5 m/s with ~35 degree tilts, the tracker's estimate goes wrong before it says
# "poor" and the vehicle runs away (seen in vslam_reset_waypoint_leg and textureless_region).
CAMERA_LEG_PARAMS = {"MPC_XY_VEL_MAX": 0.5, "MPC_ACC_HOR_MAX": 1.0}


@dataclass(frozen=True)
class Action:
    """Something the fault driver does at ``t_s`` [s into the hover phase].

    Kinds: ``kill`` (args: process name), ``restart`` (process name), ``vslam_init``,
    ``vslam_reset``, ``mission`` (component, items as (north, east, down [m], hold [s]))
    uploads and starts a mission, ``mission_start`` (component), ``offboard_stream``
    (north, east, down [m]): a 20 Hz setpoint stream on the GCS link, ``offboard_mode``,
    ``offboard_stop``, ``gcs_heartbeat`` (1 Hz from now), ``gcs_silence`` (duration [s]):
    the ground station sends nothing, ``arm``, ``takeoff``.
    """

    t_s: float
    kind: str
    args: tuple[Any, ...] = ()


@dataclass(frozen=True)
class Check:
    """One asserted expectation: what, the measured value, the rule, and whether it held."""

    what: str
    value: float | str
    rule: str
    ok: bool

    def as_dict(self) -> dict[str, Any]:
        """JSON form (NaN as null)."""
        v = self.value
        if isinstance(v, float) and not math.isfinite(v):
            v = None  # type: ignore[assignment]
        return {"what": self.what, "value": v, "rule": self.rule, "ok": self.ok}


def _fmt(v: float | str) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, bool):
        return str(v)
    if not math.isfinite(v):
        return "n/a"
    return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"


def at_most(what: str, value: float, limit: float, unit: str = "") -> Check:
    """``value <= limit`` (NaN fails)."""
    return Check(what, float(value), f"<= {_fmt(limit)}{(' ' + unit) if unit else ''}",
                 bool(value <= limit))


def at_least(what: str, value: float, limit: float, unit: str = "") -> Check:
    """``value >= limit`` (NaN fails)."""
    return Check(what, float(value), f">= {_fmt(limit)}{(' ' + unit) if unit else ''}",
                 bool(value >= limit))


def within(what: str, value: float, lo: float, hi: float, unit: str = "") -> Check:
    """``lo <= value <= hi`` (NaN fails)."""
    return Check(what, float(value), f"in [{_fmt(lo)}, {_fmt(hi)}]{(' ' + unit) if unit else ''}",
                 bool(lo <= value <= hi))


def holds(what: str, ok: bool, detail: str = "") -> Check:
    """A yes/no expectation; ``detail`` says what was seen."""
    return Check(what, detail or ("yes" if ok else "no"), "yes", bool(ok))


@dataclass(frozen=True)
class FaultCase:
    """One fault flight: how it is made, what is expected, and the checks of it.

    ``scenario``: the scenario document (validated by the scenario schema before the
    flight); ``params``: autopilot parameters on top of the airframe's; ``proxy``: (loss,
    latency [s]) of a :mod:`sitl.link_proxy` between the mocap and the autopilot, or None;
    ``check``: the case's own checks on the flown :class:`Flight`.
    """

    name: str
    fault: str
    expected: str
    vision: str
    scenario: dict[str, Any]
    actions: tuple[Action, ...] = ()
    params: dict[str, float] = field(default_factory=dict)
    proxy: tuple[float, float] | None = None
    failsafe_landing: bool = False  # a landing before the ground's land command is expected
    sim_extra: tuple[str, ...] = ()  # more arguments for the sim
    companion_extra: tuple[str, ...] = ()  # more arguments for the companion
    killed: tuple[str, ...] = ()  # processes the fault kills (their exit is expected)
    check: Callable[[Flight], list[Check]] | None = None



@dataclass(frozen=True)
class CaseResult:
    """A flown case and its checks."""

    case: FaultCase
    checks: tuple[Check, ...]
    sim_time_s: float
    wall_time_s: float

    @property
    def passed(self) -> bool:
        """Every check held."""
        return all(c.ok for c in self.checks)

    def as_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {"name": self.case.name, "fault": self.case.fault,
                "expected": self.case.expected, "vision": self.case.vision,
                "passed": self.passed, "sim_time_s": self.sim_time_s,
                "wall_time_s": round(self.wall_time_s, 1),
                "checks": [c.as_dict() for c in self.checks]}



def _base_doc(name: str, hover_s: float, settle_s: float = 8.0, **kw: Any) -> dict[str, Any]:
    doc: dict[str, Any] = {
        "name": name, "description": f"sitl faults: {name}", "seed": 1,
        "airframe": "airframes/pelican.json", "world": "indoor", "takeoff_alt_m": 1.4,
        "settle_s": settle_s, "hover_s": hover_s, "land_timeout_s": 30.0}
    doc.update(kw)
    return doc

