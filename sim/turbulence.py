"""Low-altitude Dryden turbulence (MIL-F-8785C, Sec. 3.7.2.3), evaluated at the height above
the ground, as a pure core: ``update(dt_s, height_agl_m, airspeed_mps)`` gives the gust
velocity [m/s, NED] to add to the steady wind.

Why not JSBSim's own (``atmosphere/turb-type`` 3, "Milspec"): JSBSim evaluates the
MIL-F-8785C scale lengths and intensities at the altitude above *sea level*
(``FGWinds::Run`` passes ``AltitudeASL``). At a site 488 m above the sea (the scenarios'
home) that is 1600 ft, in the spec's 1000-2000 ft blend: a vertical scale length of
about 440 m instead of the height over the ground (3.3 m at the outdoor hover) and a vertical
intensity of about 2 m/s instead of 0.1 W20 = 0.6 m/s. A hovering vehicle then sat in
updrafts or downdrafts of 2-4 m/s held for tens of seconds (measured over hover_outdoor
seeds 29 and 38: a 3.3 m/s downdraft and a 1.0 m/s updraft, each the mean of 15 s), which
no flight 3 m over a field meets.

The model (h the height above the ground in ft, clipped to [10, 1000] ft, the range the
spec's low-altitude figures are given for; W20 the wind speed at 20 ft):

- scale lengths: ``L_w = h``, ``L_u = L_v = h / (0.177 + 0.000823 h)^1.2`` [ft];
- intensities: ``sigma_w = 0.1 W20``, ``sigma_u = sigma_v = sigma_w / (0.177 + 0.000823
  h)^0.4``;
- u along the mean wind, v across it (to its right), w down; frozen turbulence crossed at
  the airspeed ``V`` (the vehicle's speed relative to the mean wind, at least
  ``min_airspeed_mps``);
- each component a first-order Gauss-Markov process with the correlation times of the
  first-order forms of MIL-HDBK-1797 as Yeager gives them (NASA CR-1998-206937, eqs.
  30-32): ``L_u / V`` for u, ``L_v / (2 V)`` for v and ``L_w / (2 V)`` for w, discretised
  exactly (``a = exp(-dt / tau)``, noise ``sigma sqrt(1 - a^2)``), so the variance is the
  spec's at any step size.

Not modelled: the turbulence's angular rates and its variation across the airframe (the
rotors see the CG's gust plus their own motion); the medium/high-altitude model (above
1000 ft, which no scenario here reaches, the 1000 ft figures are held).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: the international foot, exactly (sim.jsbsim_model's FT_PER_M is the same rounded to 10
#: digits; the seeded figures were flown with this one)
FT_PER_M = 1.0 / 0.3048
#: the spec's low-altitude range [ft]
MIN_HEIGHT_FT = 10.0
MAX_HEIGHT_FT = 1000.0
#: normal draws taken from the generator at a time (one per component and step)
_BLOCK = 3 * 1024


@dataclass(frozen=True)
class DrydenParams:
    """wind_at_6m_mps: W20, the mean wind speed 20 ft (6.1 m) above the ground [m/s], which
        sets the intensities (MIL-F-8785C: light 15 kn, moderate 30 kn, severe 45 kn);
    min_airspeed_mps: the lowest airspeed the frozen field is crossed at [m/s] (a vehicle
        hovering in still air would otherwise hold one gust for ever)."""

    wind_at_6m_mps: float
    min_airspeed_mps: float = 0.5

    def __post_init__(self) -> None:
        if not (math.isfinite(self.wind_at_6m_mps) and self.wind_at_6m_mps >= 0.0):
            raise ValueError(f"wind_at_6m_mps must be finite and >= 0, got {self.wind_at_6m_mps}")
        if not (math.isfinite(self.min_airspeed_mps) and self.min_airspeed_mps > 0.0):
            raise ValueError(f"min_airspeed_mps must be finite and > 0, got "
                             f"{self.min_airspeed_mps}")


@dataclass(frozen=True)
class DrydenScales:
    """The spec's figures at one height: scale lengths [m] and intensities [m/s]."""

    length_u_m: float
    length_w_m: float
    sigma_u_mps: float
    sigma_w_mps: float


def dryden_scales(height_agl_m: float, wind_at_6m_mps: float) -> DrydenScales:
    """MIL-F-8785C's low-altitude scale lengths and intensities at ``height_agl_m`` [m]
    (clipped to 10-1000 ft) for the wind ``wind_at_6m_mps`` [m/s] at 20 ft."""
    h_ft = min(max(height_agl_m * FT_PER_M, MIN_HEIGHT_FT), MAX_HEIGHT_FT)
    k = 0.177 + 0.000823 * h_ft
    sigma_w = 0.1 * wind_at_6m_mps
    return DrydenScales(length_u_m=h_ft / k ** 1.2 / FT_PER_M, length_w_m=h_ft / FT_PER_M,
                        sigma_u_mps=sigma_w / k ** 0.4, sigma_w_mps=sigma_w)


class DrydenTurbulence:
    """See the module docstring. ``rng`` is the only random source (one seed, one field)."""

    def __init__(self, params: DrydenParams, rng: np.random.Generator) -> None:
        self.p = params
        self._rng = rng
        self._noise = np.empty(0)
        self._k = 0
        # the three components along the mean wind, across it, down [m/s]
        self._u = self._v = self._w = 0.0
        self._started = False
        #: the gust of the last update [m/s, NED]
        self.gust_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def _draw(self) -> tuple[float, float, float]:
        if self._k >= self._noise.size:
            self._noise = self._rng.standard_normal(_BLOCK)
            self._k = 0
        k = self._k
        self._k = k + 3
        n = self._noise
        return float(n[k]), float(n[k + 1]), float(n[k + 2])

    def update(self, dt_s: float, height_agl_m: float, airspeed_mps: float,
               wind_azimuth_rad: float = 0.0) -> tuple[float, float, float]:
        """Advance by ``dt_s`` [s] at ``height_agl_m`` [m] crossing the field at
        ``airspeed_mps`` [m/s]; ``wind_azimuth_rad``: the direction the mean wind blows
        toward (from north, clockwise), along which u lies. Returns the gust [m/s, NED]."""
        sc = dryden_scales(height_agl_m, self.p.wind_at_6m_mps)
        nu, nv, nw = self._draw()
        if not self._started:
            # start in the stationary distribution, not at rest
            self._started = True
            self._u = sc.sigma_u_mps * nu
            self._v = sc.sigma_u_mps * nv
            self._w = sc.sigma_w_mps * nw
        else:
            v = max(airspeed_mps, self.p.min_airspeed_mps) if math.isfinite(airspeed_mps) \
                else self.p.min_airspeed_mps
            a_u = math.exp(-dt_s * v / sc.length_u_m)
            a_v = math.exp(-dt_s * 2.0 * v / sc.length_u_m)
            a_w = math.exp(-dt_s * 2.0 * v / sc.length_w_m)
            self._u = a_u * self._u + sc.sigma_u_mps * math.sqrt(1.0 - a_u * a_u) * nu
            self._v = a_v * self._v + sc.sigma_u_mps * math.sqrt(1.0 - a_v * a_v) * nv
            self._w = a_w * self._w + sc.sigma_w_mps * math.sqrt(1.0 - a_w * a_w) * nw
        c, s = math.cos(wind_azimuth_rad), math.sin(wind_azimuth_rad)
        self.gust_ned_mps = (c * self._u - s * self._v, s * self._u + c * self._v, self._w)
        return self.gust_ned_mps
