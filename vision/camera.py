"""Camera models (pinhole and PTAM's FOV/ATAN model) loaded from a calibration JSON.

Frames and conventions
----------------------
* Camera frame: OpenCV's, x right, y down in the image, z along the optical axis.
* Pixel coordinates ``(u, v)``: u to the right, v down, the centre of the top-left pixel is
  ``(0, 0)`` (OpenCV convention), so a W x H image spans ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``.
* Mounting: :data:`R_BODY_CAM` is the one place that fixes how the camera sits on the
  vehicle (see its docstring). The simulator and the companion both use it.

Calibration JSON
----------------
``{"width": 752, "height": 480, "fx": .., "fy": .., "cx": .., "cy": .., "model": "fov",
"w": 0.92}``; ``model`` is ``"pinhole"`` (no ``w``) or ``"fov"`` (``w`` required, radians).
Optional documentation fields: ``name``, ``description``, ``shutter`` (``"global"`` or
``"rolling"``), ``fov_deg`` and ``fov_kind`` (``"diagonal"``, ``"horizontal"``). A file that
breaks the schema raises :class:`CalibrationError` naming the file and the field.

The FOV model (Devernay and Faugeras; PTAM's ``ATANCamera``) maps the radius ``r_u`` of the
normalised undistorted point ``(X/Z, Y/Z)`` to the distorted radius
``r_d = atan(2 r_u tan(w/2)) / w`` and the pixel is ``(cx + fx x_d, cy + fy y_d)`` with
``(x_d, y_d) = (r_d / r_u) (X/Z, Y/Z)``; its inverse is ``r_u = tan(r_d w) / (2 tan(w/2))``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np

from wire.config import ConfigError, field_path, read_json, schema_errors

# Rotation from camera frame to body FRD frame (columns: camera x, y, z axes in body).
R_BODY_CAM: np.ndarray = np.array(
    [[0.0, -1.0, 0.0],
     [1.0, 0.0, 0.0],
     [0.0, 0.0, 1.0]]
)
R_BODY_CAM.setflags(write=False)
"""Camera-to-body rotation of the downward camera, ``p_body = R_BODY_CAM @ p_cam``.

