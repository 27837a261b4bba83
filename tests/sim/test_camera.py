"""Rendered downward camera: geometry through the camera model, mounting, level of detail,
noise, blur, determinism, the poor regions and the frame payload."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from sim.camera import CameraFrame, CameraRenderer, quat_to_rot
from sim.world import PoorRegion, World, WorldConfig, make_world
from vision.camera import R_BODY_CAM, CameraModel, default_calibration_path

CAL = CameraModel.load(default_calibration_path())
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


def _q(axis, angle_rad):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle_rad / 2)], math.sin(angle_rad / 2) * a])


def _dot_world(n=1024, texel_m=0.01, dots_ne_m=((0.0, 0.0),)):
    """A black ground with small white squares at given (north, east), mip levels built."""
    cfg = WorldConfig(kind="indoor", seed=0, texel_m=texel_m, size_texels=n)
    img = np.zeros((n, n), np.uint8)
    for north, east in dots_ne_m:
        r, c = int(round(north / texel_m)) % n, int(round(east / texel_m)) % n
        img[np.ix_(np.arange(r - 2, r + 3) % n, np.arange(c - 2, c + 3) % n)] = 255
    levels = [img]
    while levels[-1].shape[0] > 32:
        levels.append(cv2.pyrDown(levels[-1]))
    return World(cfg, tuple(levels))


def _centroid(img):
    m = cv2.moments((img > 40).astype(np.uint8) * img, binaryImage=False)
    return np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]])


# -- the reference projection, independent of vision.camera.CameraModel: the calibration
# file read as JSON, the mounting stated as axes, the rotation by OpenCV (Rodrigues), the
# pinhole part by cv2.projectPoints and PTAM's ATAN (FOV) distortion written out here
CAL_JSON = json.loads(default_calibration_path().read_text())
# camera x (image right) = body y (right wing), camera y (image down) = body -x (to the
# tail), camera z (optical axis) = body z (down): columns are the camera axes in the body
BODY_FROM_CAM = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def reference_pixel(point_ned, pos_ned, axis, angle_rad):
    """Where the point should appear: NED point, camera at ``pos_ned`` on a vehicle rotated
    by ``angle_rad`` about ``axis`` (body to NED)."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    ned_from_body, _ = cv2.Rodrigues(a * angle_rad)
    cam_from_ned = (ned_from_body @ BODY_FROM_CAM).T
    rvec, _ = cv2.Rodrigues(cam_from_ned)
    tvec = -cam_from_ned @ np.asarray(pos_ned, float)
    xy, _ = cv2.projectPoints(np.asarray([point_ned], float), rvec, tvec, np.eye(3), None)
    x, y = xy.reshape(2)  # normalised pinhole coordinates X/Z, Y/Z
    w = CAL_JSON["w"]
    r_u = math.hypot(x, y)
    r_d = math.atan(2.0 * r_u * math.tan(w / 2.0)) / w  # FOV model (Devernay, Faugeras)
    k = r_d / r_u if r_u > 0 else 2.0 * math.tan(w / 2.0) / w
    return np.array([CAL_JSON["cx"] + CAL_JSON["fx"] * k * x,
                     CAL_JSON["cy"] + CAL_JSON["fy"] * k * y])


def _quat(axis, angle_rad):
    return _q(axis, angle_rad) if angle_rad else LEVEL


@pytest.mark.parametrize(
    ("pos", "axis", "angle_deg", "dot"),
    [
        ((0.3, -0.2, -1.5), (0, 0, 1), 0.0, (0.5, 0.25)),
        ((0.0, 0.0, -2.0), (0, 0, 1), 70.0, (0.5, 0.25)),
        ((-0.4, 0.5, -1.2), (1, 0.4, 0.3), 18.0, (0.5, 0.25)),
        ((0.0, 0.0, -1.0), (0, 0, 1), 0.0, (0.4, 1.4)),  # far out: 56 deg off the axis
        ((0.2, 0.1, -0.8), (0.3, -1, 0), 25.0, (-0.3, 0.6)),
    ],
)
def test_ground_point_lands_where_the_reference_projection_puts_it(pos, axis, angle_deg, dot):
    world = _dot_world(dots_ne_m=(dot,))
    ren = CameraRenderer(CAL, world, seed=0, noise_std=0.0, sky_value=0)
    q = _quat(axis, math.radians(angle_deg))
    img = ren.render(np.array(pos), q)
    expected = reference_pixel((*dot, 0.0), pos, axis, math.radians(angle_deg))
    assert 20 < expected[0] < CAL_JSON["width"] - 20 and 20 < expected[1] < CAL_JSON["height"] - 20
    np.testing.assert_allclose(_centroid(img), expected, atol=0.6)
    # ground_point inverts it
    g = ren.ground_point(np.array(pos), q, expected[None])[0]
    np.testing.assert_allclose(g, [*dot, 0.0], atol=1e-6)


