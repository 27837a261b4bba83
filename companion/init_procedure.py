"""The paper's VSLAM initialisation as a pure state machine (Sec. IV-B, PTAM's stereo init).

first view -> a small climb the companion commands -> second view -> map -> back down to the
hover height. The climb is a translation along the camera's axis, which the initialiser
handles as a homography; it also excites the scale EKF vertically (Sec. IV-C), which is
what makes the scale observable.

``update(time_usec, height_up_m)`` is called once per processed frame with the vehicle's
height; it returns the :class:`InitStep` telling the caller what to do with this frame
(make it the first keyframe, finish on it) and which height to command. The caller owns the
tracker and reports the outcome of ``finish_initialisation`` with :meth:`finished`.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass


class InitPhase(enum.Enum):
    """Where the procedure is."""

    IDLE = "idle"
    STREAM = "stream"  # height setpoints streamed before OFFBOARD is requested
    CLIMB = "climb"
    DONE = "done"
    FAILED = "failed"


class InitAction(enum.Enum):
    """What the caller does with the current frame."""

    NONE = "none"
    START = "start"  # tracker.start_initialisation() before processing this frame
    FINISH = "finish"  # tracker.finish_initialisation() after processing this frame
    REQUEST_OFFBOARD = "request_offboard"  # ask the autopilot for OFFBOARD (stream is up)


@dataclass(frozen=True)
class InitParams:
    """Tuning of the procedure.

    climb_m: height gained between the two views, at least [m]. The climb is also what
        makes the scale observable (Sec. IV-C): the scale's first estimate is the map's
        height over the metric one, whose error (the pressure's drift since the ground and
        its noise, a few cm) falls as a share with the climb. In the ideal world 0.5 m from
        1.4 m put all 20 indoor Table I seeds within 2 % (0.3 m left one at 2.40 %); in the
        realistic world (drawn IMU and vehicle, the accelerometer's bias wandering) 0.5 m
        left indoor seeds 6, 8, 9 and 10 at 2.2-3.9 % 2 s after the map, their EKF's own
        sigma 2.6-3.6 %, and 1.0 m brought the same four to 0.2-1.4 %.
    climb_per_height: and at least this fraction of the height it starts from [-]: the
        two views' parallax is the climb over the height, so a fixed climb that makes a map
        at 1.4 m gives an ill-conditioned pair at 3.3 m (0.2: 0.66 m at 3.3 m).
    stream_s: height setpoints streamed before OFFBOARD is asked for [s] (PX4's rule).
    settle_band_m: the climb is complete within this of its target [m], at least;
    settle_band_per_climb: and within this fraction of the climb [-] when that is more. The
        band only says that the climb is over: the map takes the motion that happened (the
        homography's decomposition) and the scale EKF the heights that were flown, so a
        climb 10 % short or long costs nothing, while a band tighter than the height's
        noise never holds. With inflow through the rotors in outdoor turbulence (z RMS
        about 10 cm) a 3 cm band held for 0.3 s timed out the climb and retried it
        (hover_outdoor seed 1: the second attempt's map had 104 points and was lost).
    settle_s: and after holding there this long [s].
    timeout_s: give up when the climb has not completed in this long [s].
    attempts: tries before the procedure fails (each retry climbs again).
    """

    climb_m: float = 1.0
    climb_per_height: float = 0.2
    stream_s: float = 0.3
    settle_band_m: float = 0.03
    settle_band_per_climb: float = 0.1
    settle_s: float = 0.3
    timeout_s: float = 6.0
    attempts: int = 3


@dataclass(frozen=True)
class InitStep:
    """The procedure's output for one frame: an action, the height to command [m, up]
    (NaN: no height setpoint from the procedure) and what the vehicle should tell the
    ground station ("" when nothing happened: an attempt given up is said here)."""

    action: InitAction
    height_sp_up_m: float
    text: str = ""


class InitProcedure:
    """See the module docstring."""

    def __init__(self, params: InitParams | None = None) -> None:
        self.p = params if params is not None else InitParams()
        self.phase = InitPhase.IDLE
        self.message = ""
        self.hover_height_up_m = math.nan
        self.attempt = 0
        self._t0_usec = 0
        self._settled_usec: int | None = None
        self._target_up_m = math.nan
        self._climb_m = self.p.climb_m

    @property
    def active(self) -> bool:
        """True while the procedure commands the vehicle."""
        return self.phase in (InitPhase.STREAM, InitPhase.CLIMB)

    def start(self, time_usec: int, height_up_m: float, climb_m: float = math.nan) -> bool:
        """Begin at the current height [m, up]; returns False (with :attr:`message`) when
        already running or the height is unknown."""
        if self.active:
            self.message = "initialisation already running"
            return False
        if not math.isfinite(height_up_m):
            self.message = "no height estimate from the autopilot"
            return False
        self._climb_m = climb_m if math.isfinite(climb_m) and climb_m > 0 else max(
            self.p.climb_m, self.p.climb_per_height * height_up_m)
        self.hover_height_up_m = height_up_m
        self.attempt = 1
        self._begin(time_usec, InitPhase.STREAM)
        self.message = "streaming height setpoints"
        return True

    def _begin(self, time_usec: int, phase: InitPhase) -> None:
        self.phase = phase
        self._t0_usec = time_usec
        self._settled_usec = None
        self._target_up_m = self.hover_height_up_m

    @property
    def settle_band_m(self) -> float:
        """The band around the target height within which the climb counts as done [m]."""
        return max(self.p.settle_band_m, self.p.settle_band_per_climb * self._climb_m)

    def cancel(self, why: str) -> None:
        """Stop (reset from the ground, vision gone)."""
        if self.active:
            self.phase = InitPhase.FAILED
            self.message = why

    def update(self, time_usec: int, height_up_m: float) -> InitStep:
        """One frame at ``time_usec`` with the vehicle's height [m, up]."""
        p = self.p
        if self.phase == InitPhase.STREAM:
            elapsed_s = (time_usec - self._t0_usec) * 1e-6
            at_hover = abs(height_up_m - self.hover_height_up_m) < 2.0 * self.settle_band_m
            if elapsed_s > p.timeout_s:
                self.phase = InitPhase.FAILED
                self.message = "could not hold the height to start the initialisation"
                return InitStep(InitAction.NONE, self.hover_height_up_m)
            if elapsed_s >= p.stream_s and at_hover:
                self._begin(time_usec, InitPhase.CLIMB)
                self._target_up_m = self.hover_height_up_m + self._climb_m
                self.message = f"first view taken, climbing {self._climb_m:.2f} m"
                return InitStep(InitAction.START, self._target_up_m)
            action = InitAction.REQUEST_OFFBOARD if time_usec > self._t0_usec else InitAction.NONE
            return InitStep(action, self.hover_height_up_m)
        if self.phase == InitPhase.CLIMB:
            if abs(height_up_m - self._target_up_m) < self.settle_band_m:
                if self._settled_usec is None:
                    self._settled_usec = time_usec
                if (time_usec - self._settled_usec) * 1e-6 >= p.settle_s:
                    return InitStep(InitAction.FINISH, self._target_up_m)
            else:
                self._settled_usec = None
            if (time_usec - self._t0_usec) * 1e-6 > p.timeout_s:
                self.finished(time_usec, False, "the climb did not complete")
                return InitStep(InitAction.NONE, self._target_up_m, self.message)
            return InitStep(InitAction.NONE, self._target_up_m)
        if self.phase == InitPhase.DONE:
            return InitStep(InitAction.NONE, self.hover_height_up_m)
        return InitStep(InitAction.NONE, math.nan)

    def finished(self, time_usec: int, success: bool, message: str) -> None:
        """The caller's outcome of ``finish_initialisation``: done, or retry from here."""
        if self.phase != InitPhase.CLIMB:
            return
        if success:
            self.phase = InitPhase.DONE
            self.message = "map initialised"
            return
        if self.attempt >= self.p.attempts:
            self.phase = InitPhase.FAILED
            self.message = f"initialisation failed after {self.attempt} attempts: {message}"
            return
        # retry: back to the hover height, then climb again from there
        self.attempt += 1
        self._begin(time_usec, InitPhase.STREAM)
        self.message = f"attempt {self.attempt - 1} failed ({message}); retrying"
