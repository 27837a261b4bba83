"""Shared rendered worlds for the tracker tests (generated once per session)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from sim.camera import CameraRenderer, scripted_flight
from sim.world import WorldConfig, make_world
from vision.camera import CameraModel, default_calibration_path
from vision.tracker import TrackingQuality


@pytest.fixture(scope="session")
def camera():
    return CameraModel.load(default_calibration_path())


@pytest.fixture(scope="session")
def outdoor_world():
    return make_world(WorldConfig(kind="outdoor", seed=1, texel_m=0.006, size_texels=4096))


@pytest.fixture
def outdoor_renderer(camera, outdoor_world):
    # a fresh renderer per test: its noise stream must not depend on the test order
    return CameraRenderer(camera, outdoor_world, seed=2)


def fly(tracker, renderer, waypoints, rate_hz=20.0, finish_init_s=3.5, on_frame=None,
        cpu_times=None, exposure_s=0.0, blur_samples=5):
    """Render a scripted flight into a tracker, PTAM-style init (start at 0, finish at
    ``finish_init_s``). Returns (samples, results). ``cpu_times``: a list that receives the
    CPU time of this thread spent in each ``process`` call (immune to other processes).
    ``exposure_s`` > 0: motion blur over that exposure from the flight's velocity and body
    rate (``blur_samples`` renders averaged)."""
    samples = scripted_flight(waypoints, rate_hz)
    results = []
    tracker.start_initialisation()
    finished = False
    for s in samples:
        img = renderer.render(s.pos_ned_m, s.q_wxyz, s.vel_ned_mps, s.omega_body_rps,
                              exposure_s=exposure_s, blur_samples=blur_samples)
        c0 = time.thread_time()
        r = tracker.process(img, s.time_usec)
        if cpu_times is not None:
            cpu_times.append(time.thread_time() - c0)
        if not finished and s.time_usec >= finish_init_s * 1e6:
            res = tracker.finish_initialisation()
            assert res.success, res.message
            finished = True
        results.append(r)
        if on_frame is not None:
            on_frame(s, r)
    return samples, results


def tracked_pairs(samples, results, t_from_s=0.0):
    """(estimated centres, true positions) of the frames with a usable pose."""
    est, gt = [], []
    for s, r in zip(samples, results, strict=True):
        if r.quality is not TrackingQuality.LOST and s.time_usec >= t_from_s * 1e6:
            est.append(r.position_map)
            gt.append(s.pos_ned_m)
    return np.array(est), np.array(gt)
