"""End-to-end tracking on rendered flights (issue 4, "Done when")."""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np
import pytest

from sim.camera import CameraRenderer, Waypoint, demo_waypoints, quat_to_rot
from sim.world import PoorRegion, WorldConfig, make_world, scatter_objects
from tests.vision.conftest import fly, tracked_pairs
from vision.camera import R_BODY_CAM
from vision.evaluation import absolute_trajectory_error, path_length
from vision.geometry import matrix_to_rotvec
from vision.mapper import Mapper
from vision.tracker import Tracker, TrackerConfig, TrackerState, TrackingQuality


@pytest.mark.parametrize("rate_hz", [
    10.0,  # the paper's VSLAM rate
    20.0,
])
def test_60s_outdoor_flight_never_lost_and_ate_under_1_percent(camera, outdoor_renderer,
                                                               rate_hz):
    wps = demo_waypoints(60.0, height_m=3.0, seed=0)
    tracker = Tracker(camera, threaded_mapper=False)
    samples, results = fly(tracker, outdoor_renderer, wps, rate_hz=rate_hz)
    after = [r for s, r in zip(samples, results, strict=True) if s.time_usec > 3.5e6]
    assert len(after) >= 60 * rate_hz
    assert all(r.quality is not TrackingQuality.LOST for r in after)
    assert np.mean([r.quality is TrackingQuality.GOOD for r in after]) > 0.95
    est, gt = tracked_pairs(samples, results, 3.55)
    flown = path_length(gt)
    # the flight has hover, climbs, translations at up to 1 m/s and yaw turns
    speeds = [np.linalg.norm(s.vel_ned_mps) for s in samples]
    yaw_span = max(w.yaw_rad for w in wps) - min(w.yaw_rad for w in wps)
    assert 0.8 < max(speeds) <= 1.0 and yaw_span > 1.0 and flown > 15.0
    assert np.ptp(gt[:, 2]) > 0.8
    ate = absolute_trajectory_error(est, gt)
    assert ate.rmse < 0.01 * flown, (ate.rmse, flown)
    # orientations agree too: R_ned_cam(truth) = R_align @ R_map_cam(estimate)
    worst = 0.0
    for smp, res in zip(samples, results, strict=True):
        if smp.time_usec < 3.55e6 or res.quality is TrackingQuality.LOST:
            continue
        r_true = quat_to_rot(smp.q_wxyz) @ R_BODY_CAM
        r_est = ate.alignment.rotation @ res.pose_cam_in_map.rotation
        worst = max(worst, float(np.linalg.norm(matrix_to_rotvec(r_true.T @ r_est))))
    assert np.degrees(worst) < 1.0
    # covariances are proper and small compared with the map scale
    cov = after[-1].covariance
    assert np.all(np.linalg.eigvalsh(cov) > 0) and np.sqrt(cov[0, 0]) < 0.05
    # the keyframe cap held
    assert max(r.n_keyframes for r in results) <= tracker.config.mapper.max_keyframes
    assert tracker.mapper.stats["keyframes_dropped"] > 0


