"""The mapping thread: keyframe insertion, new points, local bundle adjustment, the cap.

The tracker hands keyframes over with :meth:`Mapper.submit` (never blocks: a request is
refused while the mapper is busy) and reads the latest :class:`vision.map.MapSnapshot` from
:attr:`Mapper.snapshot`. With ``threaded=True`` a worker thread does the work and yields to
the tracker: between steps it waits while a frame is being tracked (the tracker brackets
each frame with :meth:`tracking_started` / :meth:`tracking_finished`), so on one core the
mapper runs in the gaps between frames, as PTAM's does (the worker thread also lowers its
own OS priority, ``MapperConfig.thread_nice``). Only the worker thread waits so: work done
in the caller's thread (:meth:`Mapper.initialise`, which the tracker may call in the middle
of a frame, and every request with ``threaded=False``) never waits for the tracker, which
would be waiting for itself. With ``threaded=False`` requests are processed at once in the
caller's thread (deterministic, for tests and offline runs). A request remembers the map
epoch it was made in: one that the worker picks up after a reset is dropped, not inserted
into the new map.

Steps per keyframe: insert it with the tracker's inlier observations; enforce the keyframe
cap (the keyframe farthest from the new one goes, with its points); create points from FAST
corners of the new keyframe matched by pyramidal KLT in a neighbouring keyframe (prior from
the local ground plane, forward-backward check, triangulation with a parallax test); run a
local bundle adjustment over the new keyframe and its nearest neighbours, with the other
keyframes that see those points fixed; drop observations and points with large errors.
Every new point also gets its self-similarity (:func:`vision.features.ambiguity_radius_px`:
how far its nearest look-alike lies in its keyframe), which the tracker uses to gate its
KLT matches and the relocaliser to skip points on self-similar texture (paving).
"""

from __future__ import annotations

import math
import os
import queue
import sys
import threading
import time
import traceback
from dataclasses import dataclass

import cv2
import numpy as np

from vision.bundle import BundleProblem, bundle_adjust, hold_scale_gauge
from vision.camera import CameraModel
from vision.features import (
    ambiguity_radius_px,
    detect_fast_grid,
    in_plane_angle_rad,
    klt_from_patches,
    orb_descriptors,
)
from vision.geometry import Pose
from vision.initialiser import triangulate_bearings
from vision.map import Keyframe, Map, MapSnapshot
from vision.pose import tangent_bases


@dataclass(frozen=True)
class MapperConfig:
    """Mapper tuning. ``max_keyframes`` is the paper's cap N."""

    max_keyframes: int = 12
    ba_neighbours: int = 4
    ba_iterations: int = 6
    max_new_points: int = 150
    fast_threshold: int = 12
    min_parallax_deg: float = 1.5
    max_error_px: float = 3.0
    klt_window_px: int = 15
    klt_levels: int = 3
    thread_nice: int = 10


@dataclass(frozen=True)
class KeyframeRequest:
    """A frame the tracker wants as keyframe.

    ``pose``: its ``T_cam_map``. ``point_ids`` (N,) and ``pixels`` (N, 2): the inlier map
    points tracked in it.
    """

    image: np.ndarray
    pose: Pose
    time_usec: int
    point_ids: np.ndarray
    pixels: np.ndarray


class _Abort(Exception):
    """The map was reset while a keyframe was being processed."""


