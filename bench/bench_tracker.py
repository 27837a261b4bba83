"""The monocular tracker on rendered 752 x 480 frames, 300 features, one core.

Frames of a scripted outdoor flight (hover, translations up to 1 m/s, a climb and a yaw
turn, 3 m high) are rendered first. Then, with the process pinned to one CPU (the idlest
one over half a second, as this machine is shared) and OpenCV on one thread:

* the tracker runs with its mapping thread (keyframe insertion and local bundle adjustment
  run concurrently on the same core); frames are fed at the camera rate (20 Hz) so the
  mapper works in the gaps, as in flight; the time of every ``Tracker.process`` call is
  recorded as CPU time of the tracking thread (``time.thread_time``: other processes on a
  shared machine and the mapper thread do not count) and as wall time; after the
  initialisation the interpreter's heap is frozen (``gc.freeze``) so that no collection
  walks the map built so far;
* the baseline is plain OpenCV visual odometry on the same frames, from the same initial
  map: ``calcOpticalFlowPyrLK`` frame to frame, ``solvePnPRansac`` per frame, new corners
  (``goodFeaturesToTrack``) triangulated with ``triangulatePoints`` once they have 3 degrees
  of parallax, 300 features.

Figures: median and p99 milliseconds (CPU time) per frame of both, the ratios tracker /
baseline, the tracker's p99 / median, its frame rate at the median time, its wall-time
median and p99, and the ATE (Umeyama similarity alignment) of both as a fraction of the
distance flown. What makes the slow frames: the share of frames in which the tracking
thread was preempted (involuntary context switches, Linux ``RUSAGE_THREAD``) and the p99 /
median of the frames that were not (a preemption costs CPU time too: caches refill), and
the garbage collections run by the tracking thread. ``python -m bench.bench_tracker``
prints them.
"""

from __future__ import annotations

import gc
import math
import os
import resource
import statistics
import threading
import time

import cv2
import numpy as np

from sim.camera import CameraRenderer, Waypoint, scripted_flight
from sim.world import WorldConfig, make_world
from vision.camera import CameraModel, default_calibration_path
from vision.evaluation import absolute_trajectory_error, path_length
from vision.geometry import Pose
from vision.tracker import Tracker, TrackingQuality

RATE_HZ = 20.0
FINISH_INIT_S = 3.5


def _flight(h: float = 3.0) -> list[Waypoint]:
    return [
        Waypoint(0.0, (0.0, 0.0, -h)), Waypoint(1.0, (0.0, 0.0, -h)),
        Waypoint(3.5, (0.0, 0.5, -h)), Waypoint(4.0, (0.0, 0.5, -h)),
        Waypoint(9.0, (2.5, 0.5, -h)), Waypoint(11.0, (2.5, 0.5, -h)),
        Waypoint(15.0, (2.5, 0.5, -h), 1.2), Waypoint(18.0, (2.5, 0.5, -h - 0.8), 1.2),
        Waypoint(24.0, (-0.5, -1.5, -h - 0.8), 1.2), Waypoint(27.0, (-0.5, -1.5, -h), 0.6),
        Waypoint(32.0, (0.0, 0.5, -h), 0.6),
    ]


def _idlest_cpu(cpus: set[int], sample_s: float = 0.5) -> int:
    """The CPU of ``cpus`` with the most idle time over ``sample_s`` (from /proc/stat)."""

    def idle() -> dict[int, int]:
        out = {}
        try:
            with open("/proc/stat") as f:
                for line in f:
                    if line.startswith("cpu") and line[3].isdigit():
                        parts = line.split()
                        out[int(parts[0][3:])] = int(parts[4]) + int(parts[5])
        except OSError:
            pass
        return out

    a = idle()
    time.sleep(sample_s)
    b = idle()
    scored = [(b.get(c, 0) - a.get(c, 0), -c) for c in cpus]
    return -max(scored)[1] if scored else min(cpus)


def _p99(x: list[float]) -> float:
    return float(np.percentile(np.asarray(x), 99))


def _involuntary_switches() -> int:
    """Involuntary context switches of the calling thread so far (0 where unsupported)."""
    who = getattr(resource, "RUSAGE_THREAD", None)
    return int(resource.getrusage(who).ru_nivcsw) if who is not None else 0


