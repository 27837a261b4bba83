"""From the tracker's map frame to local NED: the vision position of paper eq. 7 (``p_v / lambda``).

The tracker's map frame is the camera frame of the first initialisation keyframe (x right,
y down in that image, z along its optical axis), in an arbitrary scale. At that keyframe
the autopilot's attitude (gravity from roll and pitch, heading from yaw) gives the map's
orientation in NED, and the autopilot's position estimate gives its origin, so that the
first vision position continues the autopilot's estimate instead of jumping:

    R_ned_map = R_ned_body(q_first) @ R_BODY_CAM
    p_ned     = origin_ned + R_ned_map @ p_map / lambda                (eq. 7, rotated)

The camera centre is taken at the body origin (``R_BODY_CAM`` has no lever arm), so the
camera's position is the vehicle's. All functions are pure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vision.camera import R_BODY_CAM


def quat_to_rot(q_wxyz: np.ndarray | tuple[float, ...]) -> np.ndarray:
    """(3, 3) rotation matrix of a unit quaternion [w, x, y, z] (body to NED)."""
    w, x, y, z = (float(c) for c in q_wxyz)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def rot_to_euler(r: np.ndarray) -> tuple[float, float, float]:
    """ZYX roll, pitch, yaw [rad] of a body-to-NED rotation matrix."""
    roll = math.atan2(r[2, 1], r[2, 2])
    pitch = math.asin(max(-1.0, min(1.0, -r[2, 0])))
    yaw = math.atan2(r[1, 0], r[0, 0])
    return roll, pitch, yaw


@dataclass(frozen=True)
class MapAlignment:
    """The map frame in local NED, fixed at the first keyframe.

    ``r_ned_map`` (3, 3): map-to-NED rotation. ``origin_ned_m`` (3,): NED position [m] of
    the map origin (the first keyframe's camera centre).
    """

    r_ned_map: np.ndarray
    origin_ned_m: np.ndarray

    @staticmethod
    def at_first_keyframe(q_ned_body_wxyz: np.ndarray | tuple[float, ...],
                          pos_ned_m: np.ndarray | tuple[float, ...]) -> MapAlignment:
        """Alignment from the autopilot's attitude [w, x, y, z] and position [m, NED] at the
        exposure of the first keyframe."""
        r = quat_to_rot(q_ned_body_wxyz) @ R_BODY_CAM
        return MapAlignment(r, np.asarray(pos_ned_m, dtype=np.float64).copy())

    def height_map(self, p_map: np.ndarray) -> float:
        """Vertical position of a camera centre above the map origin [map units, up]:
        the vertical of ``R_ned_map @ p_map``."""
        return -float(self.r_ned_map[2] @ np.asarray(p_map, dtype=np.float64))

    def height_above_ground_map(self, p_map: np.ndarray, points_map: np.ndarray) -> float:
        """The VSLAM height ``h_v`` [map units, up] (the scale EKF's measurement, paper
        eq. 5): the camera's height above the ground plane, as the median vertical distance
        to the map points it tracks (N, 3), so that ``h_v = lambda p_z`` with ``p_z`` the
        metric height above the ground, as the paper's pressure height ``p_z + b`` is.
        NaN with fewer than 10 points."""
        pts = np.asarray(points_map, dtype=np.float64)
        if pts.ndim != 2 or len(pts) < 10:
            return float("nan")
        down = self.r_ned_map[2]
        return float(np.median(pts @ down) - down @ np.asarray(p_map, dtype=np.float64))

    def position_ned(self, p_map: np.ndarray, scale: float) -> np.ndarray:
        """Metric NED position [m] of a camera centre in the map, ``scale`` = lambda [map
        units / m] (eq. 7)."""
        return self.origin_ned_m + self.r_ned_map @ np.asarray(p_map, dtype=np.float64) / scale

    def attitude_ned(self, r_map_cam: np.ndarray) -> np.ndarray:
        """Body-to-NED rotation (3, 3) from the tracker's camera-to-map rotation."""
        return self.r_ned_map @ r_map_cam @ R_BODY_CAM.T

    def covariance_ned(self, cov_map: np.ndarray, p_map: np.ndarray, scale: float,
                       scale_var: float) -> np.ndarray:
        """(3, 3) NED position covariance [m^2]: the tracker's map covariance rotated and
        scaled, plus the scale's uncertainty (d(p/lambda)/d lambda = -p / lambda^2)."""
        r = self.r_ned_map
        c = r @ np.asarray(cov_map, dtype=np.float64)[:3, :3] @ r.T / (scale * scale)
        d = r @ np.asarray(p_map, dtype=np.float64) / (scale * scale)
        return c + np.outer(d, d) * max(scale_var, 0.0)
