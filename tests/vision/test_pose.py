"""Robust pose refinement with outliers, its covariance, and the map-frame conversion."""

from __future__ import annotations

import numpy as np

from vision.geometry import Pose, matrix_to_rotvec
from vision.pose import covariance_in_map, refine_pose, residuals_and_jacobians, tangent_bases

F = 300.0


def _scene(rng, n=300, outlier_fraction=0.3, noise_px=1.0):
    x = rng.uniform([-3, -3, 1.5], [3, 3, 4], (n, 3))
    truth = Pose.from_rotvec([0.1, -0.2, 0.05], [0.3, -0.1, 0.2])
    pc = truth.apply(x)
    b = pc / np.linalg.norm(pc, axis=1, keepdims=True)
    b += rng.normal(0, noise_px / F, b.shape)
    out = rng.random(n) < outlier_fraction
    b[out] = rng.normal(size=(out.sum(), 3)) * 0.3 + [0, 0, 1]
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    return x, b, truth, out


def test_refinement_rejects_outliers_and_converges():
    rng = np.random.default_rng(0)
    x, b, truth, out = _scene(rng)
    init = truth.retract(np.array([0.08, -0.06, 0.05, 0.03, -0.03, 0.05]))
    r = refine_pose(x, b, init, F)
    assert np.linalg.norm(r.pose.centre - truth.centre) < 0.02
    assert np.linalg.norm(matrix_to_rotvec(r.pose.rotation @ truth.rotation.T)) < 0.003
    assert r.inliers[out].sum() <= 2
    assert r.inliers[~out].mean() > 0.95
    assert 0.8 < r.sigma_px < 1.3


def test_plain_least_squares_would_be_wrong():
    # the same data with Huber-only (no Tukey stage) and a huge threshold is biased
    rng = np.random.default_rng(1)
    x, b, truth, _ = _scene(rng, outlier_fraction=0.3)
    init = truth.retract(np.array([0.05, 0.0, 0.0, 0.0, 0.02, 0.0]))
    ls = refine_pose(x, b, init, F, huber_px=1e9, iterations=(8, 0))
    robust = refine_pose(x, b, init, F)
    e_ls = np.linalg.norm(ls.pose.centre - truth.centre)
    e_rb = np.linalg.norm(robust.pose.centre - truth.centre)
    assert e_rb < 0.2 * e_ls


def test_covariance_matches_the_spread_of_estimates():
    rng = np.random.default_rng(2)
    x = rng.uniform([-3, -3, 1.5], [3, 3, 4], (150, 3))
    truth = Pose.from_rotvec([0.0, 0.1, 0.0], [0.1, 0.0, 0.0])
    pc = truth.apply(x)
    b0 = pc / np.linalg.norm(pc, axis=1, keepdims=True)
    centres, covs = [], []
    for _ in range(60):
        b = b0 + rng.normal(0, 1.0 / F, b0.shape)
        b /= np.linalg.norm(b, axis=1, keepdims=True)
        r = refine_pose(x, b, truth, F, sigma_floor_px=0.0)
        centres.append(r.pose.centre)
        covs.append(covariance_in_map(r.pose, r.covariance)[:3, :3])
    emp = np.cov(np.array(centres).T)
    pred = np.mean(covs, axis=0)
    ratio = np.trace(emp) / np.trace(pred)
    assert 0.6 < ratio < 1.6


def test_jacobians_match_finite_differences():
    rng = np.random.default_rng(3)
    x = rng.uniform([-1, -1, 2], [1, 1, 3], (5, 3))
    pose = Pose.from_rotvec([0.1, 0.2, -0.1], [0.1, -0.2, 0.3])
    b = pose.apply(x) + rng.normal(0, 0.01, (5, 3))
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    bases = tangent_bases(b)
    e, jp, jl, _ = residuals_and_jacobians(pose.rotation, pose.translation, x, bases, F)
    h = 1e-6
    for k in range(6):
        d = np.zeros(6)
        d[k] = h
        p2 = pose.retract(d)
        e2, *_ = residuals_and_jacobians(p2.rotation, p2.translation, x, bases, F, False)
        np.testing.assert_allclose((e2 - e) / h, jp[:, :, k], rtol=1e-4, atol=1e-3)
    for k in range(3):
        x2 = x.copy()
        x2[:, k] += h
        e2, *_ = residuals_and_jacobians(pose.rotation, pose.translation, x2, bases, F, False)
        np.testing.assert_allclose((e2 - e) / h, jl[:, :, k], rtol=1e-4, atol=1e-3)


def test_too_few_points_gives_no_pose_confidence():
    r = refine_pose(np.zeros((2, 3)), np.array([[0, 0, 1.0], [0, 0, 1.0]]), Pose.identity(), F)
    assert not r.inliers.any() and r.covariance[0, 0] >= 1e5
