"""FAST corners on an image pyramid, spread over the image, and ORB descriptors for them.

Pixels are level-0 coordinates (OpenCV convention, see :mod:`vision.camera`). Pyramid
level ``l`` is ``l`` times ``cv2.pyrDown``; its pixel ``p`` sits at level-0 ``p * 2**l``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Corners:
    """Detected corners: ``pixels`` (N, 2) level 0, ``levels`` (N,), ``scores`` (N,)."""

    pixels: np.ndarray
    levels: np.ndarray
    scores: np.ndarray

    def __len__(self) -> int:
        return int(self.pixels.shape[0])


def image_pyramid(image: np.ndarray, n_levels: int) -> list[np.ndarray]:
    """``[image, pyrDown(image), ...]`` with ``n_levels`` entries."""
    levels = [np.ascontiguousarray(image)]
    for _ in range(n_levels - 1):
        levels.append(cv2.pyrDown(levels[-1]))
    return levels


def detect_fast_grid(
    image: np.ndarray,
    max_features: int = 300,
    grid_cols: int = 8,
    grid_rows: int = 6,
    threshold: int = 12,
    n_levels: int = 3,
    min_distance_px: float = 8.0,
    exclude_px: np.ndarray | None = None,
    border_px: int = 12,
    valid_mask: np.ndarray | None = None,
) -> Corners:
    """FAST-9 corners on ``n_levels`` pyramid levels, at most ``max_features``, spread out.

    The image is cut into ``grid_cols x grid_rows`` cells; every cell first gets its share of
    the strongest corners (levels pooled, level-0 scores compared with coarser ones scaled by
    the level), then the strongest remaining fill up to ``max_features``. No two corners are
    closer than ``min_distance_px`` (level 0), nor closer than that to ``exclude_px`` (N, 2).
    ``valid_mask``: optional (H, W) bool array, corners only where True.
    """
    h, w = image.shape[:2]
    fast = cv2.FastFeatureDetector.create(threshold=threshold, nonmaxSuppression=True)
    pts, lv, sc = [], [], []
    for level, img in enumerate(image_pyramid(image, n_levels)):
        kps = fast.detect(img)
        if not kps:
            continue
        arr = np.asarray(cv2.KeyPoint.convert(kps), dtype=np.float64).reshape(-1, 2) * (2**level)
        pts.append(arr)
        lv.append(np.full(len(kps), level))
        sc.append(np.array([k.response for k in kps], dtype=np.float64))
    if not pts:
        return Corners(np.zeros((0, 2)), np.zeros(0, np.int64), np.zeros(0))
    p = np.concatenate(pts)
    levels = np.concatenate(lv)
    scores = np.concatenate(sc)
    keep = (
        (p[:, 0] >= border_px) & (p[:, 0] < w - border_px)
        & (p[:, 1] >= border_px) & (p[:, 1] < h - border_px)
    )
    if valid_mask is not None:
        ip = np.clip(np.rint(p).astype(np.int64), 0, [w - 1, h - 1])
        keep &= valid_mask[ip[:, 1], ip[:, 0]]
    p, levels, scores = p[keep], levels[keep], scores[keep]
    order = np.argsort(-scores, kind="stable")
    p, levels, scores = p[order], levels[order], scores[order]
    # spacing: the strongest corner of every min_distance cell, none in or next to a cell
    # holding an excluded pixel (so kept corners are roughly min_distance apart)
    cell = max(min_distance_px, 1.0)
    gw, gh = int(w // cell) + 2, int(h // cell) + 2
    cx = (p[:, 0] // cell).astype(np.int64)
    cy = (p[:, 1] // cell).astype(np.int64)
    ids = cy * gw + cx
    _, first_in_cell = np.unique(ids, return_index=True)
    keep_idx = np.sort(first_in_cell)
    if exclude_px is not None and len(exclude_px):
        ex = np.asarray(exclude_px, dtype=np.float64).reshape(-1, 2)
        occ = np.zeros((gh + 2, gw + 2), bool)
        ex_x = np.clip((ex[:, 0] // cell).astype(np.int64), -1, gw) + 1
        ex_y = np.clip((ex[:, 1] // cell).astype(np.int64), -1, gh) + 1
        occ[ex_y, ex_x] = True
        occ = cv2.dilate(occ.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        keep_idx = keep_idx[~occ[cy[keep_idx] + 1, cx[keep_idx] + 1]]
    # second pass: drop a corner with a stronger kept one closer than min_distance in a
    # neighbouring cell
    best = np.full((gh + 2, gw + 2), -1, np.int64)
    best[cy[keep_idx] + 1, cx[keep_idx] + 1] = keep_idx
    drop = np.zeros(len(keep_idx), bool)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            if dx == 0 and dy == 0:
                continue
            nb = best[cy[keep_idx] + 1 + dy, cx[keep_idx] + 1 + dx]
            has = nb >= 0
            nbc = np.where(has, nb, 0)
            close = np.sum((p[nbc] - p[keep_idx]) ** 2, axis=1) < cell * cell
            # indices are in descending score order: a smaller index is stronger
            drop |= has & close & (nbc < keep_idx)
    keep_idx = keep_idx[~drop]
    p, levels, scores = p[keep_idx], levels[keep_idx], scores[keep_idx]
    # grid share first
    col = np.minimum((p[:, 0] * grid_cols / w).astype(np.int64), grid_cols - 1)
    row = np.minimum((p[:, 1] * grid_rows / h).astype(np.int64), grid_rows - 1)
    cell_id = row * grid_cols + col
    share = max(1, math.ceil(max_features / (grid_cols * grid_rows)))
    # rank of each corner within its cell (corners are in descending score order)
    by_cell = np.argsort(cell_id, kind="stable")
    sorted_ids = cell_id[by_cell]
    group_start = np.searchsorted(sorted_ids, sorted_ids, side="left")
    rank = np.empty(len(p), np.int64)
    rank[by_cell] = np.arange(len(p)) - group_start
    first = np.flatnonzero(rank < share)
    rest = np.flatnonzero(rank >= share)
    chosen = np.concatenate([first, rest])[:max_features]
    chosen.sort()
    return Corners(p[chosen], levels[chosen], scores[chosen])


_ORB_RADIUS = 15
_yy, _xx = np.mgrid[-_ORB_RADIUS:_ORB_RADIUS + 1, -_ORB_RADIUS:_ORB_RADIUS + 1]
_DISC = _xx**2 + _yy**2 <= _ORB_RADIUS**2
_DX = _xx[_DISC].astype(np.int64)
_DY = _yy[_DISC].astype(np.int64)


def orientation_deg(image: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """Intensity-centroid orientation [deg] of the 31-pixel disc around each pixel (N,)."""
    h, w = image.shape[:2]
    ip = np.rint(np.asarray(pixels, dtype=np.float64).reshape(-1, 2)).astype(np.int64)
    x = np.clip(ip[:, 0:1] + _DX[None], 0, w - 1)
    y = np.clip(ip[:, 1:2] + _DY[None], 0, h - 1)
    vals = image[y, x].astype(np.float64)
    m10 = vals @ _DX.astype(np.float64)
    m01 = vals @ _DY.astype(np.float64)
    return np.degrees(np.arctan2(m01, m10)) % 360.0


def orb_descriptors(image: np.ndarray, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation-invariant ORB descriptors at pixels.

    Returns ``(descriptors (M, 32) uint8, index (M,))``: ``index`` says which input pixels
    got one (those too close to the border get none).
    """
    px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    if len(px) == 0:
        return np.zeros((0, 32), np.uint8), np.zeros(0, np.int64)
    angles = orientation_deg(image, px)
    kps = [cv2.KeyPoint(float(x), float(y), 31.0, float(a), 0.0, 0, i)
           for i, ((x, y), a) in enumerate(zip(px, angles, strict=True))]
    orb = cv2.ORB.create(edgeThreshold=_ORB_RADIUS + 2, patchSize=31)
    kept, desc = orb.compute(image, kps)
    if desc is None or not kept:
        return np.zeros((0, 32), np.uint8), np.zeros(0, np.int64)
    return np.asarray(desc, np.uint8), np.array([k.class_id for k in kept], np.int64)