@pytest.mark.parametrize("duration_s", [
    20.0,
    60.0,
])
def test_outdoor_flight_with_motion_blur_never_lost_and_ate_under_1_percent(
        camera, outdoor_renderer, duration_s):
    """The demo flight with a 20 ms exposure: at 1 m/s and 3 m the ground smears by about
    2.5 px, yaw turns smear the image edges by up to 10 px."""
    exposure_s = 0.020
    wps = demo_waypoints(duration_s, height_m=3.0, seed=0)
    tracker = Tracker(camera, threaded_mapper=False)
    samples, results = fly(tracker, outdoor_renderer, wps, rate_hz=10.0,
                           exposure_s=exposure_s, blur_samples=5)
    after = [r for s, r in zip(samples, results, strict=True) if s.time_usec > 3.5e6]
    assert len(after) >= duration_s * 10.0
    assert all(r.quality is not TrackingQuality.LOST for r in after)
    assert np.mean([r.quality is TrackingQuality.GOOD for r in after]) > 0.95
    est, gt = tracked_pairs(samples, results, 3.55)
    flown = path_length(gt)
    assert flown > duration_s / 4.0
    ate = absolute_trajectory_error(est, gt)
    assert ate.rmse < 0.01 * flown, (ate.rmse, flown)
    # the blur was there: at the fastest turn the blurred frame has clearly less detail
    fast = max(samples, key=lambda s: np.linalg.norm(s.omega_body_rps))
    ren = CameraRenderer(camera, outdoor_renderer.world, seed=0, noise_std=0.0)
    sharp = ren.render(fast.pos_ned_m, fast.q_wxyz).astype(np.float32)
    blurred = ren.render(fast.pos_ned_m, fast.q_wxyz, fast.vel_ned_mps, fast.omega_body_rps,
                         exposure_s=exposure_s, blur_samples=5).astype(np.float32)

    def detail(img):
        return float(np.abs(np.diff(img, axis=1)).mean() + np.abs(np.diff(img, axis=0)).mean())

    assert detail(blurred) < 0.9 * detail(sharp)


def test_flight_over_3d_objects_tracks_a_non_planar_scene(camera):
    """Boxes and cylinders up to 1 m tall under a 3 m flight (the ground is 2.1-4.2 m
    below the camera): occlusions and parallax that a plane cannot explain."""
    objects = scatter_objects(7, 10, (-4.0, 4.0), (-4.5, 4.5), max_height_m=1.0)
    world = make_world(WorldConfig(kind="outdoor", seed=1, texel_m=0.006, size_texels=4096,
                                   objects=objects))
    ren = CameraRenderer(camera, world, seed=2)
    uu, vv = np.meshgrid(np.arange(0, 752, 16), np.arange(0, 480, 16))
    pix = np.column_stack([uu.ravel(), vv.ravel()]).astype(float)
    on_objects = []

    def seen(s, r):
        _, which = ren.surface_point(s.pos_ned_m, s.q_wxyz, pix)
        on_objects.append(float((which >= 0).mean()))

    wps = demo_waypoints(30.0, height_m=3.0, seed=0)
    tracker = Tracker(camera, threaded_mapper=False)
    samples, results = fly(tracker, ren, wps, rate_hz=10.0, on_frame=seen)
    after = [r for s, r in zip(samples, results, strict=True) if s.time_usec > 3.5e6]
    # objects fill a good part of the view all the way
    seen_frac = np.array(on_objects)
    assert seen_frac.min() > 0.02 and seen_frac.mean() > 0.06, (seen_frac.min(), seen_frac.mean())
    assert all(r.quality is not TrackingQuality.LOST for r in after)
    est, gt = tracked_pairs(samples, results, 3.55)
    flown = path_length(gt)
    assert flown > 8.0
    ate = absolute_trajectory_error(est, gt)
    assert ate.rmse < 0.01 * flown, (ate.rmse, flown)


def _region_share(ren, region):
    """(shares, on_frame): ``on_frame`` appends to ``shares`` the fraction of the image (a
    16 px grid) that sees ``region`` from each frame's pose."""
    uu, vv = np.meshgrid(np.arange(0, 752, 16), np.arange(0, 480, 16))
    pix = np.column_stack([uu.ravel(), vv.ravel()]).astype(float)
    shares: list[float] = []

    def on_frame(s, r):
        g = ren.ground_point(s.pos_ned_m, s.q_wxyz, pix)
        shares.append(float(region.contains(g[:, 0], g[:, 1]).mean()))

    return shares, on_frame