def thumbnail(image: np.ndarray) -> np.ndarray:
    """Blurred zero-mean 1/16-area thumbnail (float32) for relocalisation ranking."""
    small = cv2.resize(image, (image.shape[1] // 16, image.shape[0] // 16),
                       interpolation=cv2.INTER_AREA).astype(np.float32)
    blurred = np.asarray(cv2.GaussianBlur(small, (3, 3), 0.75), np.float32)
    return blurred - float(blurred.mean())


class Mapper:
    """Owns the :class:`vision.map.Map`; see the module docstring."""

    def __init__(self, camera: CameraModel, config: MapperConfig | None = None,
                 threaded: bool = True) -> None:
        self.camera = camera
        self.config = config or MapperConfig()
        self.threaded = threaded
        self.focal_px = camera.focal_px()
        self._map = Map()
        self._lock = threading.Lock()
        self._snapshot = MapSnapshot.empty()
        # (request, map epoch at submission); None stops the worker
        self._queue: queue.Queue[tuple[KeyframeRequest, int] | None] = queue.Queue(maxsize=1)
        self._busy = threading.Event()
        self._idle = threading.Event()
        self._idle.set()
        self._tracker_idle = threading.Event()
        self._tracker_idle.set()
        self._closing = threading.Event()
        self.stats = {"keyframes_added": 0, "keyframes_dropped": 0, "points_created": 0,
                      "ba_runs": 0, "points_culled": 0, "errors": 0}
        self.last_ba_s = 0.0
        self.last_error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._worker_ident: int | None = None
        if threaded:
            # hand the interpreter to the tracking thread within 1 ms of its asking
            sys.setswitchinterval(min(sys.getswitchinterval(), 0.001))
            self._thread = threading.Thread(target=self._run, name="vision-mapper",
                                            daemon=True)
            self._thread.start()
            self._worker_ident = self._thread.ident

    # ------------------------------------------------------------------ tracker side
    @property
    def snapshot(self) -> MapSnapshot:
        """The latest published map (read without locking)."""
        return self._snapshot

    @property
    def busy(self) -> bool:
        """True while a keyframe is queued or being processed."""
        return not self._idle.is_set()

    def tracking_started(self) -> None:
        """The tracker starts a frame: the worker pauses at its next checkpoint."""
        self._tracker_idle.clear()

    def tracking_finished(self) -> None:
        """The tracker is done with a frame."""
        self._tracker_idle.set()

    def submit(self, request: KeyframeRequest) -> bool:
        """Offer a keyframe; False (and nothing happens) if the mapper is busy."""
        if not self.threaded:
            self._idle.clear()
            try:
                self._process(request, self._map.epoch)
            except _Abort:
                pass
            finally:
                self._idle.set()
            return True
        if self.busy:
            return False
        if self._closing.is_set():
            return False
        self._idle.clear()
        try:
            self._queue.put_nowait((request, self._map.epoch))
        except queue.Full:
            self._idle.set()
            return False
        return True

    def wait_idle(self, timeout_s: float | None = None) -> bool:
        """Block until no keyframe is pending, at most ``timeout_s`` [s] (None: no limit);
        True if idle (tests and offline tools only). From the worker thread itself (which
        alone makes the mapper idle) it raises RuntimeError instead of waiting for ever."""
        if self._on_worker():
            raise RuntimeError("Mapper.wait_idle called from the mapping thread itself")
        return self._idle.wait(timeout_s)

    def reset(self) -> None:
        """Forget the map at once (a running step is abandoned); the epoch grows."""
        with self._lock:
            epoch = self._map.epoch + 1
            self._map = Map(epoch)
            self._snapshot = MapSnapshot.empty(epoch)

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop the worker thread: a running step is abandoned at its next checkpoint, a
        queued request is dropped; waits at most ``timeout_s`` [s] for the thread to end."""
        thread = self._thread
        if thread is None:
            return
        self._closing.set()
        # the queue holds at most one item: drop a queued request to make room for the stop
        # marker (never a blocking put: it would wait for ever if the worker were gone)
        while True:
            try:
                self._queue.put_nowait(None)
                break
            except queue.Full:
                try:
                    self._queue.get_nowait()
                except queue.Empty:
                    pass
        if not self._on_worker():
            thread.join(timeout=timeout_s)
        self._thread = None
        self._idle.set()

    def initialise(self, first: KeyframeRequest, second: KeyframeRequest,
                   points_map: np.ndarray, px_first: np.ndarray,
                   px_second: np.ndarray) -> tuple[MapSnapshot, np.ndarray]:
        """Build the initial two-keyframe map (in the caller's thread).

        ``points_map`` (M, 3) triangulated points, ``px_first``/``px_second`` (M, 2) their
        pixels. Returns the snapshot and the point ids (M,), -1 for points culled by the
        initial bundle adjustment.
        """
        self.reset()
        with self._lock:
            m = self._map
            epoch = m.epoch
            k1 = Keyframe(m.new_keyframe_id(), first.pose, first.image,
                          first.time_usec, small=thumbnail(first.image))
            k2 = Keyframe(m.new_keyframe_id(), second.pose, second.image,
                          second.time_usec, small=thumbnail(second.image))
            m.add_keyframe(k1)
            m.add_keyframe(k2)
            desc, have = orb_descriptors(first.image, px_first)
            d_of = {int(i): desc[j] for j, i in enumerate(have)}
            amb = ambiguity_radius_px(first.image, px_first[have], desc)
            a_of = {int(i): float(amb[j]) for j, i in enumerate(have)}
            ids = np.array([m.add_point(points_map[i], k1.id, px_first[i], d_of.get(i),
                                        {k1.id: px_first[i], k2.id: px_second[i]},
                                        a_of.get(i, math.nan))
                            for i in range(len(points_map))], dtype=np.int64)
        try:
            # in the caller's thread: _checkpoint only checks for a reset, it never waits
            # for the tracker (the caller usually is the tracker, in the middle of a frame)
            self._bundle(epoch, [k2.id], fixed_extra=[k1.id])
        except _Abort:
            # reset (or closed) meanwhile: no map
            return self._snapshot, np.full(len(points_map), -1, np.int64)
        with self._lock:
            alive = np.array([int(i) in self._map.points for i in ids], bool)
            self._snapshot = self._map.snapshot()
            self.stats["keyframes_added"] += 2
            self.stats["points_created"] += int(alive.sum())
            return self._snapshot, np.where(alive, ids, -1)

    # ------------------------------------------------------------------ worker side
    def _on_worker(self) -> bool:
        """True when called from the mapper's worker thread."""
        return self._worker_ident is not None and threading.get_ident() == self._worker_ident

    def _checkpoint(self, epoch: int) -> None:
        """Between two steps of map work begun in map epoch ``epoch``: raise :class:`_Abort`
        if the map was reset (or the mapper closed) meanwhile. On the worker thread, first
        wait while the tracker is in a frame (it sets the event when the frame is done; a
        reset or close ends the wait as well). Anywhere else the caller is, or may be, the
        tracker itself: waiting for it would never end, so there is no wait."""
        if self._on_worker():
            while not self._tracker_idle.wait(0.05):
                if self._map.epoch != epoch or self._closing.is_set():
                    break
        if self._map.epoch != epoch or self._closing.is_set():
            raise _Abort

    def _run(self) -> None:
        # a lower OS priority for this thread only (Linux: per-thread nice), so that on a
        # shared core the scheduler favours the tracking thread
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), self.config.thread_nice)
        except (AttributeError, OSError, PermissionError):
            pass
        while True:
            item = self._queue.get()  # the tracker's submit() or close() puts
            if item is None:
                return
            req, epoch = item
            try:
                self._process(req, epoch)
            except _Abort:
                pass
            except Exception as exc:  # the worker must outlive a bad step
                # a dead worker would leave a submitted request queued for ever (busy
                # for ever: no more keyframes, and wait_idle() never returns)
                self.stats["errors"] += 1
                self.last_error = exc
                traceback.print_exc(file=sys.stderr)
            finally:
                self._idle.set()

    def _publish(self, epoch: int) -> None:
        with self._lock:
            if self._map.epoch != epoch:
                raise _Abort
            self._snapshot = self._map.snapshot()

    def _process(self, req: KeyframeRequest, epoch: int) -> None:
        with self._lock:
            m = self._map
            if m.epoch != epoch or not m.keyframes:
                raise _Abort
            kf = Keyframe(m.new_keyframe_id(), req.pose, req.image,
                          req.time_usec,
                          obs={int(i): np.asarray(p, float) for i, p in
                               zip(req.point_ids, req.pixels, strict=True)},
                          small=thumbnail(req.image))
            m.add_keyframe(kf)
            dropped = m.enforce_cap(self.config.max_keyframes, kf.id)
            self.stats["keyframes_added"] += 1
            self.stats["keyframes_dropped"] += len(dropped)
        self._publish(epoch)
        self._checkpoint(epoch)
        self._create_points(kf, epoch)
        self._publish(epoch)
        self._checkpoint(epoch)
        neighbours = self._nearest(kf.id, self.config.ba_neighbours)
        self._bundle(epoch, [kf.id, *neighbours])
        self._publish(epoch)

    def _nearest(self, kid: int, k: int) -> list[int]:
        m = self._map
        c = m.keyframes[kid].pose.centre
        others = sorted((float(np.linalg.norm(f.pose.centre - c)), i)
                        for i, f in m.keyframes.items() if i != kid)
        return [i for _, i in others[:k]]

    # ------------------------------------------------------------------ new points
    def _depth_prior(self, kf: Keyframe, rays: np.ndarray) -> tuple[np.ndarray, bool]:
        """Range along each ray from a plane fitted to the points the keyframe sees, and
        whether the scene is planar (else the median range is given)."""
        m = self._map
        pts = np.array([m.points[p].position for p in kf.obs if p in m.points]).reshape(-1, 3)
        if len(pts) < 8:
            return np.ones(len(rays)), False
        pc = kf.pose.apply(pts)
        depth = np.linalg.norm(pc, axis=1)
        med = float(np.median(depth))
        centroid = pc.mean(axis=0)
        _, sv, vt = np.linalg.svd(pc - centroid, full_matrices=False)
        normal = vt[2]
        rms = sv[2] / np.sqrt(len(pc))
        if rms < 0.05 * med:
            denom = rays @ normal
            with np.errstate(divide="ignore", invalid="ignore"):
                lam = (normal @ centroid) / denom
            ok = np.isfinite(lam) & (lam > 0.2 * med) & (lam < 5.0 * med)
            return np.where(ok, lam, med), True
        return np.full(len(rays), med), False

    def _choose_pair(self, kf: Keyframe) -> Keyframe | None:
        """The partner keyframe for triangulation: good baseline, overlapping view, optical
        axes within 30 degrees (the rotation about the axis is undone by patch warping)."""
        m = self._map
        own = np.array([m.points[p].position for p in kf.obs if p in m.points]).reshape(-1, 3)
        if len(own) < 8:
            return None
        depth = float(np.median(np.linalg.norm(kf.pose.apply(own), axis=1)))
        best, best_score = None, 0.0
        for kid, other in m.keyframes.items():
            if kid == kf.id:
                continue
            ratio = float(np.linalg.norm(other.pose.centre - kf.pose.centre)) / depth
            if ratio < 0.05:
                continue
            rel = other.pose.rotation @ kf.pose.rotation.T
            if rel[2, 2] < np.cos(np.radians(30.0)):
                continue
            px = self.camera.project(other.pose.apply(own))
            overlap = float(np.mean(self.camera.in_image(px, 10.0)))
            if overlap < 0.3:
                continue
            score = min(ratio, 0.3) * overlap
            if score > best_score:
                best, best_score = other, score
        return best

    def _create_points(self, kf: Keyframe, epoch: int) -> None:
        cfg = self.config
        cam = self.camera
        with self._lock:
            m = self._map
            if m.epoch != epoch:
                raise _Abort
            existing = np.array(list(kf.obs.values())).reshape(-1, 2)
            pair = self._choose_pair(kf)
            if pair is None:
                return
        # every keyframe creates its own points (away from the ones it already sees), so
        # that dropping an old keyframe with its points never empties the view
        budget = cfg.max_new_points
        self._checkpoint(epoch)
        corners = detect_fast_grid(kf.image, max_features=budget, threshold=cfg.fast_threshold,
                                   exclude_px=existing, min_distance_px=10.0)
        self._checkpoint(epoch)
        if len(corners) == 0:
            return
        px = corners.pixels
        rays = cam.unproject(px)
        with self._lock:
            depth, planar = self._depth_prior(kf, rays)
        pc = rays * depth[:, None]
        t_pair_kf = pair.pose.compose(kf.pose.inverse())
        p_pair = t_pair_kf.apply(pc)
        guess = cam.project(p_pair)
        usable = np.isfinite(guess).all(axis=1) & cam.in_image(guess, 4.0)
        if usable.sum() < 5:
            return
        px, rays, guess = px[usable], rays[usable], guess[usable]
        scale = depth[usable] / np.linalg.norm(p_pair[usable], axis=1)
        self._checkpoint(epoch)
        ang = in_plane_angle_rad(t_pair_kf.rotation)
        n = len(px)
        # over a plane the prior is good: a short search keeps repeated texture (paving)
        # from matching the neighbouring tile
        p1 = klt_from_patches([kf.image], np.zeros(n, np.int64), px, np.full(n, ang), scale,
                              pair.image, guess, window_px=cfg.klt_window_px,
                              levels=2 if planar else cfg.klt_levels, patch_px=64,
                              max_shift_px=12.0 if planar else 40.0)
        ok = np.isfinite(p1).all(axis=1)
        if ok.sum() < 5:
            return
        self._checkpoint(epoch)
        back = klt_from_patches([pair.image], np.zeros(int(ok.sum()), np.int64), p1[ok],
                                np.full(int(ok.sum()), -ang), 1.0 / scale[ok], kf.image, px[ok],
                                window_px=cfg.klt_window_px, levels=2, patch_px=64,
                                max_shift_px=4.0)
        fb_ok = np.zeros(n, bool)
        fb_ok[np.flatnonzero(ok)] = np.isfinite(back).all(axis=1) & (
            np.linalg.norm(back - px[ok], axis=1) < 1.0)
        ok &= fb_ok & cam.in_image(p1, 2.0)
        if ok.sum() < 5:
            return
        px, rays, p1 = px[ok], rays[ok], p1[ok].astype(np.float64)
        prior = depth[usable][ok]
        rays2 = cam.unproject(p1)
        pts_kf, lam = triangulate_bearings(rays, rays2, t_pair_kf)
        good = np.isfinite(lam).all(axis=1) & (lam > 0).all(axis=1)
        if planar:
            with np.errstate(invalid="ignore"):
                good &= np.abs(lam[:, 0] - prior) < 0.1 * prior
        thr = cfg.max_error_px / self.focal_px
        q1 = pts_kf / np.maximum(np.linalg.norm(pts_kf, axis=1, keepdims=True), 1e-12)
        p2 = t_pair_kf.apply(pts_kf)
        q2 = p2 / np.maximum(np.linalg.norm(p2, axis=1, keepdims=True), 1e-12)
        e1 = np.arccos(np.clip(np.einsum("ij,ij->i", q1, rays), -1, 1))
        e2 = np.arccos(np.clip(np.einsum("ij,ij->i", q2, rays2), -1, 1))
        c2 = t_pair_kf.inverse().translation
        d2 = pts_kf - c2
        d2 /= np.maximum(np.linalg.norm(d2, axis=1, keepdims=True), 1e-12)
        parallax = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", q1, d2), -1, 1)))
        good &= (e1 < thr) & (e2 < thr) & (parallax > cfg.min_parallax_deg)
        if not good.any():
            return
        px, p1, pts_kf = px[good], p1[good], pts_kf[good]
        pts_map = kf.pose.inverse().apply(pts_kf)
        self._checkpoint(epoch)
        desc, have = orb_descriptors(kf.image, px)
        d_of = {int(i): desc[j] for j, i in enumerate(have)}
        self._checkpoint(epoch)
        amb = ambiguity_radius_px(kf.image, px[have], desc)
        a_of = {int(i): float(amb[j]) for j, i in enumerate(have)}
        with self._lock:
            m = self._map
            if m.epoch != epoch or kf.id not in m.keyframes or pair.id not in m.keyframes:
                raise _Abort
            for i in range(len(px)):
                m.add_point(pts_map[i], kf.id, px[i], d_of.get(i), {kf.id: px[i], pair.id: p1[i]},
                            a_of.get(i, math.nan))
            self.stats["points_created"] += len(px)

    # ------------------------------------------------------------------ bundle adjustment
    def _bundle(self, epoch: int, free_ids: list[int], fixed_extra: list[int] | None = None
                ) -> None:
        t0 = time.perf_counter()
        with self._lock:
            m = self._map
            if m.epoch != epoch:
                raise _Abort
            free_ids = [k for k in free_ids if k in m.keyframes]
            pids = sorted({p for k in free_ids for p in m.keyframes[k].obs if p in m.points})
            if len(pids) < 10:
                return
            kf_ids = set(free_ids)
            for p in pids:
                kf_ids |= m.points[p].kfs
            kf_ids |= set(fixed_extra or [])
            kf_list = sorted(k for k in kf_ids if k in m.keyframes)
            free = np.array([k in free_ids for k in kf_list])
            if fixed_extra:
                free &= np.array([k not in fixed_extra for k in kf_list])
            if free.all():
                free[0] = False  # the oldest keyframe holds the gauge
            slot = {k: i for i, k in enumerate(kf_list)}
            pslot = {p: i for i, p in enumerate(pids)}
            o_kf, o_pt, o_px = [], [], []
            for k in kf_list:
                for p, px in m.keyframes[k].obs.items():
                    if p in pslot:
                        o_kf.append(slot[k])
                        o_pt.append(pslot[p])
                        o_px.append(px)
            poses = tuple(m.keyframes[k].pose for k in kf_list)
            points = np.array([m.points[p].position for p in pids])
        bear = self.camera.unproject(np.array(o_px))
        prob = BundleProblem(poses, free, points, np.array(o_kf), np.array(o_pt),
                             tangent_bases(bear), bear, self.focal_px)
        res = bundle_adjust(prob, max_iterations=self.config.ba_iterations,
                            should_yield=lambda: self._checkpoint(epoch))
        new_poses, new_points = res.poses, res.points
        if int((~free).sum()) == 1:
            # one keyframe holds the gauge: the scale is still free, keep it where it was
            new_poses, new_points = hold_scale_gauge(poses, res.poses, res.points,
                                                     int(np.flatnonzero(~free)[0]))
        with self._lock:
            m = self._map
            if m.epoch != epoch:
                raise _Abort
            for k, pose in zip(kf_list, new_poses, strict=True):
                if k in m.keyframes:
                    m.keyframes[k].pose = pose
            for p, pos in zip(pids, new_points, strict=True):
                if p in m.points:
                    m.points[p].position = pos
            bad = res.errors_px > self.config.max_error_px * 1.5
            culled = 0
            for i in np.flatnonzero(bad):
                m.remove_observation(kf_list[o_kf[i]], pids[o_pt[i]])
            for p in pids:
                pt = m.points.get(p)
                if pt is not None and (len(pt.kfs) < 2 or pt.source_kf not in pt.kfs):
                    m.remove_point(p)
                    culled += 1
            self.stats["ba_runs"] += 1
            self.stats["points_culled"] += culled
        self.last_ba_s = time.perf_counter() - t0
