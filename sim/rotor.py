"""First-order motor model: the core between actuator commands and rotor forces.

Contract: commands are PX4 HIL_ACTUATOR_CONTROLS motor outputs in [0, 1]; the commanded
rotor speed is ``max(omega_min, u * omega_max)`` when armed (idle at ``omega_min``, so thrust
is ``CT * u**2``, PX4's THR_MDL_FAC = 1) and 0 when disarmed;
the actual speed follows it with time constant ``tau``; rotor thrust is ``k_t omega^2``
[N] along body -z and reaction torque ``k_q omega^2`` [N m] about body z.
"""

from __future__ import annotations

import math

from sim.airframe import Airframe


class RotorModel:
    """All rotors of an airframe; ``update(dt_s, commands, armed)`` advances the motors."""

    def __init__(self, af: Airframe) -> None:
        rc = af.rotor
        self._kt = rc.thrust_coeff_n_per_rad2s2
        self._kq = rc.torque_coeff_nm_per_rad2s2
        self._wmin = rc.omega_min_rad_s
        self._wmax = rc.omega_max_rad_s
        self._tau = rc.time_constant_s
        self._signs = [r.yaw_sign for r in af.rotors]
        self.omega_rad_s: list[float] = [0.0] * len(af.rotors)
        self.thrust_n: list[float] = [0.0] * len(af.rotors)
        self.yaw_torque_nm = 0.0

    def update(self, dt_s: float, commands: list[float] | tuple[float, ...], armed: bool) -> None:
        """Advance every motor by ``dt_s`` toward its commanded speed (exact first order)."""
        alpha = 1.0 - math.exp(-dt_s / self._tau)
        kt, kq = self._kt, self._kq
        torque = 0.0
        om = self.omega_rad_s
        th = self.thrust_n
        for i in range(len(om)):
            u = commands[i] if i < len(commands) else 0.0
            if not armed or u != u:  # NaN means "not set": motor off
                target = 0.0
            else:
                u = 0.0 if u < 0.0 else (1.0 if u > 1.0 else u)
                target = u * self._wmax
                if target < self._wmin:
                    target = self._wmin
            w = om[i] + alpha * (target - om[i])
            om[i] = w
            th[i] = kt * w * w
            torque += self._signs[i] * kq * w * w
        self.yaw_torque_nm = torque