def test_uniform_floor_goes_poor_then_lost_then_relocalises(camera):
    region = PoorRegion("uniform", 4.0, 30.0, -14.0, 14.0)
    world = make_world(WorldConfig(kind="outdoor", seed=1, texel_m=0.008, size_texels=4096,
                                   poor_regions=(region,)))
    ren = CameraRenderer(camera, world, seed=3)
    h = 1.5
    wps = [Waypoint(0, (0, 0, -h)), Waypoint(1, (0, 0, -h)), Waypoint(3, (0, 0.3, -h)),
           Waypoint(4, (0, 0.3, -h)), Waypoint(14, (8, 0.3, -h)), Waypoint(15, (8, 0.3, -h)),
           Waypoint(22, (0, 0.3, -h))]
    uniform, frac = _region_share(ren, region)
    tracker = Tracker(camera, threaded_mapper=False)
    samples, results = fly(tracker, ren, wps, rate_hz=10.0, on_frame=frac)
    t = np.array([s.time_usec for s in samples]) / 1e6
    q = [r.quality for r in results]
    uni = np.array(uniform)
    # the view becomes uniform (>= 99 % of it) on the way out
    t_uniform = t[np.argmax((uni >= 0.99) & (t < 15))]
    first_lost = next(i for i, r in enumerate(results)
                      if t[i] > 4 and r.quality is TrackingQuality.LOST)
    assert t[first_lost] <= t_uniform + 0.5
    # poor came first, and no pose before the loss was wrong
    assert TrackingQuality.POOR in q[:first_lost]
    est, gt = tracked_pairs(samples[:first_lost], results[:first_lost], 3.55)
    ate = absolute_trajectory_error(est, gt)
    usable = [r for s, r in zip(samples[:first_lost], results[:first_lost], strict=True)
              if r.quality is not TrackingQuality.LOST and s.time_usec >= 3.55e6]
    sigma_m = np.array([np.sqrt(np.trace(r.covariance[:3, :3])) for r in usable])
    sigma_m *= ate.alignment.scale
    # every pose given out is within its own stated uncertainty, and small
    assert np.all(ate.errors < 3.0 * sigma_m + 0.005)
    assert ate.max < 0.05 and ate.median < 0.005
    # back over texture: relocalised against the stored keyframes, no reset
    back = [i for i in range(first_lost, len(results)) if results[i].relocalised]
    assert back, "never relocalised"
    i_back = back[0]
    assert uni[i_back] < 0.9 and results[-1].quality is TrackingQuality.GOOD
    assert all(r.reset_count == 0 for r in results)
    # the relocalised poses agree with the map built before the loss
    est2, gt2 = tracked_pairs(samples[i_back:], results[i_back:])
    err = np.linalg.norm(ate.alignment.apply(est2) - gt2, axis=1)
    assert np.median(err) < 0.05


