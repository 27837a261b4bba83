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


def _segment_sum(values: np.ndarray, index: np.ndarray, n: int) -> np.ndarray:
    """Sum rows of ``values`` (L, ...) into ``n`` bins by ``index`` (L,) -> (n, ...)."""
    flat = values.reshape(len(values), -1)
    out = np.empty((n, flat.shape[1]))
    for j in range(flat.shape[1]):
        out[:, j] = np.bincount(index, weights=flat[:, j], minlength=n)
    return out.reshape((n,) + values.shape[1:])


def _ata(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Batched ``a[k].T @ b[k]`` for (K, 2, P) and (K, 2, Q) -> (K, P, Q)."""
    return np.matmul(a.transpose(0, 2, 1), b)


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
        hll = _segment_sum(_ata(wj_l, jl), prob.obs_pt, m)
        gl = _segment_sum(_ata(wj_l, e[:, :, None])[:, :, 0], prob.obs_pt, m)
        # pose blocks (free only)
        fo = np.flatnonzero(o_free)
        wj_p = jp[fo] * w[fo, None, None]
        hpp = _segment_sum(_ata(wj_p, jp[fo]), o_slot[fo], nf)
        gp = _segment_sum(_ata(wj_p, e[fo][:, :, None])[:, :, 0], o_slot[fo], nf)
        hpl = _ata(wj_p, jl[fo])  # (F_obs, 6, 3)
        hpl_dense = np.zeros((m, nf, 6, 3))
        hpl_dense[prob.obs_pt[fo], o_slot[fo]] = hpl
        improved = False
        for _attempt in range(6):
            if should_yield is not None and _attempt:
                should_yield()
            hll_d = hll + lam * (np.diagonal(hll, axis1=1, axis2=2)[:, :, None] * np.eye(3)
                                 + 1e-9 * np.eye(3))
            hll_inv = np.linalg.inv(hll_d)
            # reduced camera system S dp = -(gp - sum Hpl Hll^-1 gl)
            s = np.zeros((nf * 6, nf * 6))
            hpp_d = hpp + lam * np.diagonal(hpp, axis1=1, axis2=2)[:, :, None] * np.eye(6)
            for i in range(nf):
                s[i * 6:(i + 1) * 6, i * 6:(i + 1) * 6] += hpp_d[i]
            # dense (point, free slot) layout: each point is seen at most once per keyframe
            y_dense = np.matmul(hpl_dense, hll_inv[:, None])  # (M, F, 6, 3)
            yf = y_dense.transpose(1, 2, 0, 3).reshape(nf * 6, m * 3)
            hf = hpl_dense.transpose(1, 2, 0, 3).reshape(nf * 6, m * 3)
            s -= yf @ hf.T
            rhs = -gp + (yf @ gl.reshape(-1)).reshape(nf, 6)
            try:
                dp = np.linalg.solve(s + 1e-9 * np.eye(nf * 6), rhs.reshape(-1)).reshape(nf, 6) \
                    if nf else np.zeros((0, 6))
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            # back substitution: dl = Hll^-1 (-gl - sum Hpl^T dp)
            t = -gl.copy()
            if nf:
                t -= _segment_sum(np.matmul(hpl.transpose(0, 2, 1), dp[o_slot[fo]][:, :, None])
                                  [:, :, 0], prob.obs_pt[fo], m)
            dl = np.matmul(hll_inv, t[:, :, None])[:, :, 0]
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


def hold_scale_gauge(before: tuple[Pose, ...], after: tuple[Pose, ...], points: np.ndarray,
                     fixed: int) -> tuple[tuple[Pose, ...], np.ndarray]:
    """Take an adjustment held by one fixed keyframe back to the scale it started from.

    With one keyframe fixed (slot ``fixed``) a monocular problem's gauge still has the
    scale free: every similarity about that keyframe's centre ``c0`` fits the bearings
    equally, and the adjustment can drift along it (a map rescaled by a few per cent between
    two keyframes, which the scale filter would have to learn again). This scales the
    adjusted ``after`` poses (``T_cam_map``) and ``points`` (M, 3) about ``c0`` by
    ``s = sum |c_k - c0| before / sum |c_k - c0| after`` (the keyframe centres ``c_k``), so
    that the keyframes stand as far from the fixed one as before; the bearings, and so every
    residual, are unchanged. ``before`` and ``after`` unchanged if there is no spread.
    """
    c0 = after[fixed].centre
    cb = np.array([p.centre for p in before])
    ca = np.array([p.centre for p in after])
    spread_before = float(np.linalg.norm(cb - before[fixed].centre, axis=1).sum())
    spread_after = float(np.linalg.norm(ca - c0, axis=1).sum())
    if not (spread_before > 0.0 and spread_after > 0.0):
        return after, points
    s = spread_before / spread_after
    poses = tuple(Pose(p.rotation, -p.rotation @ (c0 + s * (c - c0)))
                  for p, c in zip(after, ca, strict=True))
    return poses, c0 + s * (np.asarray(points, dtype=np.float64) - c0)
