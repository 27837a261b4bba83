"""3D objects in the rendered world: boxes and cylinders on the ground, ray cast per pixel.

The reference for "where the object should appear" is independent of the renderer's ray
casting and of ``vision.camera``: every sampled pixel's ray (the calibration file's ATAN
model inverted here, the mounting stated as axes, the attitude turned by OpenCV's
Rodrigues) is marched in 2 cm steps from the camera and the first step inside a solid
(``WorldObject.contains``) is bisected down to 0.1 mm.
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from sim.camera import GROUND, SKY, CameraRenderer, quat_to_rot
from sim.world import World, WorldConfig, WorldObject, make_world, scatter_objects
from vision.camera import R_BODY_CAM, CameraModel, default_calibration_path

CAL = CameraModel.load(default_calibration_path())
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
BOX = WorldObject("box", 0.6, 0.7, 0.8, length_m=0.8, width_m=0.5, yaw_rad=0.4)
CYL = WorldObject("cylinder", -0.2, 0.35, 1.1, radius_m=0.2)


def _q(axis, angle_rad):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle_rad / 2)], math.sin(angle_rad / 2) * a])


def _pyramid(img):
    levels = [img]
    while levels[-1].shape[0] > 32:
        levels.append(cv2.pyrDown(levels[-1]))
    return tuple(levels)


def _flat_world(objects, greys, n=256):
    """Black ground; object i has a uniform texture of grey level ``greys[i]``."""
    cfg = WorldConfig(kind="indoor", seed=0, texel_m=0.01, size_texels=n, objects=objects,
                      object_texture_texels=64)
    ground = _pyramid(np.zeros((n, n), np.uint8))
    obj = tuple(_pyramid(np.full((64, 64), g, np.uint8)) for g in greys)
    return World(cfg, ground, obj)


CAL_JSON = json.loads(default_calibration_path().read_text())
# camera x = body y (right wing), camera y = body -x (tail), camera z = body z (down)
BODY_FROM_CAM = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def reference_rays_ned(pixels, q):
    """Unit NED rays of ``pixels`` (N, 2) for attitude ``q`` [w, x, y, z]: the ATAN (FOV)
    model's inverse r_u = tan(r_d w) / (2 tan(w / 2)), written here."""
    px = np.asarray(pixels, float).reshape(-1, 2)
    xd = (px[:, 0] - CAL_JSON["cx"]) / CAL_JSON["fx"]
    yd = (px[:, 1] - CAL_JSON["cy"]) / CAL_JSON["fy"]
    w = CAL_JSON["w"]
    r_d = np.hypot(xd, yd)
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(r_d > 1e-12, np.tan(r_d * w) / (2.0 * math.tan(w / 2.0) * r_d),
                     w / (2.0 * math.tan(w / 2.0)))
    rays = np.stack([xd * k, yd * k, np.ones_like(xd)], axis=1)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    qw, qv = float(q[0]), np.asarray(q[1:], float)
    angle = 2.0 * math.atan2(float(np.linalg.norm(qv)), qw)
    axis = qv / np.linalg.norm(qv) if np.linalg.norm(qv) > 0 else np.array([0.0, 0.0, 1.0])
    ned_from_body, _ = cv2.Rodrigues(axis * angle)
    return rays @ (ned_from_body @ BODY_FROM_CAM).T


def _march(objects, pos, q, pixels, step_m=0.02, max_m=6.0):
    """Index of the first object along each pixel's ray (-1 ground / none) and its range."""
    d = reference_rays_ned(pixels, q)
    n = len(d)
    label = np.full(n, -1)
    t_hit = np.full(n, np.inf)
    with np.errstate(divide="ignore"):
        t_ground = np.where(d[:, 2] > 0, -pos[2] / d[:, 2], np.inf)
    for k in range(1, int(max_m / step_m) + 1):
        t = k * step_m
        todo = (label < 0) & (t < t_ground)
        if not todo.any():
            break
        idx = np.flatnonzero(todo)
        p = pos + t * d[idx]
        for i, obj in enumerate(objects):
            inside = obj.contains(p) & (label[idx] < 0)
            if not inside.any():
                continue
            j = idx[inside]
            lo, hi = np.full(len(j), t - step_m), np.full(len(j), t)
            for _ in range(8):  # 2 cm / 2**8 < 0.1 mm
                mid = 0.5 * (lo + hi)
                ins = obj.contains(pos + mid[:, None] * d[j])
                hi = np.where(ins, mid, hi)
                lo = np.where(ins, lo, mid)
            label[j] = i
            t_hit[j] = hi
    return label, t_hit


