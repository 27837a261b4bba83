"""Which loops fly and which restart: the commander's side of the flight core (no I/O).

As PX4's commander publishes ``vehicle_control_mode`` and the controllers restart on its
changes, :func:`control_mode` says, from the commander's state, what the loops do this
tick, and :class:`ResetPolicy` turns the sequence of modes into the restarts of the
reference model, the NDI integrators and the rate integrators. ``FlightCore.tick`` only
carries them out; the rules are tested here without a flight core.

The rules:

- the loops take over (armed with the controller active, after not): the reference
  restarts on the vehicle (its position and velocity), the NDI integrals and the rate
  integrals are cleared, so nothing from before is flown;
- x/y is not controlled (ALTCTL, a height-only OFFBOARD setpoint, no x/y estimate): each
  tick the x/y reference rides on the vehicle and the NDI x/y integral is cleared, so x/y
  control resumes without a jump or a wound-up integral;
- the reference is not flown (OFFBOARD acceleration or attitude): each tick the
  reference restarts on the vehicle once the tick's setpoint is out, so position control
  resumes from where the vehicle is.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class ControlMode:
    """What the loops do this tick.

    active: armed with the controller active (the loops fly the motors).
    xy_controlled: the x/y position is controlled (not ALTCTL, not a height-only
      setpoint, an x/y estimate there).
    acceleration: OFFBOARD acceleration: the setpoint is the pseudo-control, the
      reference is not flown.
    attitude: OFFBOARD attitude: the target goes to the attitude loop, no NDI.
    """

    active: bool
    xy_controlled: bool
    acceleration: bool = False
    attitude: bool = False

    @property
    def reference_flown(self) -> bool:
        """The reference model's output is what the position loop flies."""
        return not (self.acceleration or self.attitude)


def control_mode(armed: bool, controller_active: bool, xy_free: bool, xy_ok: bool,
                 acceleration: bool, attitude: bool) -> ControlMode:
    """The control mode from the commander's state: ``xy_free`` (the mode leaves x/y
    free), ``xy_ok`` (an x/y estimate to fly on), an OFFBOARD ``acceleration`` or
    ``attitude`` target in force."""
    # one of 16 immutable values, made once (a frozen dataclass's __init__ at 1 kHz costs)
    return _MODES[(bool(armed and controller_active), not (xy_free or not xy_ok),
                   bool(acceleration), bool(attitude))]


@dataclass(frozen=True, slots=True)
class ControlResets:
    """The restarts one tick carries out (see the module docstring).

    start: reference on the vehicle, NDI integrals and rate integrals cleared, before the
      tick's loops run.
    hold_xy: x/y reference on the vehicle and NDI x/y integral cleared, before the
      reference is advanced.
    follow: reference restarted on the vehicle after the tick's setpoint is out.
    """

    start: bool = False
    hold_xy: bool = False
    follow: bool = False


NONE = ControlResets()
_MODES = {(a, xy, acc, att): ControlMode(a, xy, acc, att)
          for a in (False, True) for xy in (False, True)
          for acc in (False, True) for att in (False, True)}
_RESETS = {(st, hx, fo): ControlResets(st, hx, fo)
           for st in (False, True) for hx in (False, True) for fo in (False, True)}


class ResetPolicy:
    """The restarts from the sequence of control modes; remembers whether the loops flew
    the last tick."""

    def __init__(self) -> None:
        self.was_active = False

    def step(self, mode: ControlMode) -> ControlResets:
        """This tick's restarts for ``mode`` (none while the loops do not fly)."""
        start = mode.active and not self.was_active
        self.was_active = mode.active
        if not mode.active:
            return NONE
        return _RESETS[(start, not mode.xy_controlled, not mode.reference_flown)]