def _twin_distance(px: np.ndarray, desc: np.ndarray, c_px: np.ndarray, c_desc: np.ndarray,
                   max_hamming: int, min_separation_px: float, k: int) -> np.ndarray:
    """Pixels from each point to the nearest of its ``k`` most similar corners that is a
    look-alike (within ``max_hamming`` bits, farther than ``min_separation_px``); inf if
    none."""
    k = min(k, len(c_desc))
    dist, nidx = cv2.batchDistance(np.asarray(desc, np.uint8), c_desc, cv2.CV_32S,
                                   normType=cv2.NORM_HAMMING, K=k)
    nidx = np.asarray(nidx).reshape(len(px), k)
    sep = np.linalg.norm(c_px[np.clip(nidx, 0, len(c_px) - 1)] - px[:, None, :], axis=2)
    alike = (np.asarray(dist).reshape(len(px), k) <= max_hamming) & (sep > min_separation_px)
    alike &= nidx >= 0
    return np.where(alike, sep, np.inf).min(axis=1)


def ambiguity_radius_px(
    image: np.ndarray,
    pixels: np.ndarray,
    descriptors: np.ndarray,
    max_hamming: int = 48,
    min_separation_px: float = 6.0,
    n_corners: int = 600,
    neighbourhood_px: float = 80.0,
) -> np.ndarray:
    """How far each point's nearest look-alike is, in the same image (self-similarity).

    ``pixels`` (N, 2) with their ORB ``descriptors`` (N, 32) from :func:`orb_descriptors`
    on ``image``. The image's FAST corners (``n_corners`` spread over a 16 x 10 grid, level
    0, as the relocaliser detects them) get ORB descriptors too; a corner farther than
    ``min_separation_px`` from a point whose descriptor is within ``max_hamming`` bits of the
    point's (among its 8 most similar) is a look-alike. A point without one of its own that
    sits among corners most of which have look-alikes (at least 5 corners within
    ``neighbourhood_px``, half of them) counts as self-similar too, with their median
    distance: on a repeated pattern some points miss their twins (at the image border, where
    corners get no descriptor), but not their neighbourhood.

    Returns (N,) pixels to the nearest look-alike, inf when there is none. On natural
    texture the nearest other descriptor is 55-85 bits away; on square paving (every joint
    crossing alike) most are under 40: 90-98 % of the points there come out finite, about
    none on the outdoor texture and a few percent on the indoor one. About 10-20 ms.
    """
    px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    out = np.full(len(px), np.inf)
    if len(px) == 0:
        return out
    corners = detect_fast_grid(image, n_corners, 16, 10, threshold=10, n_levels=1,
                               min_distance_px=5.0)
    c_desc, c_idx = orb_descriptors(image, corners.pixels)
    if len(c_idx) < 2:
        return out
    c_px = corners.pixels[c_idx]
    out = _twin_distance(px, descriptors, c_px, c_desc, max_hamming, min_separation_px, 8)
    lone = np.flatnonzero(np.isposinf(out))
    if len(lone):
        c_twin = _twin_distance(c_px, c_desc, c_px, c_desc, max_hamming, min_separation_px, 8)
        sep = np.linalg.norm(c_px[None, :, :] - px[lone, None, :], axis=2)
        near = (sep <= neighbourhood_px) & (sep > min_separation_px)
        n_near = near.sum(axis=1)
        alike = near & np.isfinite(c_twin)[None, :]
        n_alike = alike.sum(axis=1)
        self_similar = (n_near >= 5) & (2 * n_alike >= n_near)
        for j in np.flatnonzero(self_similar):
            out[lone[j]] = float(np.median(c_twin[alike[j]]))
    return out


