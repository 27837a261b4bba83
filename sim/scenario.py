"""Scenarios: the flight plan, environment and disturbance timeline of one SITL run.

Times: ``arm_at_s`` is sim time; take-off follows arming at once; the hover phase starts
``settle_s`` after take-off and lasts ``hover_s``; timeline event times ``t_s`` count
from the start of the hover phase (as the paper's Fig. 10 axes do); landing follows the
hover phase.

Faults on the timeline (``sitl faults``): ``vision_dropout`` (the sim hands the position
source no truth for ``duration_s``: the mocap sends nothing) and ``baro_step`` (the pressure
sensor reads ``offset_m`` higher, as pressure altitude, from ``t_s`` for ``duration_s``, or to
the end when no duration is given). ``poor_regions`` put textureless rectangles on the
camera's ground.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sim.airframe import resolve_data_file
from sim.plant import GeoOrigin, WindConfig
from wire.config import ConfigError, load_validated

if TYPE_CHECKING:
    from sim.world import PoorRegion

AXIS_INDEX = {"x": 0, "y": 1, "z": 2}
FORCE_KINDS = ("impulse", "hold_force")
FAULT_KINDS = ("vision_dropout", "baro_step")


@dataclass(frozen=True)
class Disturbance:
    """A scripted event: force [N] on a NED axis (impulse or held), a cosine gust, or a
    fault: a vision dropout of ``duration_s``, a pressure-altitude step of ``offset_m`` [m]
    (for ``duration_s``; 0: to the end)."""

    t_s: float
    kind: str  # "impulse" | "hold_force" | "gust" | "vision_dropout" | "baro_step"
    axis: int = 0
    force_n: float = 0.0
    duration_s: float = 0.0
    gust_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rise_s: float = 1.0
    hold_s: float = 0.0
    offset_m: float = 0.0

    @property
    def end_s(self) -> float:
        """End of the event relative to the hover start [s] (inf: lasts to the end)."""
        if self.kind == "baro_step" and self.duration_s <= 0.0:
            return math.inf
        if self.kind == "gust":
            return self.t_s + 2 * self.rise_s + self.hold_s
        return self.t_s + self.duration_s


@dataclass(frozen=True)
class Scenario:
    """One scenario (see module docstring for the time base)."""

    name: str
    takeoff_alt_m: float
    hover_s: float
    seed: int = 0
    airframe: str = "airframes/pelican.json"
    world: str = "indoor"
    poor_regions: tuple[PoorRegion, ...] = ()
    home: GeoOrigin = field(default_factory=GeoOrigin)
    arm_at_s: float = 2.0
    settle_s: float = 8.0
    land_timeout_s: float = 30.0
    init_s: float = 0.0  # extra time before the hover for VSLAM initialisation (camera runs)
    wind: WindConfig = field(default_factory=WindConfig)
    timeline: tuple[Disturbance, ...] = ()
    description: str = ""
    source: str = ""

    @property
    def takeoff_at_s(self) -> float:
        """Sim time of the take-off command [s]."""
        return self.arm_at_s + 0.5

    @property
    def hover_start_s(self) -> float:
        """Sim time at which the hover phase starts [s]."""
        return self.takeoff_at_s + self.settle_s + self.init_s

    @property
    def land_at_s(self) -> float:
        """Sim time of the land command [s]."""
        return self.hover_start_s + self.hover_s

    @property
    def max_sim_time_s(self) -> float:
        """Hard end of the run [s]."""
        return self.land_at_s + self.land_timeout_s

    def with_overrides(self, seed: int | None = None, airframe: str | None = None,
                       init_s: float | None = None) -> Scenario:
        """Copy with the command line's ``--seed`` / ``--airframe`` / ``--init-s`` applied."""
        return replace(
            self,
            seed=self.seed if seed is None else seed,
            airframe=self.airframe if airframe is None else airframe,
            init_s=self.init_s if init_s is None else init_s,
        )


def _disturbance(d: dict[str, Any]) -> Disturbance:
    return Disturbance(
        t_s=float(d["t_s"]),
        kind=d["type"],
        axis=AXIS_INDEX.get(d.get("axis", "x"), 0),
        force_n=float(d.get("force_n", 0.0)),
        duration_s=float(d.get("duration_s", 0.0)),
        gust_ned_mps=tuple(d.get("gust_ned_mps", (0.0, 0.0, 0.0))),  # type: ignore[arg-type]
        rise_s=float(d.get("rise_s", 1.0)),
        hold_s=float(d.get("hold_s", 0.0)),
        offset_m=float(d.get("offset_m", 0.0)),
    )


def _poor_regions(items: list[dict[str, Any]], source: str) -> tuple[PoorRegion, ...]:
    if not items:
        return ()
    from sim.world import PoorRegion  # cv2: only when a scenario has poor regions

    out = []
    for i, r in enumerate(items):
        try:
            out.append(PoorRegion(r["kind"], float(r["north_min_m"]), float(r["north_max_m"]),
                                  float(r["east_min_m"]), float(r["east_max_m"])))
        except ValueError as exc:
            raise ConfigError(f"{source}: poor_regions[{i}]: {exc}") from None
    return tuple(out)


def scenario_from_dict(data: dict[str, Any], source: str = "<scenario>") -> Scenario:
    """Convert a validated scenario document."""
    wind = data.get("wind", {})
    turb = wind.get("turbulence", {"wind_at_6m_mps": 0.0, "severity": 0})
    home = data.get("home")
    kw: dict[str, Any] = {}
    for key in ("seed", "airframe", "world", "arm_at_s", "settle_s", "land_timeout_s",
                "description"):
        if key in data:
            kw[key] = data[key]
    return Scenario(
        name=data["name"],
        takeoff_alt_m=float(data["takeoff_alt_m"]),
        hover_s=float(data["hover_s"]),
        home=GeoOrigin(**home) if home else GeoOrigin(),
        wind=WindConfig(
            steady_ned_mps=tuple(wind.get("steady_ned_mps", (0.0, 0.0, 0.0))),  # type: ignore[arg-type]
            turbulence_wind_at_6m_mps=float(turb["wind_at_6m_mps"]),
            turbulence_severity=int(turb["severity"]),
        ),
        timeline=tuple(sorted((_disturbance(d) for d in data.get("timeline", [])),
                              key=lambda d: d.t_s)),
        poor_regions=_poor_regions(data.get("poor_regions", []), source),
        source=source,
        **kw,
    )


def load_scenario(path: str | Path) -> Scenario:
    """Load and validate a scenario JSON file; raises ``ConfigError`` naming the field.

    ``path`` is found by :func:`sim.airframe.resolve_data_file` (so ``scenarios/<name>.json``
    is the packaged copy when the working directory does not hold one). The scenario's
    ``airframe``, when it names a file next to the scenario (relative to the scenario's
    directory), becomes that file's path; otherwise it stays as written and
    :func:`sim.airframe.load_airframe` finds it (the working directory, then the packaged
    ``airframes/``).
    """
    found = resolve_data_file(path)
    data = load_validated(found, "scenario")
    ref = data.get("airframe")
    if isinstance(ref, str) and not Path(ref).is_absolute() and (found.parent / ref).is_file():
        data = {**data, "airframe": str((found.parent / ref).resolve())}
    return scenario_from_dict(data, str(path))
