"""Camera model: round trip, FOV model against the closed form, pinhole, calibration files."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vision.camera import (
    Q_BODY_CAM_WXYZ,
    R_BODY_CAM,
    CalibrationError,
    CameraModel,
    default_calibration_path,
)

FOV = CameraModel.load(default_calibration_path())
PIN = CameraModel(640, 480, 500.0, 510.0, 320.0, 240.0)


def test_default_calibration_is_752x480_150deg_diagonal_fov_model():
    assert (FOV.width, FOV.height, FOV.model, FOV.shutter) == (752, 480, "fov", "global")
    assert math.degrees(FOV.max_ray_angle_rad) == pytest.approx(75.0, abs=0.01)


@settings(max_examples=200, deadline=None)
@given(
    u=st.floats(-0.5, 751.5), v=st.floats(-0.5, 479.5), depth=st.floats(0.01, 100.0),
    fov=st.booleans(),
)
def test_unproject_project_round_trip(u, v, depth, fov):
    cam = FOV if fov else PIN
    if not fov:
        u, v = u * 640 / 752, v
    ray = cam.unproject(np.array([[u, v]]))
    assert np.linalg.norm(ray) == pytest.approx(1.0)
    back = cam.project(ray * depth)
    np.testing.assert_allclose(back, [[u, v]], atol=1e-6)


@settings(max_examples=200, deadline=None)
@given(x=st.floats(-3.5, 3.5), y=st.floats(-3.5, 3.5), z=st.floats(0.05, 50.0))
def test_project_unproject_round_trip_points(x, y, z):
    p = np.array([[x * z, y * z, z]])
    ray = FOV.unproject(FOV.project(p))
    np.testing.assert_allclose(ray, p / np.linalg.norm(p), atol=1e-9)


def test_fov_model_matches_closed_form():
    w = FOV.w
    rng = np.random.default_rng(3)
    pts = rng.uniform([-2, -2, 0.5], [2, 2, 3], size=(500, 3))
    px = FOV.project(pts)
    xn, yn = pts[:, 0] / pts[:, 2], pts[:, 1] / pts[:, 2]
    ru = np.hypot(xn, yn)
    rd = np.arctan(2 * ru * np.tan(w / 2)) / w
    np.testing.assert_allclose(px[:, 0], FOV.cx + FOV.fx * xn * rd / ru, rtol=1e-12)
    np.testing.assert_allclose(px[:, 1], FOV.cy + FOV.fy * yn * rd / ru, rtol=1e-12)
    # angle theta off axis lands at radius f * atan(2 tan(theta) tan(w/2)) / w
    theta = math.radians(60.0)
    r_px = FOV.fx * math.atan(2 * math.tan(theta) * math.tan(w / 2)) / w
    p = FOV.project(np.array([[math.sin(theta), 0.0, math.cos(theta)]]))
    assert p[0, 0] - FOV.cx == pytest.approx(r_px, rel=1e-12)
    # the principal point and the small-angle slope f * 2 tan(w/2) / w
    c = FOV.project(np.array([[0.0, 0.0, 1.0], [1e-6, 0.0, 1.0]]))
    np.testing.assert_allclose(c[0], [FOV.cx, FOV.cy])
    assert (c[1, 0] - FOV.cx) / 1e-6 == pytest.approx(FOV.focal_px(), rel=1e-6)


def test_pinhole_special_case():
    pts = np.array([[0.1, -0.2, 2.0], [1.0, 1.0, 1.0], [-3.0, 0.5, 10.0]])
    px = PIN.project(pts)
    np.testing.assert_allclose(px[:, 0], 320 + 500 * pts[:, 0] / pts[:, 2])
    np.testing.assert_allclose(px[:, 1], 240 + 510 * pts[:, 1] / pts[:, 2])
    # tiny w is (almost) the pinhole with focal length fx
    near = CameraModel(640, 480, 500.0, 510.0, 320.0, 240.0, model="fov", w=1e-5)
    np.testing.assert_allclose(near.project(pts), px, atol=1e-6)


def test_points_behind_and_beyond_90_degrees_are_nan():
    px = FOV.project(np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]))
    assert np.isnan(px).all()
    far = FOV.cx + FOV.fx * (math.pi / 2 / FOV.w) * 1.01
    assert np.isnan(FOV.unproject(np.array([[far, FOV.cy]]))).all()


def test_in_image_and_grid_rays():
    assert FOV.in_image(np.array([[0, 0], [751, 479], [752, 10], [np.nan, 1]])).tolist() == [
        True, True, False, False]
    rays = FOV.pixel_grid_rays()
    assert rays.shape == (480, 752, 3)
    np.testing.assert_allclose(FOV.project(rays[100, 200][None]), [[200, 100]], atol=1e-9)


def _write(tmp_path, **over):
    data = json.loads(default_calibration_path().read_text())
    data.update(over)
    for k in [k for k, v in over.items() if v is None]:
        del data[k]
    p = tmp_path / "cal.json"
    p.write_text(json.dumps(data))
    return p


@pytest.mark.parametrize(
    ("over", "field"),
    [
        ({"fx": -1.0}, "fx"),
        ({"width": "752"}, "width"),
        ({"model": "kb4"}, "model"),
        ({"w": None}, "w"),
        ({"model": "pinhole"}, "w"),
        ({"cy": None}, "cy"),
        ({"focal": 3.0}, "focal"),
    ],
)
def test_calibration_errors_name_file_and_field(tmp_path, over, field):
    p = _write(tmp_path, **over)
    with pytest.raises(CalibrationError) as exc:
        CameraModel.load(p)
    msg = str(exc.value)
    assert msg.startswith(str(p)) and field in msg.split(": ", 1)[1]
    assert isinstance(exc.value, ValueError)


def test_calibration_syntax_error_and_missing_file(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text("{ nope")
    with pytest.raises(CalibrationError, match="bad.json: line 1"):
        CameraModel.load(p)
    with pytest.raises(CalibrationError, match="cannot read"):
        CameraModel.load(tmp_path / "missing.json")


def test_mounting_rotation():
    # proper rotation, and the quaternion says the same thing
    np.testing.assert_allclose(R_BODY_CAM @ R_BODY_CAM.T, np.eye(3))
    assert np.linalg.det(R_BODY_CAM) == pytest.approx(1.0)
    w, x, y, z = Q_BODY_CAM_WXYZ
    r = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
    np.testing.assert_allclose(r, R_BODY_CAM, atol=1e-12)
    # optical axis down, image right = body right, image down = body tail
    np.testing.assert_allclose(R_BODY_CAM @ [0, 0, 1], [0, 0, 1])
    np.testing.assert_allclose(R_BODY_CAM @ [1, 0, 0], [0, 1, 0])
    np.testing.assert_allclose(R_BODY_CAM @ [0, 1, 0], [-1, 0, 0])