POSES = [
    ((0.0, 0.0, -2.5), LEVEL, 300),
    ((-1.3, -0.7, -1.9), _q([0, 1, 0], math.radians(35)), 300),  # CYL hides part of BOX
    ((1.5, 1.6, -1.5), _q([0, 0, 1], math.radians(140)), 0),  # close to BOX, CYL far
]


@pytest.mark.parametrize(("pos", "q", "min_cyl"), POSES)
def test_objects_appear_where_the_camera_model_projects_them(pos, q, min_cyl):
    pos = np.array(pos)
    objects = (BOX, CYL)
    ren = CameraRenderer(CAL, _flat_world(objects, (250, 60)), seed=0, noise_std=0.0,
                         sky_value=0)
    img = ren.render(pos, q)
    uu, vv = np.meshgrid(np.arange(1, 752, 4), np.arange(1, 480, 4))
    pix = np.column_stack([uu.ravel(), vv.ravel()]).astype(float)
    want, t_want = _march(objects, pos, q, pix)
    assert (want == 0).sum() > 250 and (want == 1).sum() >= min_cyl  # in view
    # the rendered grey tells which surface a pixel shows: ground 0, CYL 28-70, BOX >= 117
    val = img[vv.ravel(), uu.ravel()]
    got = np.where(val < 14, -1, np.where(val < 95, 1, 0))
    bad = got != want
    assert bad.mean() < 0.003, bad.mean()
    # the few disagreements sit on a silhouette (a neighbour 4 px away is labelled apart)
    lab = want.reshape(uu.shape)
    pad = np.pad(lab, 1, mode="edge")
    edge = np.zeros_like(lab, bool)
    for dr, dc in ((0, 1), (1, 0), (1, 2), (2, 1), (0, 0), (2, 2), (0, 2), (2, 0)):
        edge |= pad[dr:dr + lab.shape[0], dc:dc + lab.shape[1]] != lab
    assert not (bad.reshape(lab.shape) & ~edge).any()
    # surface_point agrees with the march on what is hit and where
    pts, which = ren.surface_point(pos, q, pix)
    same = np.where(which < 0, -1, which) == want
    assert same.mean() > 0.997 and not (~same.reshape(lab.shape) & ~edge).any()
    on_obj = same & (want >= 0)
    rng = np.linalg.norm(pts[on_obj] - pos, axis=1)
    np.testing.assert_allclose(rng, t_want[on_obj], atol=2e-4)
    # only rays that point above the horizon see the sky
    up = reference_rays_ned(pix, q)[:, 2] <= 0
    assert np.array_equal(which == SKY, up)


def test_object_corner_projects_to_the_silhouette_and_sides_are_textured_by_height():
    """A box whose texture is a ramp in height: the grey of every side pixel says the height
    of the surface point the camera model puts there."""
    n = 256
    ramp = np.repeat(np.rint(np.linspace(40.0, 255.0, n))[:, None], n, axis=1).astype(np.uint8)
    box = WorldObject("box", 0.5, 0.0, 0.6, length_m=0.6, width_m=0.6)
    cfg = WorldConfig(kind="indoor", seed=0, texel_m=0.01, size_texels=256, objects=(box,),
                      object_texture_texels=n, object_texel_m=0.004)  # period 1.024 m
    world = World(cfg, _pyramid(np.zeros((256, 256), np.uint8)), (_pyramid(ramp),))
    ren = CameraRenderer(CAL, world, seed=0, noise_std=0.0)
    pos, q = np.array([-0.2, 0.0, -2.0]), LEVEL
    img = ren.render(pos, q).astype(float)
    r_ned_cam = quat_to_rot(q) @ R_BODY_CAM
    # the top corners of the box, projected: just inside them the box shows
    top = np.array([[0.5 + sx * 0.3, sy * 0.3, -0.6] for sx in (-1, 1) for sy in (-1, 1)])
    centre_px = CAL.project((r_ned_cam.T @ (np.array([0.5, 0.0, -0.6]) - pos))[None])[0]
    for corner in top:
        px = CAL.project((r_ned_cam.T @ (corner - pos))[None])[0]
        assert CAL.in_image(px[None], 5.0)[0]
        inward = (centre_px - px) / np.linalg.norm(centre_px - px)
        inside = np.rint(px + 2.5 * inward).astype(int)
        assert img[inside[1], inside[0]] > 0
    # the -x side (south, facing the camera) at pixels along the image column of the centre
    rows = np.arange(int(centre_px[1]) + 5, 480)
    pix = np.column_stack([np.full(len(rows), centre_px[0]), rows]).astype(float)
    pts, which = ren.surface_point(pos, q, pix)
    side = (which == 0) & (np.abs(pts[:, 0] - 0.2) < 1e-6) & (-pts[:, 2] > 0.02)
    assert side.sum() > 20
    height = -pts[side, 2]
    tex = 40.0 + height / 0.004 * 215.0 / (n - 1)  # the ramp's grey at that height
    sun = cfg.sun_direction_ned
    shade = (0.4 + 0.6 * max(0.0, -sun[0])) / (0.4 + 0.6 * math.sin(math.radians(50.0)))
    got = img[rows[side], int(round(centre_px[0]))]
    np.testing.assert_allclose(got, tex * shade, atol=4.0)


