"""Robust camera pose refinement (M-estimator Gauss-Newton) on bearing residuals.

Measurements are unit bearings ``b`` (camera frame, from :meth:`CameraModel.unproject`),
so the same code serves any camera model and wide angles. The residual of a map point
``X`` seen along ``b`` by the camera ``T_cam_map = (R, t)`` is the tangent-plane error

    e = f * B @ normalize(R X + t)        (2,), approximately pixels

where ``B`` (2, 3) spans the plane orthogonal to ``b`` and ``f`` is the focal length in
pixels per radian at the image centre. Pose updates are left perturbations
``T <- exp(xi) T`` with ``xi = (rho, phi)`` (translation, rotation), see
:meth:`vision.geometry.Pose.retract`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vision.geometry import Pose


def tangent_bases(bearings: np.ndarray) -> np.ndarray:
    """Orthonormal bases (N, 2, 3) of the planes orthogonal to unit bearings (N, 3)."""
    b = np.asarray(bearings, dtype=np.float64).reshape(-1, 3)
    helper = np.where(np.abs(b[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    e1 = np.cross(b, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(b, e1)
    return np.stack([e1, e2], axis=1)


def residuals_and_jacobians(
    rot: np.ndarray,
    trans: np.ndarray,
    points: np.ndarray,
    bases: np.ndarray,
    focal_px: float,
    with_jacobians: bool = True,
    bearings: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Residuals and Jacobians for K observations.

    ``rot`` (K, 3, 3) or (3, 3), ``trans`` (K, 3) or (3,): ``T_cam_map`` of each observation;
    ``points`` (K, 3) map points; ``bases`` (K, 2, 3) from :func:`tangent_bases`.
    Returns ``e`` (K, 2), ``J_pose`` (K, 2, 6) for the left perturbation, ``J_point``
    (K, 2, 3), and ``in_front`` (K,) (point within 60 degrees of its bearing).
    ``bearings`` (K, 3): the measured unit bearings (recomputed from ``bases`` if omitted).
    """
    if rot.ndim == 2:
        pc = points @ rot.T + trans
    else:
        pc = np.matmul(rot, points[:, :, None])[:, :, 0] + trans
    dist = np.maximum(np.sqrt((pc * pc).sum(axis=1)), 1e-12)
    ph = pc / dist[:, None]
    bph = np.matmul(bases, ph[:, :, None])[:, :, 0]  # (K, 2)
    e = focal_px * bph
    # bearing = e1 x e2; cos(angle to bearing) from the tangent components
    b = np.cross(bases[:, 0], bases[:, 1]) if bearings is None else bearings
    in_front = (1.0 - (bph * bph).sum(axis=1) > 0.25) & ((b * ph).sum(axis=1) > 0.0)
    if not with_jacobians:
        z = np.zeros((0,))
        return e, z, z, in_front
    # a = f B (I - ph ph^T) / |pc|  (K, 2, 3)
    a = (focal_px * bases - e[:, :, None] * ph[:, None, :]) / dist[:, None, None]
    j_pose = np.empty(a.shape[:2] + (6,))
    j_pose[:, :, :3] = a
    # a_i^T (-[pc]x) = pc x a_i
    px, py, pz = pc[:, None, 0], pc[:, None, 1], pc[:, None, 2]
    ax, ay, az = a[:, :, 0], a[:, :, 1], a[:, :, 2]
    j_pose[:, :, 3] = py * az - pz * ay
    j_pose[:, :, 4] = pz * ax - px * az
    j_pose[:, :, 5] = px * ay - py * ax
    j_point = a @ rot if rot.ndim == 2 else np.matmul(a, rot)
    return e, j_pose, j_point, in_front


def gauss_newton_system(j: np.ndarray, e: np.ndarray, w: np.ndarray) -> tuple[np.ndarray,
                                                                                np.ndarray]:
    """``H = sum w J^T J`` and ``g = sum w J^T e`` for J (K, 2, P), e (K, 2), w (K,)."""
    p = j.shape[2]
    jf = j.reshape(-1, p)
    wf = np.repeat(w, 2)
    jw = jf * wf[:, None]
    return jw.T @ jf, jw.T @ e.reshape(-1)


@dataclass(frozen=True)
class PoseRefinement:
    """Result of :func:`refine_pose`.

    ``pose``: refined ``T_cam_map``. ``inliers`` (N,) bool. ``errors_px`` (N,) residual norms
    [px]. ``covariance`` (6, 6): covariance of the left perturbation ``xi = (rho, phi)`` of
    ``T_cam_map`` (map units and radians). ``sigma_px``: robust residual scale. ``converged``:
    whether the last step was small.
    """

    pose: Pose
    inliers: np.ndarray
    errors_px: np.ndarray
    covariance: np.ndarray
    sigma_px: float
    converged: bool
    iterations: int


def _weights(err: np.ndarray, kind: str, k: float) -> np.ndarray:
    if kind == "huber":
        return np.where(err <= k, 1.0, k / np.maximum(err, 1e-12))
    # Tukey biweight
    u = err / k
    return np.where(u < 1.0, (1.0 - u * u) ** 2, 0.0)


