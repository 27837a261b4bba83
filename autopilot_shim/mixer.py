"""Control allocation for multirotors (PX4 ``CA_ROTORn_*`` geometry, ``THR_MDL_FAC``).

Effectiveness. Rotor ``i`` at ``r_i = (px, py, 0)`` [m] in body FRD produces the force
``F_i = (0, 0, -f_i)`` (thrust along body -z) and a reaction torque ``km_i f_i`` about body
z. Its moment ``r_i x F_i = (-py f_i, px f_i, 0)``, so

    [T, tau_x, tau_y, tau_z]^T = B f,   B[:, i] = (1, -py_i, px_i, km_i)

with ``T`` the collective thrust [N] (positive up, i.e. along -z) and torques in [N m],
FRD. Signs: a rotor in front (``px > 0``) pitches the nose up (``tau_y > 0``), a rotor on
the right (``py > 0``) rolls left (``tau_x < 0``); ``km > 0`` is a rotor spinning
counter-clockwise seen from above, whose reaction torque yaws the body clockwise seen from
above, i.e. positive (nose right) in FRD (PX4: "positive for CCW rotors"). This is PX4's
``moment = ct * (r x axis) - ct * km * axis`` with ``axis = (0, 0, -1)``.

Commands. ``u_i`` in [0, 1]; normalised thrust ``t_i = f_i / ct_i = (1 - fac) u + fac u^2``
(``ct`` = thrust at full command [N], ``fac`` = THR_MDL_FAC).

Mixing. ``f = B^+ [T, tau]`` (pseudo-inverse: exact for 4 rotors, minimum norm for more),
in normalised thrust ``t = d T + a(tau_x, tau_y) + b tau_z``. Saturation is resolved in
order of priority, always giving exactly the kept parts and never leaving [0, 1]:

1. roll/pitch: if no collective thrust can fit ``a`` into [0, 1], ``a`` is scaled down
   (keeping the roll/pitch ratio) to the largest fitting scale, and yaw gets nothing;
2. yaw: ``b`` is scaled down to the largest scale that still fits with ``a``;
3. collective: the thrust is moved (down, or up at low thrust, like PX4's airmode) to the
   nearest value that fits.

Note that at zero thrust command the motors still produce the commanded torques (step 3
raises the collective); cutting the motors when disarmed is the caller's job.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Rotor:
    """One rotor, PX4 CA_ROTORn_* semantics.

    px_m, py_m: hub position in body FRD relative to the CG [m].
    km_m: signed moment ratio, reaction torque / thrust [m]; > 0 for a rotor spinning
        counter-clockwise seen from above (positive yaw torque in FRD).
    ct_n: thrust at full command (u = 1) [N].
    """

    px_m: float
    py_m: float
    km_m: float
    ct_n: float


def effectiveness_matrix(rotors: Sequence[Rotor]) -> np.ndarray:
    """``B`` (4 x N): ``[T, tau_x, tau_y, tau_z] = B f`` with ``f`` per-rotor thrust [N]."""
    return np.array([[1.0] * len(rotors),
                     [-r.py_m for r in rotors],
                     [r.px_m for r in rotors],
                     [r.km_m for r in rotors]])


class Mixer:
    """Allocation of collective thrust and body torques to motor commands in [0, 1]."""

    def __init__(self, rotors: Sequence[Rotor], thr_mdl_fac: float = 1.0) -> None:
        self.rotors = tuple(rotors)
        n = len(self.rotors)
        if n < 4:
            raise ValueError("need at least 4 rotors")
        if any(not r.ct_n > 0.0 for r in self.rotors):
            raise ValueError("every rotor needs ct_n > 0")
        if not 0.0 <= thr_mdl_fac <= 1.0:
            raise ValueError("thr_mdl_fac must be in [0, 1]")
        self.thr_mdl_fac = float(thr_mdl_fac)
        self.effectiveness = effectiveness_matrix(self.rotors)
        if np.linalg.matrix_rank(self.effectiveness) < 4:
            raise ValueError("rotor geometry cannot produce independent thrust and torques")
        self.mix_matrix = np.linalg.pinv(self.effectiveness)  # N x 4, [N] per [N, N m]
        ct = np.array([r.ct_n for r in self.rotors])
        norm = self.mix_matrix / ct[:, None]  # normalised thrust per [N, N m]
        self._d = [float(v) for v in norm[:, 0]]
        if min(self._d) <= 0.0:
            raise ValueError("collective thrust must raise every rotor (check the geometry)")
        self._cx = [float(v) for v in norm[:, 1]]
        self._cy = [float(v) for v in norm[:, 2]]
        self._cz = [float(v) for v in norm[:, 3]]
        self._w = [1.0 / v for v in self._d]  # collective [N] spanning one rotor's range
        self._ct = [float(v) for v in ct]
        self._idx = range(n)
        self._saturated = False

    @property
    def saturated(self) -> bool:
        """True if the last :meth:`mix` had to reduce a torque or move the thrust."""
        return self._saturated

    def _max_scale(self, x: list[float], y: list[float]) -> float:
        """Largest k in [0, 1] such that ``x + k y`` (in collective units) still fits.

        ``x``, ``y``: per-rotor normalised thrust divided by ``d``. Fits means a collective
        ``s`` exists with ``0 <= d_i (x_i + k y_i + s) <= 1`` for all i, i.e.
        ``(x_j + k y_j) - (x_i + k y_i) <= w_j`` for all pairs; ``k = 0`` must fit.
        """
        w = self._w
        idx = self._idx
        z = [x[i] + y[i] for i in idx]
        if max(z[i] - w[i] for i in idx) <= min(z):  # k = 1 fits: O(N) check first
            return 1.0
        k = 1.0
        for j in idx:
            xj, yj, wj = x[j], y[j], w[j]
            for i in idx:
                slope = yj - y[i]
                if slope > 0.0:
                    kk = (wj - (xj - x[i])) / slope
                    if kk < k:
                        k = kk
        return k if k > 0.0 else 0.0

    def mix(self, thrust_n: float, torque_frd_nm: Vec3) -> tuple[float, ...]:
        """Motor commands in [0, 1] for collective ``thrust_n`` [N] and ``torque_frd_nm``.

        See the module docstring for the saturation priorities.
        """
        tx, ty, tz = torque_frd_nm
        d, cx, cy, cz = self._d, self._cx, self._cy, self._cz
        idx = self._idx
        # rp_i + yw_i + d_i T with rp_i = cx_i tx + cy_i ty and yw_i = cz_i tz below: the
        # same operations in the same order, in one pass (the lists only when saturated)
        t = [cx[i] * tx + cy[i] * ty + cz[i] * tz + d[i] * thrust_n for i in idx]
        if min(t) >= 0.0 and max(t) <= 1.0:
            self._saturated = False
        else:
            self._saturated = True
            rp = [cx[i] * tx + cy[i] * ty for i in idx]
            yw = [cz[i] * tz for i in idx]
            # work in collective units: x_i = t_i / d_i
            x = [rp[i] / d[i] for i in idx]
            k_rp = self._max_scale([0.0] * len(d), x)
            if k_rp < 1.0:
                x = [v * k_rp for v in x]
            w = self._w
            s_lo = max(-v for v in x)
            s_hi = min(w[i] - x[i] for i in idx)
            s = thrust_n
            if s > s_hi:
                s = s_hi
            if s < s_lo:
                s = s_lo
            y = [yw[i] / d[i] for i in idx]
            k_y = 1.0 if k_rp >= 1.0 else 0.0
            for i in idx:  # largest yaw scale with 0 <= x + k y + s <= w for every rotor
                yi = y[i]
                if yi > 0.0:
                    lim = (w[i] - x[i] - s) / yi
                elif yi < 0.0:
                    lim = (x[i] + s) / -yi
                else:
                    continue
                if lim < k_y:
                    k_y = lim
            if k_y < 0.0:
                k_y = 0.0
            xs = [x[i] + k_y * y[i] for i in idx]
            t = [d[i] * (xs[i] + s) for i in idx]
        fac = self.thr_mdl_fac
        out = []
        for v in t:
            v = 0.0 if v < 0.0 else (1.0 if v > 1.0 else v)
            if fac > 0.0:
                lin = 1.0 - fac
                v = (math.sqrt(lin * lin + 4.0 * fac * v) - lin) / (2.0 * fac)
                v = 0.0 if v < 0.0 else (1.0 if v > 1.0 else v)
            out.append(v)
        return tuple(out)

    def allocate(self, commands: Sequence[float]) -> tuple[float, Vec3]:
        """Forward model: ``(thrust_n, torque_frd_nm)`` produced by motor ``commands``."""
        fac = self.thr_mdl_fac
        thrust = tx = ty = tz = 0.0
        for r, u in zip(self.rotors, commands, strict=True):
            f = r.ct_n * ((1.0 - fac) * u + fac * u * u)
            thrust += f
            tx -= r.py_m * f
            ty += r.px_m * f
            tz += r.km_m * f
        return thrust, (tx, ty, tz)


def quad_x(arm_m: float, km_m: float, ct_n: float) -> list[Rotor]:
    """PX4 Quadrotor X order (front-right CCW, rear-left CCW, front-left CW, rear-right CW)."""
    a = arm_m / math.sqrt(2.0)
    return [Rotor(a, a, km_m, ct_n), Rotor(-a, -a, km_m, ct_n),
            Rotor(a, -a, -km_m, ct_n), Rotor(-a, a, -km_m, ct_n)]


def quad_plus(arm_m: float, km_m: float, ct_n: float) -> list[Rotor]:
    """PX4 Quadrotor + order (right CCW, left CCW, front CW, rear CW)."""
    return [Rotor(0.0, arm_m, km_m, ct_n), Rotor(0.0, -arm_m, km_m, ct_n),
            Rotor(arm_m, 0.0, -km_m, ct_n), Rotor(-arm_m, 0.0, -km_m, ct_n)]


def hexa_x(arm_m: float, km_m: float, ct_n: float) -> list[Rotor]:
    """Hexarotor X: rotors every 60 deg starting at 30 deg, alternating spin."""
    out = []
    for i in range(6):
        ang = math.radians(30.0 + 60.0 * i)
        out.append(Rotor(arm_m * math.cos(ang), arm_m * math.sin(ang),
                         km_m if i % 2 == 0 else -km_m, ct_n))
    return out
