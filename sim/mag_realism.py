"""Magnetometer realism: hard and soft iron left by the calibration, and motor-current
interference (a profile's ``mag`` section, schema ``wire/schemas/realism.schema.json``).

The reading of :class:`sim.sensors.Magnetometer` (the Earth field rotated into the body,
plus the part's white noise) becomes

    m = (I + S) m_sensor + h + k i_rel

with, per seed (drawn once, in a fixed order, so switching one effect off leaves the other
draws where they were):

- ``h`` [gauss, body FRD], the hard iron the flight stack's calibration left: each axis
  uniform within +-``hard_iron.residual_tolerance``;
- ``S`` [-], the soft iron (and the axes' gain mismatch) it left: a symmetric matrix, each
  of its six entries uniform within +-``soft_iron.residual_tolerance``;
- ``k`` [gauss], the field the power wiring, ESCs and motors add at the reference current:
  a direction uniform on the sphere, a length of ``u x interference_at_reference`` times
  the Earth field's magnitude, u uniform in [0, 1]. The interference is linear in the
  current drawn (the premise of ArduPilot's current-based CompassMot), so it is scaled by
  ``i_rel``, the pack's current over the current at the reference throttle.

The current comes from :class:`sim.vehicle.Battery` when the vehicle's battery effect is on;
otherwise the rotors' shaft power over that at the reference throttle stands for it (a
constant voltage). Nothing here compensates: like a flight stack without CompassMot, the
autopilot is given the raw interference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

Vec3 = tuple[float, float, float]

#: the effects of the ``mag`` section, in profile order (``mag.<name>``)
MAG_EFFECTS: tuple[str, ...] = ("hard_iron", "soft_iron", "motor_interference")


@dataclass(frozen=True)
class MagRealism:
    """The magnetometer effects of a profile (units in the field names)."""

    part: str
    hard_iron_enabled: bool
    hard_iron_tolerance_gauss: float
    soft_iron_enabled: bool
    soft_iron_tolerance: float
    interference_enabled: bool
    interference_at_reference: float
    reference_throttle: float

    @property
    def any_enabled(self) -> bool:
        """True when any effect is on."""
        return self.hard_iron_enabled or self.soft_iron_enabled or self.interference_enabled


def mag_without(cfg: MagRealism, name: str) -> MagRealism:
    """``cfg`` with the effect ``name`` (one of :data:`MAG_EFFECTS`) switched off."""
    if name == "hard_iron":
        return replace(cfg, hard_iron_enabled=False)
    if name == "soft_iron":
        return replace(cfg, soft_iron_enabled=False)
    if name == "motor_interference":
        return replace(cfg, interference_enabled=False)
    raise ValueError(f"unknown realism effect 'mag.{name}'")


def _v(d: dict[str, Any]) -> float:
    return float(d["value"])


def mag_from_dict(m: dict[str, Any]) -> MagRealism:
    """A validated profile's ``mag`` section as :class:`MagRealism`."""
    hi, si, mi = m["hard_iron"], m["soft_iron"], m["motor_interference"]
    return MagRealism(
        part=m["part"],
        hard_iron_enabled=hi["enabled"], hard_iron_tolerance_gauss=_v(hi["residual_tolerance"]),
        soft_iron_enabled=si["enabled"], soft_iron_tolerance=_v(si["residual_tolerance"]),
        interference_enabled=mi["enabled"],
        interference_at_reference=_v(mi["interference_at_reference"]),
        reference_throttle=_v(mi["reference_throttle"]),
    )


@dataclass(frozen=True)
class RealisedMag:
    """One seed's draw: hard iron ``h`` [gauss, FRD], soft iron ``S`` (row-major 3x3, [-]),
    the interference field at the reference current ``k`` [gauss, FRD]."""

    hard_iron_frd_gauss: Vec3
    soft_iron: tuple[Vec3, Vec3, Vec3]
    interference_frd_gauss: Vec3