def test_paving_gives_no_wrong_pose_and_relocalises_after(camera):
    """Self-similar paving (0.30 m tiles, every joint crossing alike): a pose shifted by a
    tile would explain every point on it. The tracker may go on over the paving while its
    pose stays right, but must say poor or lost rather than give a wrong pose, and once
    the natural texture is back it relocalises against the stored keyframes, no reset."""
    region = PoorRegion("paving", 4.0, 30.0, -14.0, 14.0)
    world = make_world(WorldConfig(kind="outdoor", seed=1, texel_m=0.008, size_texels=4096,
                                   poor_regions=(region,)))
    ren = CameraRenderer(camera, world, seed=3)
    h = 1.5
    # out over the paving, a yaw turn there, and back
    wps = [Waypoint(0, (0, 0, -h)), Waypoint(1, (0, 0, -h)), Waypoint(3, (0, 0.3, -h)),
           Waypoint(4, (0, 0.3, -h)), Waypoint(14, (8, 0.3, -h)), Waypoint(15, (8, 0.3, -h)),
           Waypoint(18, (8, 0.3, -h), 1.0), Waypoint(25, (0, 0.3, -h), 1.0)]
    paved, frac = _region_share(ren, region)
    tracker = Tracker(camera, threaded_mapper=False)
    samples, results = fly(tracker, ren, wps, rate_hz=10.0, on_frame=frac)
    t = np.array([s.time_usec for s in samples]) / 1e6
    pav = np.array(paved)
    q = [r.quality for r in results]
    # the map's frame against the truth, from the frames over natural ground on the way out
    est, gt = tracked_pairs([s for s in samples if s.time_usec < 8e6],
                            [r for s, r in zip(samples, results, strict=True)
                             if s.time_usec < 8e6], 3.55)
    align = absolute_trajectory_error(est, gt).alignment
    given = [i for i, r in enumerate(results) if r.ok and t[i] >= 3.55]
    err = np.array([np.linalg.norm(align.apply(results[i].position_map[None])[0]
                                   - samples[i].pos_ned_m) for i in given])
    sigma_m = np.array([np.sqrt(np.trace(results[i].covariance[:3, :3])) for i in given])
    sigma_m *= align.scale
    # no pose given out is wrong: each within its own uncertainty, all within 2 cm (a tile
    # is 30 cm), over the paving too
    assert np.all(err < 3.0 * sigma_m + 0.005), err.max()
    assert err.max() < 0.02
    on_paving = [i for i in given if pav[i] > 0.5]
    assert len(on_paving) >= 10  # it did go on over the paving for a while
    # a view of paving only is never good, and the tracker is lost out there
    assert not any(q[i] is TrackingQuality.GOOD for i in range(len(q)) if pav[i] >= 0.99)
    first_lost = next(i for i in range(len(q)) if t[i] > 4 and q[i] is TrackingQuality.LOST)
    assert pav[first_lost] > 0.9 and TrackingQuality.POOR in q[:first_lost]
    # ... and no relocalisation there either; it comes back over the natural texture
    back = [i for i in range(first_lost, len(results)) if results[i].relocalised]
    assert back, "never relocalised"
    assert all(pav[i] < 0.9 for i in back)
    assert pav[back[0]] < 0.9 and t[back[0]] > 15.0
    assert results[-1].quality is TrackingQuality.GOOD
    assert all(r.reset_count == 0 for r in results)
    after = [i for i in given if i >= back[0]]
    assert len(after) > 0.9 * (len(results) - back[0])


def _cap_flight(duration_s, h=2.0, seed=5):
    """Long exploring flight: a lawnmower over new ground, nothing revisited for long."""
    rng = np.random.default_rng(seed)
    wps = [Waypoint(0, (0, 0, -h)), Waypoint(1, (0, 0, -h)), Waypoint(3.5, (0, 0.5, -h)),
           Waypoint(4, (0, 0.5, -h))]
    t, y, x = 4.0, 0.5, 0.0
    while t < duration_s:
        x += 8.0
        t += 15.0  # min-jerk peak speed 1.875 * 8 / 15 = 1.0 m/s
        wps.append(Waypoint(t, (x, y, -h), float(rng.uniform(-0.3, 0.3))))
        y = -y
        t += 2.0
        wps.append(Waypoint(t, (x, y, -h), float(rng.uniform(-0.3, 0.3))))
    return wps


def _check_cap(camera, renderer, duration_s, rate_hz, cap):
    cfg = TrackerConfig()
    cfg = replace(cfg, mapper=replace(cfg.mapper, max_keyframes=cap))
    tracker = Tracker(camera, cfg, threaded_mapper=False)
    samples, results = fly(tracker, renderer, _cap_flight(duration_s), rate_hz)
    after = [r for r in results if r.state is TrackerState.TRACKING]
    assert len(after) > 0.95 * len(results) - 5 * rate_hz
    assert max(r.n_keyframes for r in results) <= cap
    assert tracker.mapper.stats["keyframes_dropped"] >= 3 * cap
    n_pts = np.array([r.n_map_points for r in after])
    assert n_pts.max() <= 300 * cap
    third = len(after) // 3
    # the map stays flat (what bounds per-frame cost and memory; those two are bench figures)
    assert np.median(n_pts[-third:]) < 1.5 * np.median(n_pts[third:2 * third])
    est, gt = tracked_pairs(samples, results, 3.55)
    return tracker, est, gt