The camera looks straight down: camera z = body z (down), camera x (image right) = body y
(right wing), camera y (image down) = body -x (tail). So the top of the image points to the
nose, and with the vehicle level and yaw 0 (body = NED) the image right is east and the image
top is north. It is a +90 degree rotation about body z; the camera centre is taken at the
body origin (no lever arm).
"""

# Quaternion [w, x, y, z] of R_BODY_CAM (camera to body), +90 degrees about z.
Q_BODY_CAM_WXYZ: tuple[float, float, float, float] = (
    math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)
)

CALIBRATION_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "camera calibration",
    "type": "object",
    "additionalProperties": False,
    "required": ["width", "height", "fx", "fy", "cx", "cy", "model"],
    "properties": {
        "name": {"type": "string"},
        "description": {"type": "string"},
        "width": {"type": "integer", "minimum": 8, "maximum": 16384},
        "height": {"type": "integer", "minimum": 8, "maximum": 16384},
        "fx": {"type": "number", "exclusiveMinimum": 0},
        "fy": {"type": "number", "exclusiveMinimum": 0},
        "cx": {"type": "number"},
        "cy": {"type": "number"},
        "model": {"enum": ["pinhole", "fov"]},
        "w": {"type": "number", "exclusiveMinimum": 0, "exclusiveMaximum": 3.1415926},
        "shutter": {"enum": ["global", "rolling"]},
        "fov_deg": {"type": "number", "exclusiveMinimum": 0, "exclusiveMaximum": 360},
        "fov_kind": {"enum": ["diagonal", "horizontal", "vertical"]},
    },
    "allOf": [
        {
            "if": {"properties": {"model": {"const": "fov"}}, "required": ["model"]},
            "then": {"required": ["w"]},
            "else": {"not": {"required": ["w"]}},
        }
    ],
}


class CalibrationError(ConfigError):
    """An invalid calibration file; the message names the file and the field."""


def _schema_message(error: jsonschema.ValidationError) -> str:
    """``field: rule`` for a schema error; a missing field is named as the field."""
    base = field_path(error)
    prefix = "" if base == "<root>" else base + "."
    if error.validator == "required":
        missing = re.match(r"'([^']+)'", error.message)
        name = missing.group(1) if missing else "?"
        return f"{prefix}{name}: required (model {error.instance.get('model')!r})" \
            if name == "w" else f"{prefix}{name}: required field missing"
    if error.validator == "not" and list(error.schema_path)[:1] == ["allOf"]:
        return f"{prefix}w: not allowed for model 'pinhole'"
    return f"{base}: {error.message}"


@dataclass(frozen=True)
class CameraModel:
    """An intrinsic camera model: pinhole, or pinhole plus the FOV (ATAN) distortion.

    ``fx, fy, cx, cy`` are in pixels, ``w`` in radians (0 for pinhole). ``width`` and
    ``height`` are the image size in pixels.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    model: str = "pinhole"
    w: float = 0.0
    shutter: str = "global"
    name: str = ""

    def __post_init__(self) -> None:
        if self.model not in ("pinhole", "fov"):
            raise CalibrationError(f"model: {self.model!r} is not 'pinhole' or 'fov'")
        if self.model == "fov" and not 0.0 < self.w < math.pi:
            raise CalibrationError(f"w: {self.w} must be in (0, pi) for model 'fov'")
        if self.model == "pinhole" and self.w != 0.0:
            raise CalibrationError("w: not allowed for model 'pinhole'")

    # ---------------------------------------------------------------- construction
    @staticmethod
    def from_dict(data: Any, source: str = "<calibration>") -> CameraModel:
        """Validate ``data`` against :data:`CALIBRATION_SCHEMA` and build the model."""
        errors = schema_errors(data, CALIBRATION_SCHEMA)
        if errors:
            more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
            raise CalibrationError(f"{source}: {_schema_message(errors[0])}{more}")
        for key, v in data.items():  # NaN passes the schema's bounds; json reads NaN, inf
            if isinstance(v, float) and not math.isfinite(v):
                raise CalibrationError(f"{source}: {key}: {v} is not a finite number")
        return CameraModel(
            width=int(data["width"]),
            height=int(data["height"]),
            fx=float(data["fx"]),
            fy=float(data["fy"]),
            cx=float(data["cx"]),
            cy=float(data["cy"]),
            model=str(data["model"]),
            w=float(data.get("w", 0.0)),
            shutter=str(data.get("shutter", "global")),
            name=str(data.get("name", "")),
        )

    @staticmethod
    def load(path: str | Path) -> CameraModel:
        """Read and validate a calibration JSON file (raises :class:`CalibrationError`)."""
        return CameraModel.from_dict(read_json(path, CalibrationError), str(Path(path)))

    # ---------------------------------------------------------------- radial maps
    def _distort_radius(self, r_u: np.ndarray) -> np.ndarray:
        """Distortion factor ``r_d / r_u`` for undistorted normalised radii (any shape)."""
        if self.model == "pinhole":
            return np.ones_like(r_u)
        k = 2.0 * math.tan(0.5 * self.w)
        small = r_u < 1e-8
        safe = np.where(small, 1.0, r_u)
        factor = np.arctan(safe * k) / (self.w * safe)
        return np.where(small, k / self.w, factor)

    def _undistort_radius(self, r_d: np.ndarray) -> np.ndarray:
        """Factor ``r_u / r_d`` for distorted normalised radii; NaN beyond 90 degrees."""
        if self.model == "pinhole":
            return np.ones_like(r_d)
        k = 2.0 * math.tan(0.5 * self.w)
        small = r_d < 1e-8
        safe = np.where(small, 1.0, r_d)
        angle = safe * self.w
        with np.errstate(invalid="ignore", divide="ignore"):
            factor = np.where(angle < 0.5 * math.pi, np.tan(angle) / (k * safe), np.nan)
        return np.where(small, self.w / k, factor)

    @property
    def max_ray_angle_rad(self) -> float:
        """Largest angle between the optical axis and the ray of any image corner."""
        corners = np.array(
            [[-0.5, -0.5], [self.width - 0.5, -0.5], [-0.5, self.height - 0.5],
             [self.width - 0.5, self.height - 0.5]]
        )
        rays = self.unproject(corners)
        return float(np.max(np.arccos(np.clip(rays[:, 2], -1.0, 1.0))))

    # ---------------------------------------------------------------- project / unproject
    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Project camera-frame points to pixels.

        ``points_cam``: (N, 3) in the camera frame (any unit). Returns (N, 2) pixels
        ``(u, v)``; rows for points with ``z <= 0`` (behind the camera) are NaN. Pixels
        outside the image are returned as computed (check with :meth:`in_image`).
        """
        p = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        z = p[:, 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            inv_z = np.where(z > 0.0, 1.0 / z, np.nan)
        x = p[:, 0] * inv_z
        y = p[:, 1] * inv_z
        factor = self._distort_radius(np.hypot(x, y))
        out = np.empty((p.shape[0], 2))
        out[:, 0] = self.cx + self.fx * factor * x
        out[:, 1] = self.cy + self.fy * factor * y
        return out

    def unproject(self, pixels: np.ndarray) -> np.ndarray:
        """Unit rays (N, 3) in the camera frame for pixels (N, 2) ``(u, v)``.

        Rows whose distorted radius lies past the model's 90 degree limit are NaN.
        """
        px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        xd = (px[:, 0] - self.cx) / self.fx
        yd = (px[:, 1] - self.cy) / self.fy
        factor = self._undistort_radius(np.hypot(xd, yd))
        rays = np.empty((px.shape[0], 3))
        rays[:, 0] = xd * factor
        rays[:, 1] = yd * factor
        rays[:, 2] = 1.0
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        return rays

    def in_image(self, pixels: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        """Boolean (N,) mask of pixels at least ``margin_px`` inside the image (NaN -> False)."""
        px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        with np.errstate(invalid="ignore"):
            return (
                (px[:, 0] >= margin_px - 0.5)
                & (px[:, 0] <= self.width - 0.5 - margin_px)
                & (px[:, 1] >= margin_px - 0.5)
                & (px[:, 1] <= self.height - 0.5 - margin_px)
            )

    def pixel_grid_rays(self) -> np.ndarray:
        """Unit rays (H, W, 3) of every pixel centre, row-major like the image."""
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64),
                           np.arange(self.height, dtype=np.float64))
        rays = self.unproject(np.stack([u.ravel(), v.ravel()], axis=1))
        return rays.reshape(self.height, self.width, 3)

    def focal_px(self) -> float:
        """Pixels per radian at the image centre (geometric mean of the two axes)."""
        k = 1.0 if self.model == "pinhole" else 2.0 * math.tan(0.5 * self.w) / self.w
        return math.sqrt(self.fx * self.fy) * k


def default_calibration_path() -> Path:
    """Path of the project's default downward camera, package data of :mod:`vision`
    (``vision/data/downward_fov150.json``; ``cameras/downward_fov150.json`` in the
    repository links to it), so an installed wheel finds it from any directory."""
    return Path(str(resources.files("vision").joinpath("data", "downward_fov150.json")))
