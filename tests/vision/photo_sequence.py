"""A downward camera's image folder over real ground photographs, for the offline runner.

scikit-image's bundled grass, gravel and brick photographs (greyscale, 512 x 512) tile a
plane (alternate tiles mirrored); a pinhole camera (752 x 480, f = 376 px, the issue's
calibration) looks straight down from ``height_m`` and flies ``path_m`` along x with a
0.5 m sideways sine and a gentle yaw, at ``rate_hz``. Each frame is an exact affine warp
of the plane (a downward pinhole over a plane), written as ``<t_ns>.png`` with stamps
from ``t0_ns``. Returns the true camera positions (N, 3) [m, the plane's frame, z down]
and the frames' times [s].
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np

WIDTH, HEIGHT, FOCAL_PX = 752, 480, 376.0
CALIBRATION = {"width": WIDTH, "height": HEIGHT, "fx": FOCAL_PX, "fy": FOCAL_PX,
               "cx": 375.5, "cy": 239.5, "model": "pinhole"}
TEXTURE_M_PER_PX = 0.004


def ground_texture() -> np.ndarray:
    """The tiled plane (greyscale uint8), 8 x 30 tiles of 512 px (2 m each)."""
    from skimage import data

    photos = [data.grass(), data.gravel(), data.brick()]
    tiles = [cv2.resize(p if p.ndim == 2 else cv2.cvtColor(p, cv2.COLOR_RGB2GRAY), (512, 512))
             for p in photos]

    def tile(i: int, j: int) -> np.ndarray:
        t = tiles[(i + 2 * j) % 3]
        return t[:, ::-1] if i % 2 else t

    return np.vstack([np.hstack([tile(i, j) for i in range(30)]) for j in range(8)])


def write_sequence(folder: Path, frames: int, path_m: float, height_m: float = 1.5,
                   rate_hz: float = 20.0, t0_ns: int = 1_000_000_000
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Write the frames and ``folder.parent / "calib.json"``; (positions (N, 3), t_s (N,))."""
    folder.mkdir(parents=True, exist_ok=True)
    tex = ground_texture()
    cx, cy = CALIBRATION["cx"], CALIBRATION["cy"]
    pos, times = [], []
    for k in range(frames):
        s = k / (frames - 1)
        x, y = 2.0 + path_m * s, 8.0 + 0.5 * math.sin(2 * math.pi * s)
        yaw = 0.2 * math.sin(math.pi * s)
        c, sn = math.cos(yaw), math.sin(yaw)
        # pixel (u, v) -> plane texture pixel: the inverse map of the warp
        a = np.array([[c, -sn], [sn, c]]) * height_m / FOCAL_PX / TEXTURE_M_PER_PX
        o = np.array([x, y]) / TEXTURE_M_PER_PX - a @ np.array([cx, cy])
        img = cv2.warpAffine(tex, np.hstack([a, o[:, None]]), (WIDTH, HEIGHT),
                             flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
        t_ns = t0_ns + int(round(k / rate_hz * 1e9))
        assert cv2.imwrite(str(folder / f"{t_ns}.png"), img)
        pos.append((x, y, height_m))
        times.append(t_ns * 1e-9)
    (folder.parent / "calib.json").write_text(json.dumps(CALIBRATION))
    return np.array(pos), np.array(times)