def in_plane_angle_rad(r_a_b: np.ndarray) -> float:
    """Rotation about the optical axis (z) contained in a relative rotation ``R_a_b``.

    For the downward camera this is the yaw between two views; a radially symmetric camera
    model maps a pure rotation about z to a rotation of the image about the principal point
    by the same angle.
    """
    r = np.asarray(r_a_b, dtype=np.float64)
    return math.atan2(r[1, 0] - r[0, 1], r[0, 0] + r[1, 1])


def klt_from_patches(
    sources: list[np.ndarray],
    source_index: np.ndarray,
    source_px: np.ndarray,
    angles_rad: np.ndarray,
    scales: np.ndarray,
    target: np.ndarray,
    guess_px: np.ndarray,
    window_px: int = 11,
    levels: int = 2,
    patch_px: int = 48,
    max_shift_px: float = 8.0,
    min_eig: float = 1e-3,
) -> np.ndarray:
    """Pyramidal KLT of points from other images into ``target``, with patches pre-warped.

    Point k is at ``source_px[k]`` in ``sources[source_index[k]]``; its patch is rotated by
    ``angles_rad[k]`` (``in_plane_angle_rad(R_target_source)``: pixel offsets turn by
    ``[[cos, -sin], [sin, cos]]``) and scaled by ``scales[k]`` (source distance over target
    distance) about the point, copied into a mosaic the size of
    ``target``, and tracked from there with one ``calcOpticalFlowPyrLK`` call per mosaic,
    seeded at ``guess_px[k]``. Returns (K, 2) pixels in ``target``, NaN where tracking
    failed or moved more than ``max_shift_px`` from the guess.
    """
    h, w = target.shape[:2]
    p = patch_px
    cols, rows = w // p, h // p
    n = len(source_px)
    out = np.full((n, 2), np.nan, np.float32)
    for start in range(0, n, cols * rows):
        chunk = np.arange(start, min(n, start + cols * rows))
        mosaic = np.zeros_like(target)
        p0 = np.zeros((len(chunk), 2), np.float32)
        for j, k in enumerate(chunk):
            r, c = divmod(j, cols)
            sx, sy = (float(v) for v in source_px[k])
            # patch pixel q = scale * R(angle) (x - s) + centre
            ang = float(angles_rad[k])
            sc = float(scales[k])
            ca, sa = math.cos(ang) * sc, math.sin(ang) * sc
            centre = (c * p + p / 2.0, r * p + p / 2.0)
            m = np.array([[ca, -sa, centre[0] - ca * sx + sa * sy],
                          [sa, ca, centre[1] - sa * sx - ca * sy]])
            m[:, 2] -= (c * p, r * p)
            patch = cv2.warpAffine(sources[int(source_index[k])], m, (p, p),
                                   flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            mosaic[r * p:(r + 1) * p, c * p:(c + 1) * p] = patch
            p0[j] = centre
        p1, st, _ = cv2.calcOpticalFlowPyrLK(
            mosaic, target, p0.reshape(-1, 1, 2),
            np.asarray(guess_px[chunk], np.float32).reshape(-1, 1, 2).copy(),
            winSize=(window_px, window_px), maxLevel=levels - 1,
            criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 0.03),
            flags=cv2.OPTFLOW_USE_INITIAL_FLOW, minEigThreshold=min_eig)
        p1 = p1.reshape(-1, 2)
        ok = (st.ravel() == 1) & (np.linalg.norm(p1 - guess_px[chunk], axis=1) < max_shift_px)
        ok &= (p1[:, 0] >= 0) & (p1[:, 0] <= w - 1) & (p1[:, 1] >= 0) & (p1[:, 1] <= h - 1)
        out[chunk[ok]] = p1[ok]
    return out