def test_keyframe_cap_holds_and_map_stays_flat(camera, outdoor_renderer):
    _check_cap(camera, outdoor_renderer, 30.0, 10.0, cap=4)


def test_keyframe_cap_over_a_5_minute_flight(camera, outdoor_renderer):
    _check_cap(camera, outdoor_renderer, 300.0, 20.0, cap=12)


def test_tracking_never_waits_for_the_mapper(camera, outdoor_renderer, monkeypatch):
    slow = 0.4
    real = Mapper._process

    def slow_process(self, req, epoch):
        time.sleep(slow)
        real(self, req, epoch)

    monkeypatch.setattr(Mapper, "_process", slow_process)
    tracker = Tracker(camera, threaded_mapper=True)
    busy_times, offered = [], []

    def rec(s, r):
        if tracker.mapper.busy:
            busy_times.append(r.processing_time_s)
        offered.append(r.keyframe_requested)

    wps = [Waypoint(0, (0, 0, -2.0)), Waypoint(1, (0, 0, -2.0)), Waypoint(3.5, (0, 0.5, -2.0)),
           Waypoint(4, (0, 0.5, -2.0)), Waypoint(9, (2.5, 0.5, -2.0))]
    try:
        samples, results = fly(tracker, outdoor_renderer, wps, on_frame=rec)
    finally:
        tracker.close()
    assert len(busy_times) > 20  # many frames were tracked while the mapper worked
    assert max(busy_times) < slow / 2
    assert all(r.quality is not TrackingQuality.LOST for r in results[75:])
    assert sum(offered) >= 1 and tracker.mapper.stats["keyframes_added"] >= 3


def test_reset_and_reinitialise(camera, outdoor_renderer):
    tracker = Tracker(camera, threaded_mapper=False)
    wps = [Waypoint(0, (0, 0, -2.0)), Waypoint(1, (0, 0, -2.0)), Waypoint(3.5, (0, 0.5, -2.0)),
           Waypoint(4.5, (0, 0.5, -2.0))]
    _, results = fly(tracker, outdoor_renderer, wps)
    assert results[-1].quality is TrackingQuality.GOOD and results[-1].reset_count == 0
    tracker.reset()
    img = outdoor_renderer.render(np.array([0.0, 0.5, -2.0]), np.array([1.0, 0, 0, 0]))
    r = tracker.process(img, 5_000_000)
    assert r.state is TrackerState.NOT_INITIALISED and r.quality is TrackingQuality.LOST
    assert r.reset_count == 1 and r.n_keyframes == 0 and r.n_map_points == 0
    assert np.isnan(r.position_map).all()
    _, results = fly(tracker, outdoor_renderer, wps)
    assert results[-1].quality is TrackingQuality.GOOD and results[-1].reset_count == 1


def test_initialisation_needs_motion_and_frames_must_match(camera, outdoor_renderer):
    tracker = Tracker(camera, threaded_mapper=False)
    assert not tracker.finish_initialisation().success
    tracker.start_initialisation()
    img = outdoor_renderer.render(np.array([0.0, 0.0, -2.0]), np.array([1.0, 0, 0, 0]))
    for i in range(5):
        tracker.process(img, i * 50_000)
    res = tracker.finish_initialisation()
    assert not res.success and "sideways" in res.message
    with pytest.raises(ValueError, match="does not match"):
        tracker.process(np.zeros((240, 376), np.uint8), 0)
    with pytest.raises(ValueError, match="uint8"):
        tracker.process(np.zeros((480, 752), np.float32), 0)