def test_the_reference_projection_is_the_calibrations_model():
    """The reference and vision.camera agree (the renderer is checked against the
    reference above, so a change in either shows up in one of the two tests)."""
    pts = [((0.5, 0.25, 0.0), (0.3, -0.2, -1.5), (0, 0, 1), 0.0),
           ((1.2, -0.9, 0.0), (0.0, 0.0, -1.0), (1, 0.4, 0.3), math.radians(18))]
    for p, pos, axis, ang in pts:
        r_ned_cam = quat_to_rot(_quat(axis, ang)) @ R_BODY_CAM
        p_cam = r_ned_cam.T @ (np.array(p) - np.array(pos))
        np.testing.assert_allclose(CAL.project(p_cam[None])[0],
                                   reference_pixel(p, pos, axis, ang), atol=1e-6)


def test_mounting_north_is_image_top_and_east_is_image_right():
    ren = CameraRenderer(CAL, _dot_world(dots_ne_m=((0.8, 0.0),)), seed=0, noise_std=0.0)
    u, v = _centroid(ren.render(np.array([0.0, 0.0, -1.0]), LEVEL))
    assert v < CAL.cy - 100 and abs(u - CAL.cx) < 1.0
    ren = CameraRenderer(CAL, _dot_world(dots_ne_m=((0.0, 0.8),)), seed=0, noise_std=0.0)
    u, v = _centroid(ren.render(np.array([0.0, 0.0, -1.0]), LEVEL))
    assert u > CAL.cx + 100 and abs(v - CAL.cy) < 1.0
    # yaw 90 degrees: the nose (image top) points east
    u, v = _centroid(ren.render(np.array([0.0, 0.0, -1.0]), _q([0, 0, 1], math.pi / 2)))
    assert v < CAL.cy - 100 and abs(u - CAL.cx) < 1.0


def test_ground_repeats_with_the_texture_period():
    world = make_world(WorldConfig(kind="outdoor", seed=5, size_texels=1024))
    ren = CameraRenderer(CAL, world, seed=0, noise_std=0.0)
    p = world.config.period_m
    a = ren.render(np.array([0.2, 0.1, -1.0]), LEVEL)
    b = ren.render(np.array([0.2 + 3 * p, 0.1 - 7 * p, -1.0]), LEVEL)
    assert np.abs(a.astype(int) - b.astype(int)).max() <= 1


