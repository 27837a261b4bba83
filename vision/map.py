"""The bounded map: keyframes, map points, the keyframe cap rule and read-only snapshots.

Only the mapper mutates a :class:`Map`. After each change it publishes a
:class:`MapSnapshot` (immutable arrays, swapped in by one reference assignment), which the
tracker reads without locks, so tracking never waits for mapping.

Keyframe cap (paper IV-B): when a keyframe is added to a full map, the keyframe whose camera
centre is farthest (Euclidean) from the new one is deleted together with every point it
created ("all features corresponding to that keyframe"), see :func:`keyframe_to_drop`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from vision.geometry import Pose


@dataclass
class Keyframe:
    """A stored view. ``pose``: ``T_cam_map``; ``image``: the (H, W) uint8 frame.

    ``obs``: point id -> measured pixel (2,). ``time_usec``: exposure time of the frame.
    ``small``: blurred 1/16-area thumbnail (zero mean) for relocalisation ranking.
    """

    id: int
    pose: Pose
    image: np.ndarray
    time_usec: int
    obs: dict[int, np.ndarray] = field(default_factory=dict)
    small: np.ndarray | None = None


@dataclass
class MapPoint:
    """A 3D point in map coordinates, created by keyframe ``source_kf`` at ``source_px``.

    ``ambiguity_px``: distance [source keyframe pixels] to the nearest other corner of the
    source keyframe that looks the same (:func:`vision.features.ambiguity_radius_px`): inf
    for a distinctive point, finite on self-similar texture (paving), NaN when unknown.
    """

    id: int
    position: np.ndarray
    source_kf: int
    source_px: np.ndarray
    descriptor: np.ndarray | None
    kfs: set[int] = field(default_factory=set)
    ambiguity_px: float = math.inf


@dataclass(frozen=True)
class KeyframeView:
    """What the tracker may read of a keyframe."""

    id: int
    pose: Pose
    image: np.ndarray
    time_usec: int
    small: np.ndarray | None


@dataclass(frozen=True)
class MapSnapshot:
    """An immutable view of the map.

    ``point_ids`` (M,), ``positions`` (M, 3) map frame, ``source_kf`` (M,), ``source_px``
    (M, 2), ``descriptors`` (M, 32) uint8 and ``has_descriptor`` (M,). ``keyframes`` by id.
    ``version`` grows with every change; ``epoch`` grows with every reset.
    ``ambiguity_px`` (M,): :attr:`MapPoint.ambiguity_px` of every point.
    """

    version: int
    epoch: int
    point_ids: np.ndarray
    positions: np.ndarray
    source_kf: np.ndarray
    source_px: np.ndarray
    descriptors: np.ndarray
    has_descriptor: np.ndarray
    keyframes: dict[int, KeyframeView]
    index_of: dict[int, int]
    ambiguity_px: np.ndarray

    @staticmethod
    def empty(epoch: int = 0) -> MapSnapshot:
        """A snapshot with no keyframes and no points."""
        return MapSnapshot(0, epoch, np.zeros(0, np.int64), np.zeros((0, 3)),
                           np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 32), np.uint8),
                           np.zeros(0, bool), {}, {}, np.zeros(0))

    @property
    def distinctive(self) -> np.ndarray:
        """(M,) bool: points with a descriptor and no look-alike in their keyframe."""
        return self.has_descriptor & np.isposinf(self.ambiguity_px)

    @property
    def n_points(self) -> int:
        """Number of map points."""
        return int(self.point_ids.size)


def keyframe_to_drop(centres: dict[int, np.ndarray], new_centre: np.ndarray,
                     protect: frozenset[int] = frozenset()) -> int:
    """Id of the keyframe whose centre is farthest from ``new_centre`` (ties: oldest id).

    ``centres``: keyframe id -> camera centre (3,). ``protect``: ids never dropped (the new
    keyframe itself).
    """
    best_id, best_d = -1, -1.0
    for kid in sorted(centres):
        if kid in protect:
            continue
        d = float(np.linalg.norm(np.asarray(centres[kid]) - np.asarray(new_centre)))
        if d > best_d:
            best_id, best_d = kid, d
    if best_id < 0:
        raise ValueError("keyframe_to_drop: no keyframe may be dropped")
    return best_id


class Map:
    """Mutable map owned by the mapper (not thread-safe by itself)."""

    def __init__(self, epoch: int = 0) -> None:
        self.keyframes: dict[int, Keyframe] = {}
        self.points: dict[int, MapPoint] = {}
        self.version = 0
        self.epoch = epoch
        self._next_kf = 0
        self._next_pt = 0

    def new_keyframe_id(self) -> int:
        """A fresh keyframe id."""
        self._next_kf += 1
        return self._next_kf - 1

    def add_keyframe(self, kf: Keyframe) -> None:
        """Insert a keyframe and register its observations with the points."""
        self.keyframes[kf.id] = kf
        for pid in list(kf.obs):
            if pid in self.points:
                self.points[pid].kfs.add(kf.id)
            else:
                del kf.obs[pid]

    def add_point(self, position: np.ndarray, source_kf: int, source_px: np.ndarray,
                  descriptor: np.ndarray | None, obs: dict[int, np.ndarray],
                  ambiguity_px: float = math.inf) -> int:
        """Create a point seen by keyframes ``obs`` (keyframe id -> pixel); returns its id."""
        pid = self._next_pt
        self._next_pt += 1
        self.points[pid] = MapPoint(pid, np.asarray(position, dtype=np.float64), source_kf,
                                    np.asarray(source_px, dtype=np.float64), descriptor,
                                    set(obs), float(ambiguity_px))
        for kid, px in obs.items():
            self.keyframes[kid].obs[pid] = np.asarray(px, dtype=np.float64)
        return pid

    def remove_point(self, pid: int) -> None:
        """Delete a point and its observations."""
        p = self.points.pop(pid, None)
        if p is None:
            return
        for kid in p.kfs:
            kf = self.keyframes.get(kid)
            if kf is not None:
                kf.obs.pop(pid, None)

    def remove_observation(self, kid: int, pid: int) -> None:
        """Forget that keyframe ``kid`` saw point ``pid`` (the point stays)."""
        kf = self.keyframes.get(kid)
        if kf is not None:
            kf.obs.pop(pid, None)
        p = self.points.get(pid)
        if p is not None:
            p.kfs.discard(kid)

    def remove_keyframe(self, kid: int) -> int:
        """Delete a keyframe with every point it created; returns how many points went."""
        kf = self.keyframes.pop(kid)
        sourced = [pid for pid, p in self.points.items() if p.source_kf == kid]
        for pid in sourced:
            self.remove_point(pid)
        for pid in kf.obs:
            p = self.points.get(pid)
            if p is not None:
                p.kfs.discard(kid)
        return len(sourced)

    def enforce_cap(self, max_keyframes: int, new_kf: int) -> list[int]:
        """Drop farthest keyframes until at most ``max_keyframes`` remain; returns dropped."""
        dropped = []
        while len(self.keyframes) > max_keyframes:
            centres = {k: kf.pose.centre for k, kf in self.keyframes.items()}
            kid = keyframe_to_drop(centres, centres[new_kf], frozenset({new_kf}))
            self.remove_keyframe(kid)
            dropped.append(kid)
        return dropped

    def snapshot(self) -> MapSnapshot:
        """Publishable immutable copy (point arrays copied, images shared read-only)."""
        self.version += 1
        ids = np.array(sorted(self.points), dtype=np.int64)
        pts = [self.points[int(i)] for i in ids]
        positions = np.array([p.position for p in pts]).reshape(-1, 3)
        source_kf = np.array([p.source_kf for p in pts], dtype=np.int64)
        source_px = np.array([p.source_px for p in pts]).reshape(-1, 2)
        desc = np.zeros((len(pts), 32), np.uint8)
        has = np.zeros(len(pts), bool)
        for i, p in enumerate(pts):
            if p.descriptor is not None:
                desc[i] = p.descriptor
                has[i] = True
        kfs = {k: KeyframeView(k, kf.pose, kf.image, kf.time_usec, kf.small)
               for k, kf in self.keyframes.items()}
        amb = np.array([p.ambiguity_px for p in pts], dtype=np.float64).reshape(-1)
        return MapSnapshot(self.version, self.epoch, ids, positions, source_kf, source_px, desc,
                           has, kfs, {int(i): j for j, i in enumerate(ids)}, amb)