def test_relocaliser_is_rotation_invariant(camera, outdoor_renderer):
    tracker = Tracker(camera, threaded_mapper=False)
    wps = [Waypoint(0, (0, 0, -2.0)), Waypoint(1, (0, 0, -2.0)), Waypoint(3.5, (0, 0.5, -2.0)),
           Waypoint(4, (0, 0.5, -2.0)), Waypoint(7, (1.0, 0.5, -2.0))]
    samples, results = fly(tracker, outdoor_renderer, wps)
    est, gt = tracked_pairs(samples, results, 3.55)
    align = absolute_trajectory_error(est, gt).alignment
    snap = tracker.mapper.snapshot
    for yaw in (0.0, 1.3, -2.5):
        q = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
        pos = np.array([0.5, 0.3, -2.1])
        img = outdoor_renderer.render(pos, q)
        found = tracker.relocaliser.relocalise(img, snap)
        assert found is not None, yaw
        centre = align.apply(found.pose.centre[None])[0]
        assert np.linalg.norm(centre - pos) < 0.03
        r_est = align.rotation @ found.pose.rotation.T
        r_true = quat_to_rot(q) @ R_BODY_CAM
        assert np.degrees(np.linalg.norm(matrix_to_rotvec(r_true.T @ r_est))) < 1.0
        assert np.all(np.linalg.eigvalsh(found.covariance) > 0)
    # a view of ground the map never saw is refused rather than guessed
    far = outdoor_renderer.render(np.array([9.0, -7.0, -2.0]), np.array([1.0, 0, 0, 0]))
    assert tracker.relocaliser.relocalise(far, snap) is None


def _roll_burst_flight(renderer, tracker, prior: bool):
    """GIVEN a map made by a 0.3 m climb from 1.4 m over the outdoor texture, hovering
    WHEN the vehicle rolls 35 degrees and back within 0.6 s (a push answered hard), at
    10 Hz frames THEN the tracker's results per burst frame; ``prior``: each frame gets
    the true camera orientation in the map frame (what the companion derives from the
    autopilot's attitude)."""
    def q_roll(deg):
        a = math.radians(deg) / 2
        return np.array([math.cos(a), math.sin(a), 0.0, 0.0])

    t = 0
    frames = [(np.array([0.0, 0.0, -1.4 - 0.03 * k]), q_roll(0)) for k in range(11)]
    frames += [(np.array([0.0, 0.0, -1.7]), q_roll(0))] * 5
    burst = [10, 25, 35, 25, 10, 0, 0, 0]
    frames += [(np.array([0.0, 0.0, -1.7]), q_roll(d)) for d in burst]
    r_ned_map = quat_to_rot(frames[0][1]) @ R_BODY_CAM
    out = []
    tracker.start_initialisation()
    for k, (pos, q) in enumerate(frames):
        img = renderer.render(pos, q)
        r_map_cam = r_ned_map.T @ quat_to_rot(q) @ R_BODY_CAM
        r = tracker.process(img, t, r_map_cam if prior else None)
        if k == 10:
            assert tracker.finish_initialisation().success
        if k >= len(frames) - len(burst):
            out.append(r)
        t += 100_000
    return out


def test_an_attitude_prior_keeps_tracking_through_a_hard_roll(camera, outdoor_renderer):
    with_prior = _roll_burst_flight(outdoor_renderer, Tracker(camera, threaded_mapper=False,
                                                              seed=1), prior=True)
    assert all(r.quality is TrackingQuality.GOOD for r in with_prior), [
        r.quality for r in with_prior]
    assert np.linalg.norm(with_prior[-1].position_map - with_prior[0].position_map) < 0.05
    # the same frames with the constant-velocity model alone: the search starts 15 degrees
    # off at the onset and the reversal, and the tracker loses the map or locks onto a wrong
    # pose (held "good" but off by more than the bound above)
    without = _roll_burst_flight(outdoor_renderer, Tracker(camera, threaded_mapper=False,
                                                           seed=1), prior=False)
    assert (any(r.quality is not TrackingQuality.GOOD or r.state is not TrackerState.TRACKING
                for r in without)
            or np.linalg.norm(without[-1].position_map - without[0].position_map) >= 0.05)
