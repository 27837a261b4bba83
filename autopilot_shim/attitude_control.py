"""Attitude and body-rate control, PX4 style (the paper's LLP attitude loop, Sec. III-A/IV-E).

Attitude (PX4 ``AttitudeControl``): quaternion P control with roll/pitch first. The
shortest rotation taking the current body z axis to the desired one gives a *reduced*
setpoint ``q_red`` (tilt only); the remaining rotation to the full setpoint, a pure
rotation about the desired z axis, is applied only with the weight ``yaw_weight``:

    q_red = q_arc(z_B, z_B,sp) * q           q_mix = q_red^-1 * q_sp   (about z only)
    q_d   = q_red * (cos(w acos(q_mix_w)), 0, 0, sin(w asin(q_mix_z)))
    q_e   = q^-1 * q_d (canonical)           rate_sp = K .* 2 Im(q_e)

with ``K = (roll_p, pitch_p, yaw_p / yaw_weight)`` (the division compensates the weight
for small errors, as PX4 does), plus the yaw-rate feed-forward about the world z axis
expressed in the body, ``R^T (0, 0, yaw_rate_ff)``; each axis is then limited to
``rate_max_rad_s``.

Rates: a PID on the rate error with PX4's structure, producing an angular acceleration
[rad/s^2] that the inertia turns into a torque, with the gyroscopic term:

    alpha = P (w_sp - w) + I - D dw/dt (measured rate, low-passed)
    tau   = J alpha + w x (J w)              J = diag(Ixx, Iyy, Izz)   [N m, FRD]

The integrator gain is faded for large errors (PX4: ``1 - (e / 400 deg/s)^2``) and each
integrator is clamped to ``+-int_lim``. Gains therefore have physical units:
P [1/s] (rate-loop bandwidth without D), I [1/s^2], D [-] (D adds ``D`` to the effective
inertia).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot_shim.quat import Quat, Vec3

_I_FADE_RAD_S = math.radians(400.0)


@dataclass(frozen=True)
class AttitudeControlParams:
    """Parameters of :class:`AttitudeController` (PX4 MC_* semantics, physical units).

    roll_p, pitch_p, yaw_p: attitude gains [1/s] (rate setpoint per rad of error).
    yaw_weight: weight of the yaw error relative to roll/pitch, in (0, 1] (MC_YAW_WEIGHT).
    rollrate_p/i/d, pitchrate_p/i/d, yawrate_p/i/d: rate PID, P [1/s], I [1/s^2], D [-];
        the output is an angular acceleration [rad/s^2].
    int_lim: limit of each rate integrator [rad/s^2].
    rate_max_rad_s: rate setpoint limits (roll, pitch, yaw) [rad/s].
    ixx_kgm2, iyy_kgm2, izz_kgm2: principal inertia [kg m^2] (body FRD).
    dterm_cutoff_hz: first-order low-pass on the measured angular acceleration [Hz]
        (0: no filter).

    Defaults for a 1.3 kg quad with 0.03/0.03/0.05 kg m^2 at 1 kHz and ~25 ms motors:
    rate loop bandwidth ~15 rad/s roll/pitch (P 18 with D 0.2), ~8 rad/s yaw, integrators
    at ~1.1 rad/s (I/P) roll/pitch and 0.6 rad/s yaw (PX4 uses I/P ~ 1.3); attitude
    gains as PX4 (6.5, 6.5, 2.8) so the attitude loop is ~2.3x slower than the rate loop;
    rate limits PX4's 220/220/120 deg/s.
    """

    roll_p: float = 6.5
    pitch_p: float = 6.5
    yaw_p: float = 2.8
    yaw_weight: float = 0.4
    rollrate_p: float = 18.0
    rollrate_i: float = 20.0
    rollrate_d: float = 0.2
    pitchrate_p: float = 18.0
    pitchrate_i: float = 20.0
    pitchrate_d: float = 0.2
    yawrate_p: float = 8.0
    yawrate_i: float = 5.0
    yawrate_d: float = 0.0
    int_lim: float = 5.0
    rate_max_rad_s: Vec3 = (math.radians(220.0), math.radians(220.0), math.radians(120.0))
    ixx_kgm2: float = 0.03
    iyy_kgm2: float = 0.03
    izz_kgm2: float = 0.05
    dterm_cutoff_hz: float = 30.0

    def __post_init__(self) -> None:
        if not 0.0 < self.yaw_weight <= 1.0:
            raise ValueError("yaw_weight must be in (0, 1]")
        if min(self.ixx_kgm2, self.iyy_kgm2, self.izz_kgm2) <= 0.0:
            raise ValueError("inertia must be > 0")
        if min(self.rate_max_rad_s) <= 0.0:
            raise ValueError("rate_max_rad_s must be > 0")


class AttitudeController:
    """Quaternion attitude P loop and body-rate PID with inertia and gyroscopic terms."""

    def __init__(self, params: AttitudeControlParams | None = None) -> None:
        self.set_params(params if params is not None else AttitudeControlParams())
        self._rates_sp: Vec3 = (0.0, 0.0, 0.0)
        self._acc_sp: Vec3 = (0.0, 0.0, 0.0)
        self.reset_integrators()
        self._prev: Vec3 | None = None
        self._dx = self._dy = self._dz = 0.0

    def set_params(self, params: AttitudeControlParams) -> None:
        """Change gains and limits in flight (integrators and filters kept)."""
        self.params = params
        p = params
        self._kx, self._ky = p.roll_p, p.pitch_p
        self._kz = p.yaw_p / p.yaw_weight
        self._yaw_w = p.yaw_weight
        self._rmx, self._rmy, self._rmz = p.rate_max_rad_s
        self._tau_d = 1.0 / (2.0 * math.pi * p.dterm_cutoff_hz) if p.dterm_cutoff_hz > 0 else 0.0

    def reset_integrators(self) -> None:
        """Zero the rate integrators (PX4 does this on the ground and at arming)."""
        self._ix = self._iy = self._iz = 0.0

    def reset(self) -> None:
        """Zero the integrators and the derivative state."""
        self.reset_integrators()
        self._prev = None
        self._dx = self._dy = self._dz = 0.0

    @property
    def rates_sp_frd_rad_s(self) -> Vec3:
        """Last body-rate setpoint [rad/s], FRD (after the rate limits)."""
        return self._rates_sp

    @property
    def ang_acc_sp_frd_rad_s2(self) -> Vec3:
        """Last angular-acceleration command of the rate PID [rad/s^2], FRD."""
        return self._acc_sp

    @property
    def integrator_frd_rad_s2(self) -> Vec3:
        """Rate integrator states [rad/s^2], FRD."""
        return (self._ix, self._iy, self._iz)

    def rate_setpoint(self, q_wxyz: Quat, q_sp_wxyz: Quat, yaw_rate_ff_rad_s: float = 0.0) -> Vec3:
        """Body-rate setpoint [rad/s], FRD, of the attitude P loop (see module docstring).

        q_wxyz: current attitude, q_sp_wxyz: setpoint (both body FRD to NED);
        yaw_rate_ff_rad_s: feed-forward rate about the world down axis [rad/s].
        """
        w, x, y, z = q_wxyz
        sw, sx, sy, sz = q_sp_wxyz
        # body z axes in the world: third columns of R(q), R(q_sp)
        ax, ay, az = 2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)
        bx, by, bz = (2.0 * (sx * sz + sw * sy), 2.0 * (sy * sz - sw * sx),
                      1.0 - 2.0 * (sx * sx + sy * sy))
        # shortest arc from a to b (PX4 Quaternion(src, dst))
        cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
        dot = ax * bx + ay * by + az * bz
        if cx * cx + cy * cy + cz * cz < 1e-10 and dot < 0.0:
            # opposite: rotate 180 deg about an axis perpendicular to a
            fx, fy, fz = abs(ax), abs(ay), abs(az)
            if fx < fy:
                ex, ey, ez = (1.0, 0.0, 0.0) if fx < fz else (0.0, 0.0, 1.0)
            else:
                ex, ey, ez = (0.0, 1.0, 0.0) if fy < fz else (0.0, 0.0, 1.0)
            rw, rx, ry, rz = 0.0, ay * ez - az * ey, az * ex - ax * ez, ax * ey - ay * ex
        else:
            rw, rx, ry, rz = dot + 1.0, cx, cy, cz  # |a| = |b| = 1
        n = 1.0 / math.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
        rw, rx, ry, rz = rw * n, rx * n, ry * n, rz * n
        if abs(rx) > 1.0 - 1e-5 or abs(ry) > 1.0 - 1e-5:
            # thrust axis reversed: full attitude control (no yaw de-weighting needed)
            dw, dx, dy, dz = sw, sx, sy, sz
        else:
            # q_red = q_arc * q
            qw = rw * w - rx * x - ry * y - rz * z
            qx = rw * x + rx * w + ry * z - rz * y
            qy = rw * y - rx * z + ry * w + rz * x
            qz = rw * z + rx * y - ry * x + rz * w
            # q_mix = q_red^-1 * q_sp (a rotation about z)
            mw = qw * sw + qx * sx + qy * sy + qz * sz
            mz = qw * sz - qx * sy + qy * sx - qz * sw
            if mw < 0.0:
                mw, mz = -mw, -mz
            mw = 1.0 if mw > 1.0 else mw
            mz = 1.0 if mz > 1.0 else (-1.0 if mz < -1.0 else mz)
            yw = self._yaw_w
            pw, pz = math.cos(yw * math.acos(mw)), math.sin(yw * math.asin(mz))
            # q_d = q_red * (pw, 0, 0, pz)
            dw = qw * pw - qz * pz
            dx = qx * pw + qy * pz
            dy = qy * pw - qx * pz
            dz = qz * pw + qw * pz
        # q_e = q^-1 * q_d, canonical; error vector 2 Im(q_e)
        ew = w * dw + x * dx + y * dy + z * dz
        ex = w * dx - x * dw - y * dz + z * dy
        ey = w * dy + x * dz - y * dw - z * dx
        ez = w * dz - x * dy + y * dx - z * dw
        if ew < 0.0:
            ex, ey, ez = -ex, -ey, -ez
        rsx = 2.0 * ex * self._kx
        rsy = 2.0 * ey * self._ky
        rsz = 2.0 * ez * self._kz
        if yaw_rate_ff_rad_s and yaw_rate_ff_rad_s == yaw_rate_ff_rad_s:  # NaN: no feed-forward
            # R^T e3 (world down in body) = third row of R(q)
            rsx += 2.0 * (x * z - w * y) * yaw_rate_ff_rad_s
            rsy += 2.0 * (y * z + w * x) * yaw_rate_ff_rad_s
            rsz += (1.0 - 2.0 * (x * x + y * y)) * yaw_rate_ff_rad_s
        m = self._rmx
        rsx = m if rsx > m else (-m if rsx < -m else rsx)
        m = self._rmy
        rsy = m if rsy > m else (-m if rsy < -m else rsy)
        m = self._rmz
        rsz = m if rsz > m else (-m if rsz < -m else rsz)
        return (rsx, rsy, rsz)

    def update(
        self,
        dt_s: float,
        q_wxyz: Quat,
        q_sp_wxyz: Quat,
        rates_frd_rad_s: Vec3,
        yaw_rate_ff_rad_s: float = 0.0,
        *,
        integrate: bool = True,
    ) -> Vec3:
        """One control step; returns the body torque [N m], FRD.

        dt_s [s]; q_wxyz, q_sp_wxyz: current and desired attitude (body FRD to NED);
        rates_frd_rad_s: measured body rates [rad/s] (gyro minus bias);
        yaw_rate_ff_rad_s: yaw-rate feed-forward about world down [rad/s];
        integrate: False freezes the rate integrators (e.g. on the ground).
        """
        p = self.params
        sx, sy, sz = self.rate_setpoint(q_wxyz, q_sp_wxyz, yaw_rate_ff_rad_s)
        self._rates_sp = (sx, sy, sz)
        wx, wy, wz = rates_frd_rad_s
        # derivative of the measured rate, low-passed
        prev = self._prev
        if prev is not None and dt_s > 0.0:
            inv = 1.0 / dt_s
            a = dt_s / (dt_s + self._tau_d)
            self._dx += a * ((wx - prev[0]) * inv - self._dx)
            self._dy += a * ((wy - prev[1]) * inv - self._dy)
            self._dz += a * ((wz - prev[2]) * inv - self._dz)
        self._prev = rates_frd_rad_s
        ex, ey, ez = sx - wx, sy - wy, sz - wz
        acx = p.rollrate_p * ex + self._ix - p.rollrate_d * self._dx
        acy = p.pitchrate_p * ey + self._iy - p.pitchrate_d * self._dy
        acz = p.yawrate_p * ez + self._iz - p.yawrate_d * self._dz
        self._acc_sp = (acx, acy, acz)
        if integrate:
            lim = p.int_lim
            f = ex / _I_FADE_RAD_S
            f = 1.0 - f * f
            if f > 0.0:
                i = self._ix + f * p.rollrate_i * ex * dt_s
                self._ix = lim if i > lim else (-lim if i < -lim else i)
            f = ey / _I_FADE_RAD_S
            f = 1.0 - f * f
            if f > 0.0:
                i = self._iy + f * p.pitchrate_i * ey * dt_s
                self._iy = lim if i > lim else (-lim if i < -lim else i)
            f = ez / _I_FADE_RAD_S
            f = 1.0 - f * f
            if f > 0.0:
                i = self._iz + f * p.yawrate_i * ez * dt_s
                self._iz = lim if i > lim else (-lim if i < -lim else i)
        jx, jy, jz = p.ixx_kgm2, p.iyy_kgm2, p.izz_kgm2
        # tau = J alpha + w x (J w)
        return (
            jx * acx + (jz - jy) * wy * wz,
            jy * acy + (jx - jz) * wz * wx,
            jz * acz + (jy - jx) * wx * wy,
        )