def test_level_of_detail_prevents_aliasing():
    # a one-texel checkerboard: any sample without prefiltering is black or white
    n = 1024
    cfg = WorldConfig(kind="indoor", seed=0, texel_m=0.002, size_texels=n)
    checker = ((np.indices((n, n)).sum(axis=0) % 2) * 255).astype(np.uint8)
    levels = [checker]
    while levels[-1].shape[0] > 32:
        levels.append(cv2.pyrDown(levels[-1]))
    ren = CameraRenderer(CAL, World(cfg, tuple(levels)), seed=0, noise_std=0.0)
    img = ren.render(np.array([0.0, 0.0, -3.0]), LEVEL).astype(float)
    assert abs(img.mean() - 127.5) < 3.0
    assert img.std() < 6.0
    # and sharp detail survives close up: a 4-texel pattern seen at 1 m is still resolved
    n4 = ((np.indices((n, n)) // 2).sum(axis=0) % 2 * 255).astype(np.uint8)
    levels = [n4]
    while levels[-1].shape[0] > 32:
        levels.append(cv2.pyrDown(levels[-1]))
    ren = CameraRenderer(CAL, World(cfg, tuple(levels)), seed=0, noise_std=0.0)
    img = ren.render(np.array([0.0, 0.0, -1.0]), LEVEL)
    assert img[200:280, 336:416].std() > 40.0


def test_noise_is_seeded_and_has_the_requested_std():
    world = make_world(WorldConfig(kind="indoor", seed=1, size_texels=512))
    pose = (np.array([0.0, 0.0, -1.4]), LEVEL)
    a1 = CameraRenderer(CAL, world, seed=7, noise_std=3.0).render(*pose)
    a2 = CameraRenderer(CAL, world, seed=7, noise_std=3.0).render(*pose)
    ren = CameraRenderer(CAL, world, seed=8, noise_std=3.0)
    b1, b2 = ren.render(*pose), ren.render(*pose)
    assert np.array_equal(a1, a2)
    assert not np.array_equal(a1, b1) and not np.array_equal(b1, b2)
    diff = b1.astype(float) - b2.astype(float)
    assert diff.std() == pytest.approx(3.0 * math.sqrt(2.0), rel=0.1)


def test_motion_blur_smooths_along_the_motion():
    world = make_world(WorldConfig(kind="outdoor", seed=2, size_texels=1024))
    ren = CameraRenderer(CAL, world, seed=0, noise_std=0.0)
    pos = np.array([0.0, 0.0, -1.0])
    sharp = ren.render(pos, LEVEL).astype(np.float32)
    blurred = ren.render(pos, LEVEL, vel_ned_mps=np.array([2.0, 0.0, 0.0]), exposure_s=0.01,
                         blur_samples=7).astype(np.float32)
    # north motion = vertical in the image: vertical gradients drop, horizontal ones less
    gy_s = np.abs(np.diff(sharp, axis=0))[150:330, 300:450].mean()
    gy_b = np.abs(np.diff(blurred, axis=0))[150:330, 300:450].mean()
    gx_s = np.abs(np.diff(sharp, axis=1))[150:330, 300:450].mean()
    gx_b = np.abs(np.diff(blurred, axis=1))[150:330, 300:450].mean()
    assert gy_b < 0.6 * gy_s
    assert gy_b / gy_s < gx_b / gx_s - 0.15


def test_world_is_seeded_and_poor_regions_are_poor():
    regions = (PoorRegion("uniform", 0.5, 2.5, 0.5, 2.5),
               PoorRegion("paving", -2.5, -0.5, 0.5, 2.5))
    cfg = WorldConfig(kind="outdoor", seed=3, size_texels=1024, poor_regions=regions)
    w1, w2 = make_world(cfg), make_world(cfg)
    assert np.array_equal(w1.levels[0], w2.levels[0])
    other = make_world(WorldConfig(kind="outdoor", seed=4, size_texels=1024))
    assert not np.array_equal(w1.levels[0], other.levels[0])
    north, east = np.meshgrid(np.linspace(0.6, 2.4, 50), np.linspace(0.6, 2.4, 50))
    assert np.all(w1.sample(north, east) == 128)
    ren = CameraRenderer(CAL, w1, seed=0, noise_std=2.0)
    fast = cv2.FastFeatureDetector_create(threshold=20)
    textured = ren.render(np.array([-4.0, -3.0, -1.0]), LEVEL)
    uniform = ren.render(np.array([1.5, 1.5, -0.3]), LEVEL)
    n_tex = len(fast.detect(textured))
    n_uni = len(fast.detect(uniform[100:380, 150:600]))
    assert n_tex > 1000 and n_uni < 5
    # paving: strong regular joints, near-uniform tiles
    tiles = w1.sample(*np.meshgrid(np.linspace(-2.4, -0.6, 200), np.linspace(0.6, 2.4, 200)))
    assert set(np.unique(tiles[tiles < 120]).tolist()) == {95}
    with pytest.raises(ValueError, match="kind"):
        PoorRegion("lava", 0, 1, 0, 1)
    with pytest.raises(ValueError, match="size_texels"):
        WorldConfig(size_texels=1000)


def test_indoor_and_outdoor_have_corners_everywhere():
    for kind in ("indoor", "outdoor"):
        world = make_world(WorldConfig(kind=kind, seed=1, size_texels=1024))
        img = CameraRenderer(CAL, world, seed=0).render(np.array([0.0, 0.0, -1.4]), LEVEL)
        kps = cv2.FastFeatureDetector_create(threshold=15).detect(img)
        pts = np.array([k.pt for k in kps])
        hist, _, _ = np.histogram2d(pts[:, 0], pts[:, 1], bins=(4, 3), range=((0, 752), (0, 480)))
        assert hist.min() > 20, (kind, hist)


def test_camera_below_ground_is_refused():
    ren = CameraRenderer(CAL, _dot_world(n=256), seed=0)
    with pytest.raises(ValueError, match="below the ground"):
        ren.render(np.array([0.0, 0.0, 0.5]), LEVEL)


@pytest.mark.parametrize("height_m, dark", [(0.0028, True), (0.0, True), (-0.5, True),
                                           (0.05, False), (1.4, False)])
def test_the_sim_camera_on_the_ground_sees_black_and_does_not_stop_the_sim(height_m, dark):
    """GIVEN a landing that puts the camera's origin at (or through) the ground (it stopped
    an experiments flight) WHEN the sim takes a frame THEN a black one, no exception."""
    from sim.camera_publisher import frame_image
    from sim.plant import Truth

    ren = CameraRenderer(CAL, _dot_world(n=256), seed=0)
    truth = Truth(0, (0.0, 0.0, -height_m), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0,) * 3,
                  (0.0,) * 3, (0.0,) * 3, 47.0, 8.0, 488.0, 95500.0, 15.0, True)
    img = frame_image(ren, truth)
    assert img.shape == ren.shape and img.dtype == np.uint8
    assert (img.max() == 0) == dark


def test_horizon_shows_sky():
    ren = CameraRenderer(CAL, _dot_world(n=256), seed=0, noise_std=0.0, sky_value=200)
    img = ren.render(np.array([0.0, 0.0, -2.0]), _q([0, 1, 0], math.radians(35)))
    assert img[0, 0] == 200 and img[0, -1] == 200 and img[240, 376] != 200


def test_frame_payload_round_trip_and_errors():
    img = np.arange(752 * 480, dtype=np.uint32).reshape(480, 752).astype(np.uint8)
    f = CameraFrame.from_image(img, 123_456_789)
    payload = f.encode()
    assert len(payload) == 24 + 752 * 480 and payload[:4] == b"MFCF"
    g = CameraFrame.decode(payload)
    assert g == f and np.array_equal(g.image(), img)
    with pytest.raises(ValueError):
        CameraFrame.decode(b"XXXX" + payload[4:])
    with pytest.raises(ValueError):
        CameraFrame.decode(payload[:10])
    with pytest.raises(ValueError):
        CameraFrame(0, 752, 480, b"short")
