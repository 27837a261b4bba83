"""Rigid-body helpers: rotations, quaternions [w, x, y, z] (Hamilton) and SE(3) poses.

A :class:`Pose` ``T_a_b`` maps coordinates in frame b to frame a: ``x_a = R @ x_b + t``.
The tracker keeps ``T_cam_map`` (map point to camera frame) and reports the camera pose in
the map, ``T_map_cam = T_cam_map.inverse()``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix of a 3-vector (3, 3), or of stacked vectors (N, 3) -> (N, 3, 3)."""
    v = np.asarray(v, dtype=np.float64)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def rotvec_to_matrix(rv: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vector [rad] (3,) or (N, 3) -> rotation matrix (3, 3) or (N, 3, 3)."""
    rv = np.asarray(rv, dtype=np.float64)
    single = rv.ndim == 1
    r = rv.reshape(-1, 3)
    theta = np.linalg.norm(r, axis=1)
    small = theta < 1e-9
    safe = np.where(small, 1.0, theta)
    s = np.where(small, 1.0, np.sin(theta) / safe)[:, None, None]
    c = np.where(small, 0.5, (1.0 - np.cos(theta)) / (safe * safe))[:, None, None]
    rx = skew(r)
    out = np.eye(3)[None] + s * rx + c * (rx @ rx)
    return out[0] if single else out


def matrix_to_rotvec(rot: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) -> rotation vector [rad] (3,)."""
    r = np.asarray(rot, dtype=np.float64)
    cos = max(-1.0, min(1.0, (np.trace(r) - 1.0) / 2.0))
    theta = math.acos(cos)
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if theta < 1e-7:
        return 0.5 * w
    if theta > math.pi - 1e-5:
        # near 180 degrees: axis from the symmetric part
        b = (r + np.eye(3)) / 2.0
        axis = np.sqrt(np.clip(np.diag(b), 0.0, None))
        i = int(np.argmax(axis))
        axis = b[i] / max(axis[i], 1e-12)
        axis /= np.linalg.norm(axis)
        if np.dot(axis, w) < 0:
            axis = -axis
        return theta * axis
    return theta / (2.0 * math.sin(theta)) * w


def quat_to_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    """Unit quaternion [w, x, y, z] -> rotation matrix (3, 3)."""
    q = np.asarray(q_wxyz, dtype=np.float64)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat(rot: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) -> unit quaternion [w, x, y, z] with w >= 0."""
    r = np.asarray(rot, dtype=np.float64)
    tr = np.trace(r)
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = np.array([0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s,
                      (r[1, 0] - r[0, 1]) / s])
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        q = np.array([(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s,
                      (r[0, 2] + r[2, 0]) / s])
    elif r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        q = np.array([(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s,
                      (r[1, 2] + r[2, 1]) / s])
    else:
        s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        q = np.array([(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s,
                      (r[1, 2] + r[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


@dataclass(frozen=True)
class Pose:
    """Rigid transform ``T_a_b``: ``x_a = rotation @ x_b + translation``.

    ``rotation``: (3, 3) proper rotation; ``translation``: (3,), in frame a's units.
    """

    rotation: np.ndarray
    translation: np.ndarray

    @staticmethod
    def identity() -> Pose:
        """The identity transform."""
        return Pose(np.eye(3), np.zeros(3))

    @staticmethod
    def from_rotvec(rotvec: np.ndarray, translation: np.ndarray) -> Pose:
        """Pose from a rotation vector [rad] and a translation."""
        return Pose(rotvec_to_matrix(rotvec), np.asarray(translation, dtype=np.float64))

    def inverse(self) -> Pose:
        """``T_b_a``."""
        rt = self.rotation.T
        return Pose(rt, -rt @ self.translation)

    def compose(self, other: Pose) -> Pose:
        """``self * other`` (``T_a_b * T_b_c = T_a_c``)."""
        return Pose(self.rotation @ other.rotation,
                    self.rotation @ other.translation + self.translation)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform points (N, 3) from frame b to frame a."""
        return np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation

    def retract(self, xi: np.ndarray) -> Pose:
        """Left update ``exp(xi) * self`` with ``xi = (rho, phi)`` (translation, rotation)."""
        dr = rotvec_to_matrix(xi[3:])
        return Pose(dr @ self.rotation, dr @ self.translation + xi[:3])

    @property
    def centre(self) -> np.ndarray:
        """Origin of frame a expressed in frame b (for ``T_cam_map``: the camera centre)."""
        return -self.rotation.T @ self.translation

    def quaternion_wxyz(self) -> np.ndarray:
        """Quaternion [w, x, y, z] of ``rotation``."""
        return matrix_to_quat(self.rotation)