def realise_mag(cfg: MagRealism, earth_field_gauss: float,
                rng: np.random.Generator) -> RealisedMag:
    """Draw one vehicle's errors. Every draw happens whichever effects are on (fixed order:
    hard iron, soft iron, interference direction and size), so an ablation moves no other."""
    u_h = rng.uniform(-1.0, 1.0, 3)
    u_s = rng.uniform(-1.0, 1.0, 6)
    d = rng.standard_normal(3)
    u_k = rng.random()
    zero: Vec3 = (0.0, 0.0, 0.0)
    h = _vec3(cfg.hard_iron_tolerance_gauss * u_h) if cfg.hard_iron_enabled else zero
    if cfg.soft_iron_enabled:
        a = cfg.soft_iron_tolerance * u_s
        s = (_vec3(a[[0, 3, 4]]), _vec3(a[[3, 1, 5]]), _vec3(a[[4, 5, 2]]))
    else:
        s = (zero, zero, zero)
    n = float(np.linalg.norm(d))
    k = (_vec3(d / n * (u_k * cfg.interference_at_reference * earth_field_gauss))
         if cfg.interference_enabled and n > 0.0 else zero)
    return RealisedMag(h, s, k)


def _vec3(a: np.ndarray) -> Vec3:
    return (float(a[0]), float(a[1]), float(a[2]))


class RealisticMag:
    """A seed's magnetometer errors applied to a reading (see the module docstring).

    ``reference_power_w``: the rotors' total shaft power at the reference throttle [W];
    ``reference_current_a``: the pack's current there [A] (None without a battery model).
    """

    def __init__(self, cfg: MagRealism, earth_field_gauss: float, rng: np.random.Generator,
                 reference_power_w: float, reference_current_a: float | None = None) -> None:
        if not reference_power_w > 0.0:
            raise ValueError(f"reference_power_w must be > 0, got {reference_power_w!r}")
        self.cfg = cfg
        self.draw = realise_mag(cfg, earth_field_gauss, rng)
        self._p_ref_w = reference_power_w
        self._i_ref_a = reference_current_a
        self.interference_frd_gauss: Vec3 = (0.0, 0.0, 0.0)

    def relative_current(self, shaft_power_w: float, current_a: float | None) -> float:
        """The current over the reference current [-]: the pack's current when given (and a
        reference current is known), else the shaft power over the reference power."""
        if current_a is not None and self._i_ref_a:
            return max(0.0, current_a) / self._i_ref_a
        return max(0.0, shaft_power_w) / self._p_ref_w

    def apply(self, m_frd_gauss: Vec3, shaft_power_w: float,
              current_a: float | None = None) -> Vec3:
        """The reading [gauss, body FRD] with the seed's errors at this load."""
        (s0, s1, s2), h, k = (self.draw.soft_iron, self.draw.hard_iron_frd_gauss,
                              self.draw.interference_frd_gauss)
        x, y, z = m_frd_gauss
        r = self.relative_current(shaft_power_w, current_a)
        self.interference_frd_gauss = (k[0] * r, k[1] * r, k[2] * r)
        return ((1.0 + s0[0]) * x + (s0[1] * y + s0[2] * z) + h[0] + k[0] * r,
                (1.0 + s1[1]) * y + (s1[0] * x + s1[2] * z) + h[1] + k[1] * r,
                (1.0 + s2[2]) * z + (s2[0] * x + s2[1] * y) + h[2] + k[2] * r)


def reference_shaft_power_w(torque_coeffs_nm_per_rad2s2: tuple[float, ...] | list[float],
                            omega_max_rad_s: float, throttle: float) -> float:
    """The rotors' total shaft power [W] with every rotor at ``throttle`` x its top speed
    (the rotor speed is linear in the command: :class:`sim.vehicle.RealisticRotors`)."""
    w = throttle * omega_max_rad_s
    return float(sum(kq * w ** 3 for kq in torque_coeffs_nm_per_rad2s2))


def field_magnitude_gauss(field_ned_gauss: Vec3) -> float:
    """|B| [gauss]."""
    return math.sqrt(sum(c * c for c in field_ned_gauss))