def test_objects_leave_the_ground_unchanged_and_are_seeded():
    objs = scatter_objects(3, 4, (-2.0, 2.0), (-2.0, 2.0))
    assert objs == scatter_objects(3, 4, (-2.0, 2.0), (-2.0, 2.0))
    assert objs != scatter_objects(4, 4, (-2.0, 2.0), (-2.0, 2.0))
    plain = make_world(WorldConfig(kind="outdoor", seed=2, size_texels=1024))
    with_objs = make_world(WorldConfig(kind="outdoor", seed=2, size_texels=1024, objects=objs))
    again = make_world(WorldConfig(kind="outdoor", seed=2, size_texels=1024, objects=objs))
    assert all(np.array_equal(a, b) for a, b in zip(plain.levels, with_objs.levels,
                                                     strict=True))
    assert len(with_objs.object_levels) == 4
    assert all(np.array_equal(a[0], b[0]) for a, b in zip(with_objs.object_levels,
                                                           again.object_levels, strict=True))
    # textured: corners on every object texture
    fast = cv2.FastFeatureDetector_create(threshold=15)
    for lv in with_objs.object_levels:
        assert len(fast.detect(lv[1])) > 200
    # outside the objects' images, the render is the plain ground's, pixel for pixel
    pos, q = np.array([0.3, -0.2, -3.0]), _q([0, 0, 1], 0.3)
    a = CameraRenderer(CAL, plain, seed=5).render(pos, q)
    b = CameraRenderer(CAL, with_objs, seed=5).render(pos, q)
    ren = CameraRenderer(CAL, with_objs, seed=5)
    uu, vv = np.meshgrid(np.arange(752), np.arange(480))
    _, which = ren.surface_point(pos, q, np.column_stack([uu.ravel(), vv.ravel()]).astype(float))
    ground = (which == GROUND).reshape(480, 752)
    ground = cv2.erode(ground.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert ground.mean() < 0.97 and (~ground).mean() > 0.03
    assert np.array_equal(a[ground], b[ground])
    assert np.abs(a[~ground].astype(int) - b[~ground].astype(int)).mean() > 10


def test_objects_are_validated_and_the_camera_may_not_enter_one():
    with pytest.raises(ValueError, match="shape"):
        WorldObject("cone", 0, 0, 1.0, radius_m=0.2)
    with pytest.raises(ValueError, match="box"):
        WorldObject("box", 0, 0, 1.0, length_m=0.5)
    with pytest.raises(ValueError, match="cylinder"):
        WorldObject("cylinder", 0, 0, 1.0)
    with pytest.raises(ValueError, match="height"):
        WorldObject("cylinder", 0, 0, 0.0, radius_m=0.2)
    with pytest.raises(ValueError, match="fit"):
        scatter_objects(0, 50, (0.0, 1.0), (0.0, 1.0))
    ren = CameraRenderer(CAL, _flat_world((BOX,), (200,)), seed=0)
    with pytest.raises(ValueError, match="inside object 0"):
        ren.render(np.array([0.6, 0.7, -0.5]), LEVEL)
