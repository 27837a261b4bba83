"""FAST on a pyramid with grid spreading, and rotation-invariant ORB descriptors."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from sim.camera import CameraRenderer
from sim.world import WorldConfig, make_world
from vision.camera import CameraModel, default_calibration_path
from vision.features import detect_fast_grid, orb_descriptors, orientation_deg

CAL = CameraModel.load(default_calibration_path())


@pytest.fixture(scope="module")
def frame():
    world = make_world(WorldConfig(kind="outdoor", seed=1, size_texels=1024))
    return CameraRenderer(CAL, world, seed=0).render(np.array([0.0, 0.0, -1.4]),
                                                     np.array([1.0, 0, 0, 0]))


def test_at_most_300_corners_spread_over_the_image(frame):
    c = detect_fast_grid(frame, max_features=300)
    assert len(c) == 300
    assert set(np.unique(c.levels)) == {0, 1, 2}
    d, _ = cKDTree(c.pixels).query(c.pixels, k=2)
    assert d[:, 1].min() >= 8.0 - 1e-9
    hist, _, _ = np.histogram2d(c.pixels[:, 0], c.pixels[:, 1], bins=(4, 3),
                                range=((0, 752), (0, 480)))
    assert hist.min() >= 10  # every region of the image has its share
    assert (c.pixels[:, 0] >= 12).all() and (c.pixels[:, 1] < 480 - 12).all()


def test_exclusion_and_mask(frame):
    first = detect_fast_grid(frame, max_features=200)
    second = detect_fast_grid(frame, max_features=200, exclude_px=first.pixels)
    d, _ = cKDTree(first.pixels).query(second.pixels)
    assert d.min() >= 8.0
    mask = np.zeros(frame.shape, bool)
    mask[:, :376] = True
    left = detect_fast_grid(frame, max_features=100, valid_mask=mask)
    assert (left.pixels[:, 0] < 376).all()
    assert len(detect_fast_grid(np.full((480, 752), 128, np.uint8))) == 0


def test_orb_descriptors_are_rotation_invariant(frame):
    c = detect_fast_grid(frame, max_features=150, border_px=60)
    centre = (375.5, 239.5)
    rot = cv2.getRotationMatrix2D(centre, 40.0, 1.0)
    turned = cv2.warpAffine(frame, rot, (752, 480), flags=cv2.INTER_LINEAR)
    moved = c.pixels @ rot[:, :2].T + rot[:, 2]
    inside = (np.abs(moved - centre) < [300, 180]).all(axis=1)
    d1, i1 = orb_descriptors(frame, c.pixels[inside])
    d2, i2 = orb_descriptors(turned, moved[inside])
    common = np.intersect1d(i1, i2)
    a = d1[np.searchsorted(i1, common)]
    b = d2[np.searchsorted(i2, common)]
    ham = np.unpackbits(a ^ b, axis=1).sum(axis=1)
    rand = np.unpackbits(a ^ np.roll(b, 1, axis=0), axis=1).sum(axis=1)
    assert np.median(ham) < 40 < np.median(rand)
    ang = orientation_deg(turned, moved[inside]) - orientation_deg(frame, c.pixels[inside])
    # image rotation by +40 degrees (counter-clockwise on screen) turns the centroid by -40
    assert np.median((ang + 40.0 + 180.0) % 360.0 - 180.0) == pytest.approx(0.0, abs=3.0)


def test_patch_klt_undoes_yaw_between_views():
    import math

    from sim.camera import quat_to_rot
    from vision.camera import R_BODY_CAM
    from vision.features import in_plane_angle_rad, klt_from_patches

    world = make_world(WorldConfig(kind="outdoor", seed=1, size_texels=1024))
    ren = CameraRenderer(CAL, world, seed=0, noise_std=1.0)

    def q(yaw):
        return np.array([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])

    pos = np.array([0.0, 0.0, -1.5])
    a = ren.render(pos, q(0.0))
    src = detect_fast_grid(a, 100, border_px=40).pixels
    for yaw in (1.2, -2.0):
        b = ren.render(pos, q(yaw))
        r_ba = (quat_to_rot(q(yaw)) @ R_BODY_CAM).T @ (quat_to_rot(q(0.0)) @ R_BODY_CAM)
        truth = CAL.project(CAL.unproject(src) @ r_ba.T)
        ok = CAL.in_image(truth, 20.0)
        n = int(ok.sum())
        guess = truth[ok] + np.random.default_rng(0).normal(0, 2.0, (n, 2))
        ang = in_plane_angle_rad(r_ba)
        assert ang == pytest.approx(-yaw)
        got = klt_from_patches([a], np.zeros(n, int), src[ok], np.full(n, ang), np.ones(n), b,
                               guess)
        good = np.isfinite(got).all(axis=1)
        assert good.mean() > 0.9
        assert np.median(np.linalg.norm(got[good] - truth[ok][good], axis=1)) < 0.1
        # without turning the patches most of them fail or land wrong
        plain = klt_from_patches([a], np.zeros(n, int), src[ok], np.zeros(n), np.ones(n), b,
                                 guess)
        fine = np.isfinite(plain).all(axis=1)
        fine[fine] &= np.linalg.norm(plain[fine] - truth[ok][fine], axis=1) < 0.5
        assert fine.mean() < 0.5


@pytest.mark.parametrize(("kind", "height_m", "lo", "hi"), [
    ("outdoor", 1.5, 0.0, 0.12),
    ("outdoor", 3.0, 0.0, 0.12),
    ("indoor", 1.5, 0.0, 0.12),
    ("paving", 1.5, 0.9, 1.0),
    ("paving", 3.0, 0.85, 1.0),
])
def test_ambiguity_radius_finds_look_alikes_on_paving_only(kind, height_m, lo, hi):
    from sim.world import PoorRegion
    from vision.features import ambiguity_radius_px

    regions = (PoorRegion("paving", -20.0, 20.0, -20.0, 20.0),) if kind == "paving" else ()
    world = make_world(WorldConfig(kind="indoor" if kind == "indoor" else "outdoor", seed=1,
                                   texel_m=0.008, size_texels=1024, poor_regions=regions))
    img = CameraRenderer(CAL, world, seed=0).render(np.array([0.0, 0.0, -height_m]),
                                                    np.array([1.0, 0, 0, 0]))
    c = detect_fast_grid(img, 150, threshold=12, min_distance_px=10.0)
    desc, idx = orb_descriptors(img, c.pixels)
    r = ambiguity_radius_px(img, c.pixels[idx], desc)
    finite = np.isfinite(r)
    assert lo <= finite.mean() <= hi, finite.mean()
    if kind == "paving":
        # the look-alikes are other joint crossings: a fraction of a tile to a few tiles away
        tile_px = 0.3 / height_m * CAL.focal_px()
        assert 0.2 * tile_px < np.median(r[finite]) < 3.0 * tile_px
        assert (r[finite] > 6.0).all()