def refine_pose(
    points_map: np.ndarray,
    bearings: np.ndarray,
    initial: Pose,
    focal_px: float,
    huber_px: float = 3.0,
    tukey_min_px: float = 2.0,
    inlier_px: float = 3.0,
    iterations: tuple[int, int] = (4, 4),
    sigma_floor_px: float = 0.5,
    bases: np.ndarray | None = None,
    coarse_points: int = 60,
) -> PoseRefinement:
    """Refine ``T_cam_map`` from 3D-2D correspondences with outliers, coarse to fine.

    Stage 1 (coarse): Huber weights with threshold ``huber_px`` starting at ``initial``
    (the motion model's prediction), on ``coarse_points`` of the points taken evenly through
    the list. Stage 2 (fine): all points, Tukey biweight with scale
    ``max(tukey_min_px, 4.685 sigma)``, sigma from the median residual.
    ``points_map`` (N, 3), ``bearings`` (N, 3).
    Inliers are the points with a final error below ``max(inlier_px, 2.5 sigma)``.
    """
    x = np.asarray(points_map, dtype=np.float64).reshape(-1, 3)
    n = x.shape[0]
    bear = np.asarray(bearings, dtype=np.float64).reshape(-1, 3)
    bb = tangent_bases(bear) if bases is None else bases
    scale = float(np.median(np.linalg.norm(x - initial.centre, axis=1))) if len(x) else 1.0
    pose = initial
    it_total = 0
    converged = False
    err = np.full(n, np.inf)
    if n < 3:
        return PoseRefinement(pose, np.zeros(n, bool), err, np.eye(6) * 1e6, np.inf, False, 0)
    # coarse stage on an even subset of the points (PTAM's coarse-to-fine), fine on all
    coarse = np.arange(n) if n <= 2 * coarse_points else np.linspace(
        0, n - 1, coarse_points).astype(np.int64)
    for stage, n_it in enumerate(iterations):
        sub = coarse if stage == 0 else slice(None)
        xs, bs, bes = x[sub], bb[sub], bear[sub]
        for _ in range(n_it):
            e, jp, _, front = residuals_and_jacobians(pose.rotation, pose.translation, xs, bs,
                                                      focal_px, bearings=bes)
            err = np.linalg.norm(e, axis=1)
            if stage == 0:
                w = _weights(err, "huber", huber_px)
            else:
                # residual norms of 2D Gaussian errors: median = 1.1774 sigma
                med = float(np.median(err[front])) if front.any() else 1.0
                k = max(tukey_min_px, 4.685 * med / 1.1774)
                w = _weights(err, "tukey", k)
            w = np.where(front, w, 0.0)
            if np.count_nonzero(w) < 6:
                break
            h, g = gauss_newton_system(jp, e, w)
            try:
                dx = -np.linalg.solve(h + 1e-9 * np.eye(6), g)
            except np.linalg.LinAlgError:
                break
            pose = pose.retract(dx)
            it_total += 1
            if np.linalg.norm(dx[:3]) < 5e-5 * scale and np.linalg.norm(dx[3:]) < 5e-5:
                converged = stage == len(iterations) - 1
                break
    e, jp, _, front = residuals_and_jacobians(pose.rotation, pose.translation, x, bb, focal_px,
                                              bearings=bear)
    err = np.linalg.norm(e, axis=1)
    good = front & np.isfinite(err)
    med = float(np.median(err[good])) if good.any() else np.inf
    if np.isfinite(med):
        # once more without the gross outliers
        core = good & (err < 3.0 * max(med / 1.1774, sigma_floor_px))
        med = float(np.median(err[core])) if core.any() else med
    sigma = max(sigma_floor_px, med / 1.1774) if np.isfinite(med) else np.inf
    inliers = good & (err < max(inlier_px, 2.5 * sigma))
    if np.count_nonzero(inliers) >= 4:
        h, _ = gauss_newton_system(jp[inliers], e[inliers], np.ones(int(inliers.sum())))
        try:
            cov = sigma**2 * np.linalg.inv(h)
        except np.linalg.LinAlgError:
            cov = np.eye(6) * 1e6
    else:
        cov = np.eye(6) * 1e6
    return PoseRefinement(pose, inliers, err, cov, sigma, converged, it_total)


def covariance_in_map(t_cam_map: Pose, cov_xi: np.ndarray) -> np.ndarray:
    """Covariance (6, 6) of the camera pose in the map, order (position, rotation).

    From the covariance of the left perturbation of ``T_cam_map``: a perturbation
    ``xi = (rho, phi)`` moves the camera centre by ``-R^T rho`` and rotates the camera (in
    map axes) by ``-R^T phi``, so ``C_map = G C G^T`` with ``G = -diag(R^T, R^T)``.
    """
    g = np.zeros((6, 6))
    g[:3, :3] = -t_cam_map.rotation.T
    g[3:, 3:] = -t_cam_map.rotation.T
    return g @ cov_xi @ g.T