class _OpenCvVo:
    """Plain OpenCV monocular VO (see the module docstring)."""

    def __init__(self, cam: CameraModel, pose: Pose, pts: np.ndarray, px: np.ndarray,
                 image: np.ndarray) -> None:
        self.cam = cam
        self.f = cam.focal_px()
        self.pose = pose
        self.pts = pts.astype(np.float64)
        self.px = px.astype(np.float32)
        self.prev = image
        self.cand_px = np.zeros((0, 2), np.float32)
        self.cand_ray0 = np.zeros((0, 3))
        self.cand_pose0: list[Pose] = []
        self.rvec = cv2.Rodrigues(pose.rotation)[0]
        self.tvec = pose.translation.reshape(3, 1).copy()

    def _klt(self, img: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if len(p) == 0:
            return p, np.zeros(0, bool)
        p1, st, _ = cv2.calcOpticalFlowPyrLK(self.prev, img, p.reshape(-1, 1, 2), None,
                                             winSize=(21, 21), maxLevel=3)
        p1 = p1.reshape(-1, 2)
        return p1, (st.ravel() == 1) & self.cam.in_image(p1, 2.0)

    def process(self, img: np.ndarray) -> Pose | None:
        p1, ok = self._klt(img, self.px)
        self.pts, self.px = self.pts[ok], p1[ok]
        c1, cok = self._klt(img, self.cand_px)
        keep = np.flatnonzero(cok)
        self.cand_px, self.cand_ray0 = c1[keep], self.cand_ray0[keep]
        self.cand_pose0 = [self.cand_pose0[i] for i in keep]
        self.prev = img
        if len(self.pts) < 8:
            return None
        rays = self.cam.unproject(self.px)
        front = rays[:, 2] > 0.26
        norm = rays[front, :2] / rays[front, 2:3]
        ok_p, rvec, tvec, inl = cv2.solvePnPRansac(
            self.pts[front], norm, np.eye(3), None, self.rvec.copy(), self.tvec.copy(),
            useExtrinsicGuess=True, iterationsCount=100, reprojectionError=2.0 / self.f,
            confidence=0.99)
        if not ok_p or inl is None or len(inl) < 8:
            return None
        self.rvec, self.tvec = rvec, tvec
        self.pose = Pose(cv2.Rodrigues(rvec)[0], tvec.reshape(3))
        idx = np.flatnonzero(front)[inl.ravel()]
        self.pts, self.px = self.pts[idx], self.px[idx]
        self._replenish(img)
        return self.pose

    def _replenish(self, img: np.ndarray) -> None:
        # triangulate candidates with enough parallax
        if len(self.cand_px):
            rays = self.cam.unproject(self.cand_px)
            r_now = self.pose.rotation.T @ rays.T
            par = []
            for k, p0 in enumerate(self.cand_pose0):
                par.append(float(np.degrees(np.arccos(np.clip(
                    (p0.rotation.T @ self.cand_ray0[k]) @ r_now[:, k], -1, 1)))))
            ready = np.flatnonzero(np.array(par) > 3.0)
            new_pts, new_px = [], []
            for k in ready.tolist():
                p0 = self.cand_pose0[k]
                a, b = self.cand_ray0[k], rays[k]
                if a[2] < 0.26 or b[2] < 0.26:
                    continue
                m0 = np.hstack([p0.rotation, p0.translation[:, None]])
                m1 = np.hstack([self.pose.rotation, self.pose.translation[:, None]])
                x = cv2.triangulatePoints(m0, m1, (a[:2] / a[2]).reshape(2, 1),
                                          (b[:2] / b[2]).reshape(2, 1)).ravel()
                if abs(x[3]) < 1e-12:
                    continue
                x = x[:3] / x[3]
                if p0.apply(x[None])[0, 2] > 0 and self.pose.apply(x[None])[0, 2] > 0:
                    new_pts.append(x)
                    new_px.append(self.cand_px[k])
            if new_pts:
                self.pts = np.vstack([self.pts, np.array(new_pts)])
                self.px = np.vstack([self.px, np.array(new_px, np.float32)])
            drop = set(ready.tolist())
            keep = [i for i in range(len(self.cand_px)) if i not in drop]
            self.cand_px, self.cand_ray0 = self.cand_px[keep], self.cand_ray0[keep]
            self.cand_pose0 = [self.cand_pose0[i] for i in keep]
        need = 300 - len(self.px) - len(self.cand_px)
        if need > 30:
            mask = np.full(img.shape, 255, np.uint8)
            for p in np.vstack([self.px, self.cand_px]):
                cv2.circle(mask, (int(p[0]), int(p[1])), 10, 0, -1)
            c = cv2.goodFeaturesToTrack(img, need, 0.01, 10, mask=mask)
            if c is not None:
                c = c.reshape(-1, 2).astype(np.float32)
                self.cand_px = np.vstack([self.cand_px, c])
                self.cand_ray0 = np.vstack([self.cand_ray0, self.cam.unproject(c)])
                self.cand_pose0 += [self.pose] * len(c)


def run(duration_scale: float = 1.0, freeze_gc: bool = True) -> dict[str, float]:
    """Measure and return the figures (see the module docstring); ``freeze_gc=False`` leaves
    the collector as it is (for comparison)."""
    cam = CameraModel.load(default_calibration_path())
    world = make_world(WorldConfig(kind="outdoor", seed=11))
    ren = CameraRenderer(cam, world, seed=12)
    samples = scripted_flight(_flight(), RATE_HZ)
    samples = samples[: int(len(samples) * duration_scale)]
    frames = [ren.render(s.pos_ned_m, s.q_wxyz) for s in samples]
    truth = np.array([s.pos_ned_m for s in samples])

    affinity = os.sched_getaffinity(0)
    threads = cv2.getNumThreads()
    cpu = _idlest_cpu(affinity)
    os.sched_setaffinity(0, {cpu})  # this thread, and the mapper it starts
    cv2.setNumThreads(1)
    # garbage collections started by this (the tracking) thread inside Tracker.process
    main_thread = threading.get_ident()
    tracking = [False]
    gc_runs = [0]

    def count_gc(phase: str, info: dict[str, int]) -> None:
        if phase == "start" and tracking[0] and threading.get_ident() == main_thread:
            gc_runs[0] += 1

    gc.callbacks.append(count_gc)
    try:
        tracker = Tracker(cam, threaded_mapper=True)
        times: list[float] = []
        wall: list[float] = []
        switched: list[bool] = []
        est, gt = [], []
        init_state = None
        t_next = time.perf_counter()
        tracker.start_initialisation()
        for i, (s, img) in enumerate(zip(samples, frames, strict=True)):
            n0 = _involuntary_switches()
            tracking[0] = init_state is not None
            t0 = time.perf_counter()
            c0 = time.thread_time()
            r = tracker.process(img, s.time_usec)
            dc = time.thread_time() - c0
            dt = time.perf_counter() - t0
            tracking[0] = False
            if init_state is not None:
                times.append(dc)
                wall.append(dt)
                switched.append(_involuntary_switches() > n0)
            if init_state is None and s.time_usec >= FINISH_INIT_S * 1e6:
                res = tracker.finish_initialisation()
                if not res.success:
                    raise RuntimeError(f"bench: initialisation failed: {res.message}")
                tp = tracker.tracked()
                assert tracker.pose_cam_map is not None
                init_state = (i, tracker.pose_cam_map, tp.positions_map, tp.pixels)
                if freeze_gc:
                    gc.collect()
                    gc.freeze()
            if r.quality is not TrackingQuality.LOST and init_state is not None:
                est.append(r.position_map)
                gt.append(truth[i])
            t_next += 1.0 / RATE_HZ
            pause = t_next - time.perf_counter()
            if pause > 0:
                time.sleep(pause)
        stats = dict(tracker.mapper.stats)
        tracker.close()
        assert init_state is not None
        i0, pose0, pts0, px0 = init_state
        vo = _OpenCvVo(cam, pose0, pts0, px0, frames[i0])
        base_times: list[float] = []
        best, bgt = [], []
        for i in range(i0 + 1, len(frames)):
            c0 = time.thread_time()
            p = vo.process(frames[i])
            base_times.append(time.thread_time() - c0)
            if p is not None:
                best.append(p.centre)
                bgt.append(truth[i])
    finally:
        gc.callbacks.remove(count_gc)
        gc.unfreeze()
        os.sched_setaffinity(0, affinity)
        cv2.setNumThreads(threads)

    flown = path_length(np.array(gt))
    ate = absolute_trajectory_error(np.array(est), np.array(gt)).rmse
    b_ate = absolute_trajectory_error(np.array(best), np.array(bgt)).rmse if len(best) > 3 \
        else math.inf
    med = statistics.median(times) * 1e3
    p99 = _p99(times) * 1e3
    b_med = statistics.median(base_times) * 1e3
    b_p99 = _p99(base_times) * 1e3
    n_after = len(samples) - i0 - 1
    quiet = [t for t, sw in zip(times, switched, strict=True) if not sw]
    quiet_ratio = _p99(quiet) / statistics.median(quiet) if len(quiet) >= 20 else math.nan
    return {
        "tracker_median_ms": med,
        "tracker_p99_ms": p99,
        "tracker_p99_over_median": p99 / med,
        "tracker_fps_at_median": 1e3 / med,
        "tracker_wall_median_ms": statistics.median(wall) * 1e3,
        "tracker_wall_p99_ms": _p99(wall) * 1e3,
        "tracker_preempted_fraction": float(np.mean(switched)),
        "tracker_unpreempted_p99_over_median": quiet_ratio,
        "tracker_gc_collections": float(gc_runs[0]),
        "baseline_median_ms": b_med,
        "baseline_p99_ms": b_p99,
        "median_ratio_to_baseline": med / b_med,
        "p99_ratio_to_baseline": p99 / b_p99,
        "tracker_ate_pct_of_path": 100.0 * ate / flown,
        "baseline_ate_pct_of_path": 100.0 * b_ate / flown,
        "ate_ratio_to_baseline": ate / b_ate,
        "tracker_tracked_fraction": len(est) / max(1, n_after + 1),
        "baseline_tracked_fraction": len(best) / max(1, n_after),
        "keyframes_added": float(stats["keyframes_added"]),
        "bundle_adjustments": float(stats["ba_runs"]),
        "path_m": flown,
        "cpu": float(cpu),
    }


def main() -> int:
    """Print the figures."""
    for k, v in run().items():
        print(f"{k:28s} {v:10.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
