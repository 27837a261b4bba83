"""The companion's VSLAM (component 197): MAVSDK has no such plugin; this one is shaped
like the others.

:class:`Vslam` sends MAV_CMD_VSLAM_INIT (with the climb between the two views [m]) and
MAV_CMD_VSLAM_RESET to the companion through the autopilot's forwarding, waits for the
COMMAND_ACK and then for the companion's VS_STATE (NAMED_VALUE_FLOAT) to show the state the
command causes, and reads one full cycle of its status values
(:class:`~gcs_cli.telemetry.VslamStatus`). :attr:`Vslam.waypoints` is the companion's
mission (:class:`~gcs_cli.mission.Mission` on component 197). A refusal, a silent
companion or a state that does not come raises :class:`VslamError`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from gcs_cli.connection import MAV_COMP_ID_VIO, Connection, Result, VehicleError, check_ack
from gcs_cli.mission import Mission
from gcs_cli.telemetry import VS_STATE_NAMES, VslamStatus
from wire.vio import MAV_CMD_VSLAM_INIT, MAV_CMD_VSLAM_RESET, NAMED_VALUES, VS_STATE_CODES


@dataclass(frozen=True)
class VslamReport:
    """What a VSLAM command did: a sentence and the status seen afterwards."""

    summary: str
    status: VslamStatus


class VslamError(VehicleError):
    """The companion's VSLAM commands and status."""


class Vslam:
    """VSLAM init/reset on the companion (component 197), its status, and its waypoints
    (:attr:`waypoints`); commands return a :class:`VslamReport` or raise
    :class:`VslamError`."""

    def __init__(self, conn: Connection) -> None:
        self.conn = conn
        #: the companion's own mission (local NED waypoints it flies in OFFBOARD)
        self.waypoints = Mission(conn, MAV_COMP_ID_VIO)

    def _wait_state(self, states: set[int], after: int, deadline: float, what: str) -> None:
        c = self.conn

        def ok(m: Any) -> bool:
            return (m.get_type() == "NAMED_VALUE_FLOAT" and m.get_srcComponent()
                    == MAV_COMP_ID_VIO and str(m.name) == "VS_STATE"
                    and c.named_count > after and int(round(m.value)) in states)

        names = "/".join(VS_STATE_NAMES.get(s, str(s)) for s in sorted(states))
        try:
            c.wait(ok, max(0.0, deadline - time.monotonic()), what, VslamError)
        except VslamError:
            last = c.named_values.get("VS_STATE")
            seen = (VS_STATE_NAMES.get(int(last.value), str(last.value)) if last
                    else "no VS_STATE received")
            raise VslamError(Result.TIMEOUT, f"{what}: VS_STATE did not become {names} "
                             f"(last: {seen})") from None

    def _command(self, cmd: int, params: Sequence[float], what: str, timeout_s: float,
                 states: set[int]) -> VslamReport:
        c = self.conn
        t0 = time.monotonic()
        deadline = t0 + timeout_s
        c.wait_vehicle(timeout_s)
        ack = c.command(cmd, params, component=MAV_COMP_ID_VIO,
                        timeout_s=min(5.0, max(0.5, deadline - time.monotonic())))
        if ack.result == Result.TIMEOUT:
            raise VslamError(Result.TIMEOUT, f"{what}: no answer from the companion "
                             f"(component {MAV_COMP_ID_VIO}): is it running?", ack.reason)
        check_ack(ack, what, VslamError)
        after = c.named_count
        self._wait_state(states, after, deadline, what)
        st = VslamStatus.of(c.named_values)
        return VslamReport(f"{what} accepted; VSLAM {st.state.replace('_', ' ')}", st)

    def init(self, climb_m: float | None = None, timeout_s: float = 10.0) -> VslamReport:
        """Start the initialisation (climb ``climb_m`` [m], None: the companion's default);
        done when VS_STATE shows initialising or tracking."""
        if climb_m is not None and not (math.isfinite(climb_m) and climb_m > 0):
            raise VslamError(Result.INVALID_ARGUMENT, f"climb {climb_m} m: must be positive")
        return self._command(MAV_CMD_VSLAM_INIT, (climb_m if climb_m is not None
                                                  else math.nan,), "VSLAM init", timeout_s,
                             {VS_STATE_CODES["initialising"], VS_STATE_CODES["tracking"]})

    def reset(self, timeout_s: float = 10.0) -> VslamReport:
        """Drop the map and the scale; done when VS_STATE shows not initialised or
        initialising (re-initialisation starts at once when airborne)."""
        return self._command(MAV_CMD_VSLAM_RESET, (), "VSLAM reset", timeout_s,
                             {VS_STATE_CODES["not_initialised"],
                              VS_STATE_CODES["initialising"]})

    def status(self, timeout_s: float = 3.0) -> VslamStatus:
        """One full cycle of the companion's status values."""
        c = self.conn
        deadline = time.monotonic() + timeout_s
        first = c.named_count
        seen: set[str] = set()
        cycles = 0
        while seen < set(NAMED_VALUES) and cycles < 2:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            m = c.recv(min(0.2, left))
            if (m is not None and m.get_type() == "NAMED_VALUE_FLOAT"
                    and m.get_srcComponent() == MAV_COMP_ID_VIO):
                seen.add(str(m.name))
                cycles += str(m.name) == "VS_STATE"
        if c.named_count == first or "VS_STATE" not in c.named_values:
            raise VslamError(Result.TIMEOUT, f"no VSLAM status (NAMED_VALUE_FLOAT VS_STATE "
                             f"from component {MAV_COMP_ID_VIO}) within {timeout_s:g} s: is "
                             "the companion running?")
        return VslamStatus.of(c.named_values)
