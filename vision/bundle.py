"""Local bundle adjustment: Levenberg-Marquardt with the Schur complement on the points.

Unknowns: the poses ``T_cam_map`` of the free keyframes (left perturbations, 6 each) and
the map points (3 each); the fixed keyframes hold the gauge. Residuals are the bearing
tangent-plane errors of :mod:`vision.pose` (about pixels), with Huber weights. Each
iteration builds the normal equations per observation (vectorised), eliminates the points
(3 x 3 blocks), solves the small reduced camera system and back-substitutes; the cost is
linear in the number of observations. ``should_yield`` lets the mapper pause between
iterations so that tracking keeps the processor.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from vision.geometry import Pose
from vision.pose import residuals_and_jacobians


@dataclass(frozen=True)
class BundleProblem:
    """Observations for :func:`bundle_adjust`.

    ``poses``: one ``T_cam_map`` per keyframe slot; ``free`` (K,) bool, which slots move.
    ``points`` (M, 3). ``obs_kf`` (L,), ``obs_pt`` (L,): keyframe slot and point index of each
    observation; ``obs_bases`` (L, 2, 3) tangent bases and ``obs_bearings`` (L, 3) of the
    measured bearings. ``focal_px``: pixels per radian.
    """

    poses: tuple[Pose, ...]
    free: np.ndarray
    points: np.ndarray
    obs_kf: np.ndarray
    obs_pt: np.ndarray
    obs_bases: np.ndarray
    obs_bearings: np.ndarray
    focal_px: float


@dataclass(frozen=True)
class BundleResult:
    """Adjusted ``poses`` and ``points``, per-observation ``errors_px`` and the costs."""

    poses: tuple[Pose, ...]
    points: np.ndarray
    errors_px: np.ndarray
    initial_cost: float
    final_cost: float
    iterations: int


def _huber(err: np.ndarray, k: float) -> tuple[np.ndarray, np.ndarray]:
    w = np.where(err <= k, 1.0, k / np.maximum(err, 1e-12))
    rho = np.where(err <= k, err * err, 2.0 * k * err - k * k)
    return w, rho


def _evaluate(prob: BundleProblem, poses: tuple[Pose, ...], points: np.ndarray,
              jac: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rots = np.stack([p.rotation for p in poses])[prob.obs_kf]
    trans = np.stack([p.translation for p in poses])[prob.obs_kf]
    return residuals_and_jacobians(rots, trans, points[prob.obs_pt], prob.obs_bases,
                                   prob.focal_px, with_jacobians=jac,
                                   bearings=prob.obs_bearings)


def bundle_adjust(
    prob: BundleProblem,
    max_iterations: int = 8,
    huber_px: float = 2.0,
    should_yield: Callable[[], None] | None = None,
) -> BundleResult:
    """Minimise the Huber cost over free poses and all points (see the module docstring)."""
    poses = tuple(prob.poses)
    points = np.array(prob.points, dtype=np.float64)
    n_kf = len(poses)
    free_slots = np.flatnonzero(prob.free)
    slot_of = np.full(n_kf, -1, np.int64)
    slot_of[free_slots] = np.arange(len(free_slots))
    nf, m = len(free_slots), points.shape[0]
    o_slot = slot_of[prob.obs_kf]
    o_free = o_slot >= 0
    lam = 1e-3
    e, jp, jl, front = _evaluate(prob, poses, points, True)
    err = np.linalg.norm(e, axis=1)
    _, rho = _huber(err, huber_px)
    cost = float(np.sum(rho[front]))
    initial = cost
    it = 0
    while it < max_iterations:
        it += 1
        if should_yield is not None:
            should_yield()
        w, _ = _huber(err, huber_px)
        w = np.where(front, w, 0.0)
        wj_l = jl * w[:, None, None]
        # point blocks
        hll = np.zeros((m, 3, 3))
        np.add.at(hll, prob.obs_pt, np.einsum("kia,kib->kab", wj_l, jl))
        gl = np.zeros((m, 3))
        np.add.at(gl, prob.obs_pt, np.einsum("kia,ki->ka", wj_l, e))
        # pose blocks (free only)
        fo = np.flatnonzero(o_free)
        wj_p = jp[fo] * w[fo, None, None]
        hpp = np.zeros((nf, 6, 6))
        np.add.at(hpp, o_slot[fo], np.einsum("kia,kib->kab", wj_p, jp[fo]))
        gp = np.zeros((nf, 6))
        np.add.at(gp, o_slot[fo], np.einsum("kia,ki->ka", wj_p, e[fo]))
        hpl = np.einsum("kia,kib->kab", wj_p, jl[fo])  # (F_obs, 6, 3)
        hpl_dense = np.zeros((m, nf, 6, 3))
        hpl_dense[prob.obs_pt[fo], o_slot[fo]] = hpl
        improved = False
        for _attempt in range(6):
            hll_d = hll + lam * (np.einsum("kii->ki", hll)[:, :, None] * np.eye(3) + 1e-9
                                 * np.eye(3))
            hll_inv = np.linalg.inv(hll_d)
            # reduced camera system S dp = -(gp - sum Hpl Hll^-1 gl)
            s = np.zeros((nf * 6, nf * 6))
            hpp_d = hpp + lam * np.einsum("kii->ki", hpp)[:, :, None] * np.eye(6)
            for i in range(nf):
                s[i * 6:(i + 1) * 6, i * 6:(i + 1) * 6] += hpp_d[i]
            # dense (point, free slot) layout: each point is seen at most once per keyframe
            y_dense = np.einsum("mfab,mbc->mfac", hpl_dense, hll_inv)  # (M, F, 6, 3)
            s -= np.einsum("mfab,mgcb->fagc", y_dense, hpl_dense).reshape(nf * 6, nf * 6)
            rhs = -gp + np.einsum("mfab,mb->fa", y_dense, gl)
            try:
                dp = np.linalg.solve(s + 1e-9 * np.eye(nf * 6), rhs.reshape(-1)).reshape(nf, 6) \
                    if nf else np.zeros((0, 6))
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            # back substitution: dl = Hll^-1 (-gl - sum Hpl^T dp)
            t = -gl.copy()
            if nf:
                np.add.at(t, prob.obs_pt[fo], -np.einsum("kab,ka->kb", hpl, dp[o_slot[fo]]))
            dl = np.einsum("kab,kb->ka", hll_inv, t)
            new_poses = list(poses)
            for i, slot in enumerate(free_slots):
                new_poses[slot] = poses[slot].retract(dp[i])
            new_points = points + dl
            e2, _, _, front2 = _evaluate(prob, tuple(new_poses), new_points, False)
            err2 = np.linalg.norm(e2, axis=1)
            _, rho2 = _huber(err2, huber_px)
            cost2 = float(np.sum(rho2[front2]))
            if cost2 < cost:
                poses, points, cost = tuple(new_poses), new_points, cost2
                lam = max(lam / 3.0, 1e-7)
                improved = True
                break
            lam *= 8.0
        if not improved:
            break
        e, jp, jl, front = _evaluate(prob, poses, points, True)
        err = np.linalg.norm(e, axis=1)
        if (initial - cost) < 1e-6 * initial:
            break
    e, _, _, front = _evaluate(prob, poses, points, False)
    err = np.where(front, np.linalg.norm(e, axis=1), np.inf)
    return BundleResult(poses, points, err, initial, cost, it)
