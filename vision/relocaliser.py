"""Relocalisation against the stored map: ORB descriptors of the map points, PnP RANSAC.

Every map point carries the rotation-invariant ORB descriptor of its source keyframe patch
(:func:`vision.features.orb_descriptors`); only distinctive points (no look-alike in their
keyframe, :attr:`vision.map.MapSnapshot.distinctive`) are used, so self-similar ground
such as paving cannot produce a pose shifted by a tile. When tracking is lost, ORB features
of the frame are matched to them (Hamming distance, Lowe ratio test), a pose is found with
``cv2.solvePnPRansac`` on undistorted normalised coordinates and refined with the robust
pose refinement; it is accepted only with enough inliers. Downward flight makes in-plane
rotation the common change between a lost frame and the keyframes, hence the rotation
invariance (PTAM's small-blurry-image relocaliser is not).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vision.camera import CameraModel
from vision.features import detect_fast_grid, orb_descriptors
from vision.geometry import Pose
from vision.map import MapSnapshot
from vision.pose import refine_pose


@dataclass(frozen=True)
class Relocalisation:
    """A recovered ``pose`` (``T_cam_map``) with the matched ``point_ids`` and ``pixels``;
    ``covariance`` (6, 6) of the pose's left perturbation (see :mod:`vision.pose`)."""

    pose: Pose
    point_ids: np.ndarray
    pixels: np.ndarray
    n_matches: int
    n_inliers: int
    covariance: np.ndarray


class Relocaliser:
    """ORB + PnP relocaliser (see the module docstring)."""

    def __init__(self, camera: CameraModel, n_features: int = 800, ratio: float = 0.8,
                 min_inliers: int = 25, seed: int = 0) -> None:
        self.camera = camera
        self.focal_px = camera.focal_px()
        self.ratio = ratio
        self.min_inliers = min_inliers
        self.seed = seed
        self.n_features = n_features
        self._matcher = cv2.BFMatcher(cv2.NORM_HAMMING)

    def relocalise(self, image: np.ndarray, snap: MapSnapshot) -> Relocalisation | None:
        """Pose of ``image`` in the map of ``snap``, or None."""
        # points on self-similar texture (a look-alike in their keyframe) would match the
        # wrong twin: only distinctive points take part
        have = np.flatnonzero(snap.distinctive)
        if len(have) < self.min_inliers:
            return None
        # the same corners and descriptors as the map points': FAST on the grid, ORB at the
        # intensity-centroid orientation, on level 0 and on the half-size level
        px_all, desc_all = [], []
        for level in (0, 1):
            img = image if level == 0 else cv2.pyrDown(image)
            corners = detect_fast_grid(img, self.n_features // (1 + 2 * level), 16, 10,
                                       threshold=10, n_levels=1, min_distance_px=5.0)
            desc, idx = orb_descriptors(img, corners.pixels)
            px_all.append(corners.pixels[idx] * (2**level))
            desc_all.append(desc)
        desc = np.concatenate(desc_all)
        kp_px = np.concatenate(px_all)
        if len(desc) < self.min_inliers:
            return None
        matches = self._matcher.knnMatch(desc, snap.descriptors[have], k=2)
        q_idx, t_idx = [], []
        for pair in matches:
            if len(pair) == 2 and pair[0].distance < self.ratio * pair[1].distance \
                    and pair[0].distance < 64:
                q_idx.append(pair[0].queryIdx)
                t_idx.append(pair[0].trainIdx)
        if len(q_idx) < self.min_inliers:
            return None
        px = kp_px[q_idx]
        pts = snap.positions[have[t_idx]]
        ids = snap.point_ids[have[t_idx]]
        rays = self.camera.unproject(px)
        front = rays[:, 2] > 0.26
        if front.sum() < self.min_inliers:
            return None
        px, pts, ids, rays = px[front], pts[front], ids[front], rays[front]
        norm = (rays[:, :2] / rays[:, 2:3]).astype(np.float64)
        cv2.setRNGSeed(self.seed)
        ok, rvec, tvec, inl = cv2.solvePnPRansac(
            pts.astype(np.float64), norm, np.eye(3), None, iterationsCount=200,
            reprojectionError=4.0 / self.focal_px, confidence=0.999, flags=cv2.SOLVEPNP_AP3P)
        if not ok or inl is None or len(inl) < self.min_inliers:
            return None
        pose = Pose(cv2.Rodrigues(rvec)[0], tvec.reshape(3))
        ref = refine_pose(pts, rays, pose, self.focal_px)
        n_in = int(ref.inliers.sum())
        if n_in < self.min_inliers:
            return None
        keep = ref.inliers
        return Relocalisation(ref.pose, ids[keep], px[keep], len(q_idx), n_in, ref.covariance)
