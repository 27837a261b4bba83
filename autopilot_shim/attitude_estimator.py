"""Attitude estimation from the IMU: a Mahony nonlinear complementary filter on SO(3).

The paper's LLP provides attitude at 1 kHz (Sec. IV-D); this core is our LLP's estimator,
comparable to PX4's ``attitude_estimator_q``.

Frames and sign conventions:

- ``q`` rotates body FRD into world NED (``v_ned = R(q) v_frd``), ``[w, x, y, z]``.
- The accelerometer measures specific force ``f = R^T (a - g e3)`` [m/s^2] (``e3`` = NED
  down), so at rest and level it reads ``(0, 0, -g)``; ``-f/|f|`` is the world down axis
  seen in the body when the vehicle is not accelerating.
- The gyro reads ``omega_true + bias + noise``; the estimated rate is ``gyro - bias_hat``.
- The magnetometer reads ``R^T m_ned`` [gauss]; only the heading of its horizontal
  projection is used (declination ``atan2(m_ned_y, m_ned_x)``).

Filter (Mahony, Hamel, Pflimlin 2008, "explicit complementary filter"):

    e_acc  = v_meas x v_pred            v = world down axis in body, measured vs predicted
    e_mag  = -wrap(psi_mag - decl) * R^T e3    heading error applied about world down only
    omega  = gyro - b_hat + kp * w_acc * e_acc + mag_kp * e_mag
    b_hat' = -ki * (w_acc * e_acc + e_mag)     (clamped to gyro_bias_max_rad_s)
    q'     = q * exp(omega dt / 2)

If the caller knows the vehicle's kinematic acceleration ``a`` (NED) from an independent
source, passing it replaces the reference ``e3`` by ``(g e3 - a) / |g e3 - a|`` (PX4's
ATT_ACC_COMP); otherwise a sustained acceleration tilts the estimate toward the thrust axis
(the accelerometer of a multirotor measures mostly thrust).

Because ``e_mag`` is parallel to the world down axis, a rotation about it leaves
``R^T e3`` unchanged: the magnetometer can only change heading, never tilt.
A magnetometer sample (slower than the IMU) is weighted by the time since the previous
one, so the heading loop gain is ``mag_kp`` whatever the magnetometer rate; pass
``mag_frd_gauss=None`` on ticks without a new sample.
``w_acc`` fades the accelerometer correction from 1 to 0 as ``| |f| - g |`` grows to
``acc_gate_mps2`` (vehicle accelerating, the down estimate is unreliable).
Linearised about the truth, the tilt error obeys ``s^2 + kp s + ki = 0`` and the heading
error ``s^2 + mag_kp s + ki = 0`` (roots -0.053/-0.947 and -0.138/-0.362 1/s by default).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot_shim.quat import Quat, Vec3, quat_from_euler, quat_mul, rotate_world_to_body

G_MPS2 = 9.80665

REST_BIAS_TAU_S = 0.4  # averaging time of the gyro bias at rest on the ground [s]


@dataclass(frozen=True)
class MahonyParams:
    """Parameters of :class:`AttitudeEstimator`.

    kp: accelerometer (tilt) correction gain [1/s].
    ki: gyro-bias integral gain [1/s^2].
    mag_kp: magnetometer (heading) correction gain [1/s].
    mag_ned_gauss: local Earth field in NED [gauss] (default: roughly Zurich); only its
        horizontal direction (the declination) is used.
    gyro_bias_max_rad_s: clamp of each bias component [rad/s].
    bias_learn_max_rate_rad_s: bias learning is frozen while ``|omega|`` exceeds this [rad/s]
        (as PX4 does; fast rotations make the linearised correction unreliable).
    acc_gate_mps2: accelerometer weight is ``max(0, 1 - | |f| - g | / acc_gate_mps2)`` [m/s^2].
    g_mps2: gravity [m/s^2].
    mag_dt_max_s: a magnetometer sample is weighted by the time since the previous one
        (so the heading gain does not depend on the mag rate), at most this much [s].
    converge_time_s: the error must stay below ``converge_err_rad`` this long [s].
    converge_err_rad: tilt error (and heading error once a magnetometer was seen) bound [rad].
    kp_align: tilt and heading correction gain used until the estimate has converged and
        while ``aligning`` is set (on the ground, disarmed) [1/s]: fast alignment there, then
        ``kp``, which can stay low in flight so that the accelerations of flight (which a
        multirotor's accelerometer cannot tell from tilt) disturb the estimate little.
    ki_align: gyro-bias gain while aligning [1/s^2] (default: critically damped with
        ``kp_align``), so the bias is learnt on the ground before take-off.
    """

    kp: float = 1.0
    ki: float = 0.05
    mag_kp: float = 0.5
    mag_ned_gauss: Vec3 = (0.21, 0.0, 0.43)
    gyro_bias_max_rad_s: float = 0.05
    bias_learn_max_rate_rad_s: float = 0.35
    acc_gate_mps2: float = 3.0
    g_mps2: float = G_MPS2
    mag_dt_max_s: float = 0.1
    converge_time_s: float = 1.0
    converge_err_rad: float = 0.05
    kp_align: float = 4.0
    ki_align: float = 4.0


class AttitudeEstimator:
    """Mahony attitude estimator; see the module docstring for the equations and frames.

    Call :meth:`update` once per IMU sample. The first sample with a usable accelerometer
    reading initialises the attitude (tilt from the accelerometer, heading from the
    magnetometer if given, else yaw 0 until the first magnetometer sample, which then sets
    the heading directly).
    """

    def __init__(self, params: MahonyParams | None = None) -> None:
        self.set_params(params if params is not None else MahonyParams())
        self.reset()

    def set_params(self, params: MahonyParams) -> None:
        """Change the parameters in flight (state kept)."""
        self.params = params
        self._decl_rad = math.atan2(params.mag_ned_gauss[1], params.mag_ned_gauss[0])

    def reset(self) -> None:
        """Forget everything; the next usable sample re-initialises the attitude and bias."""
        self._q: Quat = (1.0, 0.0, 0.0, 0.0)
        self._bx = self._by = self._bz = 0.0
        self._rates: Vec3 = (0.0, 0.0, 0.0)
        self._initialised = False
        self._heading_from_mag = False
        self._good_time_s = 0.0
        self._converged = False
        self._tilt_err_rad = 0.0
        self._heading_err_rad = 0.0
        self._mag_dt_s = 0.0

    # -- outputs ---------------------------------------------------------------------------
    @property
    def q_wxyz(self) -> Quat:
        """Estimated attitude, body FRD to world NED, ``(w, x, y, z)``."""
        return self._q

    @property
    def rates_frd_rad_s(self) -> Vec3:
        """Body rates [rad/s], FRD: last gyro sample minus the estimated bias."""
        return self._rates

    @property
    def gyro_bias_frd_rad_s(self) -> Vec3:
        """Estimated gyro bias [rad/s], FRD (``gyro = omega + bias``)."""
        return (self._bx, self._by, self._bz)

    @property
    def initialised(self) -> bool:
        """True once a usable sample has set the initial attitude."""
        return self._initialised

    @property
    def converged(self) -> bool:
        """Latched True once initialised and the correction errors stayed small long enough."""
        return self._converged

    @property
    def tilt_error_rad(self) -> float:
        """Last accelerometer correction error magnitude (sine of the angle) [rad]."""
        return self._tilt_err_rad

    @property
    def heading_error_rad(self) -> float:
        """Last magnetometer heading error (estimate minus measurement) [rad]."""
        return self._heading_err_rad

    # -- internals -------------------------------------------------------------------------
    def _initialise(self, accel: Vec3, mag: Vec3 | None) -> None:
        ax, ay, az = accel
        # f = R^T (0, 0, -g) at rest and R^T e3 = (-sin p, sin r cos p, cos r cos p)
        roll = math.atan2(-ay, -az)
        pitch = math.atan2(ax, math.sqrt(ay * ay + az * az))
        yaw = 0.0
        if mag is not None:
            q_tilt = quat_from_euler(roll, pitch, 0.0)
            yaw = self._decl_rad - self._mag_heading(q_tilt, mag)
            self._heading_from_mag = True
        self._q = quat_from_euler(roll, pitch, yaw)
        self._mag_dt_s = 0.0
        self._initialised = True

    @staticmethod
    def _mag_heading(q: Quat, mag: Vec3) -> float:
        """Heading [rad] of the horizontal projection of ``R(q) mag`` in NED."""
        w, x, y, z = q
        mx, my, mz = mag
        # first two rows of R(q)
        nx = (1.0 - 2.0 * (y * y + z * z)) * mx + 2.0 * (x * y - w * z) * my \
            + 2.0 * (x * z + w * y) * mz
        ny = 2.0 * (x * y + w * z) * mx + (1.0 - 2.0 * (x * x + z * z)) * my \
            + 2.0 * (y * z - w * x) * mz
        return math.atan2(ny, nx)

    # -- the 1 kHz step --------------------------------------------------------------------
    def update(
        self,
        dt_s: float,
        gyro_frd_rad_s: Vec3,
        accel_frd_mps2: Vec3,
        mag_frd_gauss: Vec3 | None = None,
        *,
        acc_ned_mps2: Vec3 | None = None,
        aligning: bool = False,
        use_accel: bool = True,
    ) -> None:
        """Fuse one IMU sample.

        dt_s: time since the previous sample [s].
        gyro_frd_rad_s: raw gyro, body FRD [rad/s].
        accel_frd_mps2: specific force, body FRD [m/s^2].
        mag_frd_gauss: magnetometer, body FRD [gauss], or ``None`` when no new sample.
        acc_ned_mps2: optional kinematic acceleration of the vehicle, NED [m/s^2], from a
            source independent of this attitude (PX4's ATT_ACC_COMP uses GPS velocity).
            The tilt reference becomes ``g e3 - a`` instead of ``g e3``, so sustained
            accelerations do not tilt the estimate. ``None``: assume ``a = 0``. Do not
            pass the position controller's own command (that closes a loop on the
            estimate itself).
        aligning: the vehicle is disarmed on the ground: the fast alignment gains, and the
            gyro bias averaged while at rest.
        use_accel: False in flight without a kinematic acceleration reference (no
            position): a multirotor's accelerometer then reads rotor and body drag as
            tilt, which feeds a drift back into the attitude, so the gyros carry it alone.
        """
        p = self.params
        gx, gy, gz = gyro_frd_rad_s
        ax, ay, az = accel_frd_mps2
        an = math.sqrt(ax * ax + ay * ay + az * az)
        g_ref = p.g_mps2
        if acc_ned_mps2 is not None:
            rx_w, ry_w, rz_w = -acc_ned_mps2[0], -acc_ned_mps2[1], p.g_mps2 - acc_ned_mps2[2]
            g_ref = math.sqrt(rx_w * rx_w + ry_w * ry_w + rz_w * rz_w)
        w_acc = 0.0
        if an > 1e-3 and g_ref > 1e-3:
            w_acc = 1.0 - abs(an - g_ref) / p.acc_gate_mps2
            if w_acc < 0.0:
                w_acc = 0.0
        if not self._initialised:
            self._rates = (gx - self._bx, gy - self._by, gz - self._bz)
            if w_acc > 0.0:
                self._initialise(accel_frd_mps2, mag_frd_gauss)
            return
        if mag_frd_gauss is not None and not self._heading_from_mag:
            # first magnetometer sample: set the heading directly (rotation about world down)
            err = self._mag_heading(self._q, mag_frd_gauss) - self._decl_rad
            self._q = quat_mul((math.cos(0.5 * err), 0.0, 0.0, -math.sin(0.5 * err)), self._q)
            self._heading_from_mag = True

        qw, qx, qy, qz = self._q
        # predicted world-down axis in body: R^T e3 = third row of R
        dx = 2.0 * (qx * qz - qw * qy)
        dy = 2.0 * (qy * qz + qw * qx)
        dz = 1.0 - 2.0 * (qx * qx + qy * qy)
        ex = ey = ez = 0.0
        tilt_err = 0.0
        if w_acc > 0.0 and use_accel:
            inv = -1.0 / an  # measured reference axis: -f/|f|
            mx, my, mz = ax * inv, ay * inv, az * inv
            if acc_ned_mps2 is None:
                px, py, pz = dx, dy, dz
            else:
                # predicted reference axis: R^T (g e3 - a) / |g e3 - a|
                k = 1.0 / g_ref
                px, py, pz = rotate_world_to_body(self._q, (rx_w * k, ry_w * k, rz_w * k))
            # e_acc = v_meas x v_pred
            ex = my * pz - mz * py
            ey = mz * px - mx * pz
            ez = mx * py - my * px
            tilt_err = math.sqrt(ex * ex + ey * ey + ez * ez)
            ex *= w_acc
            ey *= w_acc
            ez *= w_acc
        align = aligning or not self._converged
        kp = max(p.kp, p.kp_align) if align else p.kp
        cx, cy, cz = kp * ex, kp * ey, kp * ez
        heading_err = 0.0
        self._mag_dt_s += dt_s
        if mag_frd_gauss is not None:
            heading_err = self._mag_heading(self._q, mag_frd_gauss) - self._decl_rad
            heading_err = (heading_err + math.pi) % (2.0 * math.pi) - math.pi
            # The magnetometer is slower than the IMU: weight this sample by the time since
            # the previous one so the heading loop gain is mag_kp whatever the mag rate.
            mag_dt = self._mag_dt_s if self._mag_dt_s < p.mag_dt_max_s else p.mag_dt_max_s
            self._mag_dt_s = 0.0
            e = heading_err * mag_dt / dt_s if dt_s > 0.0 else 0.0
            # e_mag = R^T (0, 0, -err): correction about the world down axis only
            ex -= e * dx
            ey -= e * dy
            ez -= e * dz
            k = (max(p.mag_kp, p.kp_align) if align else p.mag_kp) * e
            cx -= k * dx
            cy -= k * dy
            cz -= k * dz
        self._tilt_err_rad = tilt_err
        self._heading_err_rad = heading_err

        # gyro bias integral (frozen during fast rotation), clamped
        rx, ry, rz = gx - self._bx, gy - self._by, gz - self._bz
        lim = p.bias_learn_max_rate_rad_s
        if aligning and rx * rx + ry * ry + rz * rz < lim * lim:
            # disarmed on the ground, at rest: the gyros read their bias, so average it
            # (much faster and more exact than the Mahony integral, which also sees the
            # accelerometer's bias as tilt)
            k = dt_s / REST_BIAS_TAU_S
            self._bx += (gx - self._bx) * k
            self._by += (gy - self._by) * k
            self._bz += (gz - self._bz) * k
            rx, ry, rz = gx - self._bx, gy - self._by, gz - self._bz
        elif rx * rx + ry * ry + rz * rz < lim * lim:
            kdt = (max(p.ki, p.ki_align) if align else p.ki) * dt_s
            bmax = p.gyro_bias_max_rad_s
            b = self._bx - kdt * ex
            self._bx = bmax if b > bmax else (-bmax if b < -bmax else b)
            b = self._by - kdt * ey
            self._by = bmax if b > bmax else (-bmax if b < -bmax else b)
            b = self._bz - kdt * ez
            self._bz = bmax if b > bmax else (-bmax if b < -bmax else b)
            rx, ry, rz = gx - self._bx, gy - self._by, gz - self._bz
        self._rates = (rx, ry, rz)

        # q <- q * exp((omega + correction) dt / 2), exact for a constant rate over the step
        ox = (rx + cx) * dt_s
        oy = (ry + cy) * dt_s
        oz = (rz + cz) * dt_s
        ang = math.sqrt(ox * ox + oy * oy + oz * oz)
        if ang > 1e-8:
            s = math.sin(0.5 * ang) / ang
            dw = math.cos(0.5 * ang)
        else:
            s = 0.5
            dw = 1.0 - 0.125 * ang * ang
        ox *= s
        oy *= s
        oz *= s
        w = qw * dw - qx * ox - qy * oy - qz * oz
        x = qw * ox + qx * dw + qy * oz - qz * oy
        y = qw * oy - qx * oz + qy * dw + qz * ox
        z = qw * oz + qx * oy - qy * ox + qz * dw
        n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
        self._q = (w * n, x * n, y * n, z * n)

        # convergence: correction errors small for converge_time_s (latched)
        if not self._converged:
            lim_e = p.converge_err_rad
            if w_acc > 0.0 and tilt_err < lim_e and (
                not self._heading_from_mag or abs(heading_err) < lim_e
            ):
                self._good_time_s += dt_s
                if self._good_time_s >= p.converge_time_s:
                    self._converged = True
            else:
                self._good_time_s = 0.0


class KinematicAcceleration:
    """The vehicle's kinematic acceleration for the estimator's tilt reference (PX4's
    ATT_ACC_COMP): the derivative of a velocity from a source independent of the attitude
    (the observer's vision-anchored one), through a first-order high-pass of time constant
    ``tau_s`` [s]: ``a = (v - v_lp) / tau`` with ``v_lp`` the low-passed velocity. At the
    estimator's slow correction rates it follows the vision, not the attitude.

    ``tau_s <= 0`` turns it off (no reference: :attr:`acc_ned_mps2` is None).
    """

    def __init__(self, tau_s: float) -> None:
        self.tau_s = tau_s
        self._v_lp: list[float] = [0.0, 0.0, 0.0]
        self._acc: Vec3 | None = None

    def set_params(self, tau_s: float) -> None:
        """Change the time constant [s] in flight (state kept)."""
        self.tau_s = tau_s

    @property
    def acc_ned_mps2(self) -> Vec3 | None:
        """The last acceleration [m/s^2, NED], or None while there is none to give."""
        return self._acc

    def update(self, dt_s: float, vel_ned_mps: Vec3, fresh: bool) -> Vec3 | None:
        """One step [s] with the velocity [m/s, NED]; ``fresh``: the velocity is anchored
        by a fresh measurement and the vehicle is armed. Without it (or with ``tau_s <=
        0``) the filter follows the velocity and gives no acceleration (None)."""
        tau = self.tau_s
        if tau > 0.0 and fresh:
            v = vel_ned_mps
            lp = self._v_lp
            k = dt_s / tau
            inv = 1.0 / tau
            lp[0] += k * (v[0] - lp[0])
            lp[1] += k * (v[1] - lp[1])
            lp[2] += k * (v[2] - lp[2])
            self._acc = ((v[0] - lp[0]) * inv, (v[1] - lp[1]) * inv, (v[2] - lp[2]) * inv)
        else:
            self._v_lp = list(vel_ned_mps)
            self._acc = None
        return self._acc
