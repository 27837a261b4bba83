"""A rotor's thrust with the air flowing through it: blade-element and momentum theory.

At a fixed rotor speed a fixed-pitch rotor's thrust falls when it climbs (more air flows
through the disc, the blades meet it at a smaller angle) and rises in edgewise flow (the
disc meets fresh air: translational lift). :class:`InflowThrust` gives the thrust's ratio
to its hover value for the air-relative velocity at the hub, so that it multiplies the
plant's ``k_t omega^2``:

- blade element, linear twist, uniform inflow (Leishman, *Principles of Helicopter
  Aerodynamics*, 2nd ed., ch. 3 and 5), the twisted blade taken at its three-quarter-radius
  pitch (the mu^2 term is then the untwisted blade's; at the mu < 0.05 of a Pelican in
  wind the difference is under 0.1 % of the thrust):
  ``C_T = (sigma a / 2) (theta_75 (1 + 3/2 mu^2) / 3 - lambda / 2)``;
- momentum, Glauert's inflow (ch. 2 and 5): ``lambda = lambda_c + C_T / (2 sqrt(mu^2 +
  lambda^2))``;

with ``lambda_c = V_climb / (Omega R)`` the axial and ``mu = V_edge / (Omega R)`` the
edgewise velocity ratios. ``theta_75 = atan(pitch / (2 pi 0.75 R))`` is the propeller's
geometric pitch angle at three quarters of the radius; ``sigma a`` follows from the hover
thrust coefficient ``C_T0 = k_t / (rho pi R^4)`` at ``lambda = sqrt(C_T0 / 2)``, so that the
hover thrust is the airframe's ``k_t omega^2`` exactly.

The momentum solution does not hold in the vortex-ring state (descent at a large share of
the hover induced velocity): the axial ratio is held at no less than ``-0.5 lambda_h``
(a descent at half the hover induced velocity, about 2.8 m/s for the Pelican), beyond which
this model says nothing. The torque's change with the inflow is not modelled.
"""

from __future__ import annotations

import math

#: the lowest axial velocity ratio modelled, as a share of the hover inflow (see above)
VORTEX_RING_LIMIT = -0.5


class InflowThrust:
    """Thrust ratio ``T / (k_t omega^2)`` of one rotor for the air through it.

    ``thrust_coeff_n_per_rad2s2``: the rotor's ``k_t`` [N/(rad/s)^2]; ``radius_m``: its
    radius [m]; ``pitch_m``: the propeller's geometric pitch [m] (the advance per turn);
    ``air_density_kg_m3``: the air's density [kg/m^3].
    """

    def __init__(self, thrust_coeff_n_per_rad2s2: float, radius_m: float, pitch_m: float,
                 air_density_kg_m3: float = 1.225) -> None:
        for name, v in (("thrust_coeff_n_per_rad2s2", thrust_coeff_n_per_rad2s2),
                        ("radius_m", radius_m), ("pitch_m", pitch_m),
                        ("air_density_kg_m3", air_density_kg_m3)):
            if not (v > 0.0 and math.isfinite(v)):
                raise ValueError(f"InflowThrust: {name} must be finite and > 0, got {v!r}")
        self.radius_m = radius_m
        self.ct0 = thrust_coeff_n_per_rad2s2 / (air_density_kg_m3 * math.pi * radius_m ** 4)
        self.lambda_h = math.sqrt(0.5 * self.ct0)
        self.theta_75_rad = math.atan(pitch_m / (2.0 * math.pi * 0.75 * radius_m))
        margin = self.theta_75_rad / 3.0 - 0.5 * self.lambda_h
        if not margin > 0.0:
            raise ValueError(
                f"InflowThrust: a pitch of {pitch_m:g} m cannot give the hover thrust "
                f"coefficient {self.ct0:.4g} (theta_75 = {self.theta_75_rad:.4f} rad)")
        #: solidity times lift-curve slope [1/rad]
        self.sigma_a = 2.0 * self.ct0 / margin
        self._lam = self.lambda_h
        #: half of sigma a [1/rad] and the lowest axial velocity ratio modelled [-]
        self.half_sigma_a = 0.5 * self.sigma_a
        self.lam_c_min = VORTEX_RING_LIMIT * self.lambda_h

    def ratio(self, climb_mps: float, edgewise_mps: float, omega_rad_s: float) -> float:
        """The thrust over its hover value at this rotor speed [-] for the hub's velocity
        relative to the air: ``climb_mps`` along the rotor axis (positive: the rotor moves
        towards its thrust), ``edgewise_mps`` in the disc's plane (>= 0). Two Newton steps
        on the inflow from the last call's (the inflow changes little in 1 ms). The
        equations are :func:`sim.realism_kernels.inflow_ratio`'s, which the realised
        vehicle's compiled rotor step runs per rotor."""
        from sim.realism_kernels import inflow_ratio

        r, self._lam = inflow_ratio(self._lam, climb_mps, edgewise_mps, omega_rad_s,
                                    self.radius_m, self.lam_c_min, self.half_sigma_a,
                                    self.theta_75_rad, self.ct0)
        return float(r)

    def solve(self, climb_mps: float, edgewise_mps: float, omega_rad_s: float) -> float:
        """:meth:`ratio` iterated to convergence (for tests and tables; no warm start)."""
        self._lam = self.lambda_h
        r = self.ratio(climb_mps, edgewise_mps, omega_rad_s)
        for _ in range(50):
            prev, r = r, self.ratio(climb_mps, edgewise_mps, omega_rad_s)
            if abs(r - prev) < 1e-14:
                break
        return r
