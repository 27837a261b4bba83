"""Scripted disturbances: force impulses, held forces and gusts on a sim-time schedule.

Contract: ``DisturbanceSchedule.update(time_s)`` returns the disturbance force [N] on the
vehicle's CG in local NED at that sim time, and the gusts that start at this step (the
plant turns them into JSBSim cosine gusts). Times in the scenario count from the hover
start; the schedule is given that offset. Faults: ``vision_blocked(time_s)`` says whether a
vision dropout is on, ``baro_offset_m(time_s)`` the pressure-altitude step [m] in force.
"""

from __future__ import annotations

from sim.scenario import Disturbance


class DisturbanceSchedule:
    """Sim-time schedule of a scenario's timeline (pushes, pulls, gusts)."""

    def __init__(self, timeline: tuple[Disturbance, ...], t0_s: float) -> None:
        self._forces = [d for d in timeline if d.kind in ("impulse", "hold_force")]
        self._gusts = sorted((d for d in timeline if d.kind == "gust"), key=lambda d: d.t_s)
        self._dropouts = [d for d in timeline if d.kind == "vision_dropout"]
        self._baro_steps = [d for d in timeline if d.kind == "baro_step"]
        self._t0 = t0_s
        self._next_gust = 0

    def update(self, time_s: float) -> tuple[tuple[float, float, float], list[Disturbance]]:
        """Force [N] (NED) acting at ``time_s`` and the gusts starting now."""
        f = [0.0, 0.0, 0.0]
        rel = time_s - self._t0
        for d in self._forces:
            if d.t_s <= rel < d.end_s:
                f[d.axis] += d.force_n
        started: list[Disturbance] = []
        while self._next_gust < len(self._gusts) and self._gusts[self._next_gust].t_s <= rel:
            started.append(self._gusts[self._next_gust])
            self._next_gust += 1
        return (f[0], f[1], f[2]), started

    def vision_blocked(self, time_s: float) -> bool:
        """True while a vision dropout is on at sim time ``time_s`` [s]."""
        rel = time_s - self._t0
        return any(d.t_s <= rel < d.end_s for d in self._dropouts)

    def baro_offset_m(self, time_s: float) -> float:
        """Sum of the pressure-altitude steps [m] in force at sim time ``time_s`` [s]."""
        rel = time_s - self._t0
        return sum(d.offset_m for d in self._baro_steps if d.t_s <= rel < d.end_s)
