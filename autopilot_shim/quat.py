"""Scalar quaternion and rotation helpers for the 1 kHz cores (plain floats, ``math`` only).

Conventions used everywhere in ``autopilot_shim``:

- Quaternions are tuples ``(w, x, y, z)`` (Hamilton product, MAVLink order) describing the
  rotation from the body frame (FRD) to the world frame (local NED):
  ``v_world = q * v_body * conj(q)``.
- ``R(q)`` is the matching body-to-world rotation matrix, ``v_world = R v_body``.
- Euler angles are the aerospace ZYX sequence: ``R = Rz(yaw) Ry(pitch) Rx(roll)`` [rad].

Vectors are tuples of three floats. No function allocates anything but its result tuple.
"""

from __future__ import annotations

import math

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]

QUAT_IDENTITY: Quat = (1.0, 0.0, 0.0, 0.0)


def quat_mul(a: Quat, b: Quat) -> Quat:
    """Hamilton product ``a * b`` (apply ``b`` first, then ``a``)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_conj(q: Quat) -> Quat:
    """Conjugate (the inverse for a unit quaternion): world-to-body if ``q`` is body-to-world."""
    return (q[0], -q[1], -q[2], -q[3])


def quat_normalize(q: Quat) -> Quat:
    """Unit quaternion in the direction of ``q``; the identity if ``q`` is (numerically) zero."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if n < 1e-12:
        return QUAT_IDENTITY
    inv = 1.0 / n
    return (w * inv, x * inv, y * inv, z * inv)


def quat_canonical(q: Quat) -> Quat:
    """The same rotation with ``w >= 0`` (resolves the ``q`` / ``-q`` double cover)."""
    if q[0] < 0.0:
        return (-q[0], -q[1], -q[2], -q[3])
    return q


def rotate_body_to_world(q: Quat, v: Vec3) -> Vec3:
    """``R(q) v``: a body-frame (FRD) vector expressed in the world frame (NED)."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 * (q_vec x v); v' = v + w t + q_vec x t
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def rotate_world_to_body(q: Quat, v: Vec3) -> Vec3:
    """``R(q)^T v``: a world-frame (NED) vector expressed in the body frame (FRD)."""
    w, x, y, z = q
    x, y, z = -x, -y, -z
    vx, vy, vz = v
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def quat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quat:
    """Quaternion of ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (ZYX aerospace sequence)."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quat_to_euler(q: Quat) -> Vec3:
    """ZYX Euler angles ``(roll, pitch, yaw)`` [rad] of a unit quaternion.

    Roll and yaw are in ``(-pi, pi]``, pitch in ``[-pi/2, pi/2]``; at the gimbal-lock pitch
    the split between roll and yaw is arbitrary (roll is reported as 0 there).
    """
    w, x, y, z = q
    s = 2.0 * (w * y - x * z)
    if s >= 1.0 - 1e-12 or s <= -1.0 + 1e-12:
        pitch = math.copysign(0.5 * math.pi, s)
        yaw = -2.0 * math.atan2(x, w) if s > 0.0 else 2.0 * math.atan2(x, w)
        yaw = math.atan2(math.sin(yaw), math.cos(yaw))
        return (0.0, pitch, yaw)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(s)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (roll, pitch, yaw)


def quat_yaw(q: Quat) -> float:
    """ZYX yaw angle [rad] of a unit quaternion (heading of the body x axis in NED)."""
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def rotation_matrix_rows(q: Quat) -> tuple[Vec3, Vec3, Vec3]:
    """Rows of the body-to-world rotation matrix ``R(q)`` (``v_world = R v_body``)."""
    w, x, y, z = q
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return (
        (1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy)),
        (2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx)),
        (2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy)),
    )


def quat_from_axis_angle(axis: Vec3, angle_rad: float) -> Quat:
    """Rotation of ``angle_rad`` about ``axis`` (normalised here; identity for a zero axis)."""
    ax, ay, az = axis
    n = math.sqrt(ax * ax + ay * ay + az * az)
    if n < 1e-12:
        return QUAT_IDENTITY
    s = math.sin(0.5 * angle_rad) / n
    return (math.cos(0.5 * angle_rad), ax * s, ay * s, az * s)


def quat_from_rotvec(rx: float, ry: float, rz: float) -> Quat:
    """Exponential map: rotation vector ``(rx, ry, rz)`` [rad] (axis * angle) to a quaternion."""
    a = math.sqrt(rx * rx + ry * ry + rz * rz)
    if a < 1e-8:
        # second-order series of cos(a/2) and sin(a/2)/a
        return (1.0 - 0.125 * a * a, 0.5 * rx, 0.5 * ry, 0.5 * rz)
    s = math.sin(0.5 * a) / a
    return (math.cos(0.5 * a), rx * s, ry * s, rz * s)


def quat_integrate_body_rate(q: Quat, rate_frd_rad_s: Vec3, dt_s: float) -> Quat:
    """Propagate ``q`` by a constant body rate over ``dt_s``: ``q * exp(rate dt / 2)``."""
    wx, wy, wz = rate_frd_rad_s
    return quat_normalize(quat_mul(q, quat_from_rotvec(wx * dt_s, wy * dt_s, wz * dt_s)))


def quat_angle_between(a: Quat, b: Quat) -> float:
    """Angle [rad] of the rotation taking ``a`` to ``b`` (in ``[0, pi]``), accurate near 0."""
    w, x, y, z = quat_mul(quat_conj(a), b)
    return 2.0 * math.atan2(math.sqrt(x * x + y * y + z * z), abs(w))


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to ``[-pi, pi)``."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi
