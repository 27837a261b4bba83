"""Pure companion cores: map-to-NED alignment, the VSLAM init procedure, the navigator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.alignment import MapAlignment, fit_ground_plane, quat_to_rot
from companion.init_procedure import InitAction, InitParams, InitPhase, InitProcedure
from companion.navigator import Navigator, Waypoint
from vision.camera import R_BODY_CAM

NAN = float("nan")


def _yaw_q(yaw_rad):
    return (math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2))


@pytest.mark.parametrize("yaw_deg", [0.0, 37.0, 90.0, -150.0])
def test_a_push_north_maps_to_plus_x_in_ned(yaw_deg):
    # GIVEN the map fixed at the first keyframe of a level vehicle with some heading
    q = _yaw_q(math.radians(yaw_deg))
    al = MapAlignment.at_first_keyframe(q, (1.0, 2.0, -1.5))
    # WHEN the camera moves 0.1 m north (in the map: the camera frame of that keyframe)
    r_ned_cam = quat_to_rot(q) @ R_BODY_CAM
    p_map = r_ned_cam.T @ np.array([0.1, 0.0, 0.0]) * 0.5  # scale 0.5 map units per metre
    # THEN the NED position moves +x by 0.1 m from the origin
    pos = al.position_ned(p_map, 0.5)
    assert pos == pytest.approx([1.1, 2.0, -1.5], abs=1e-12)


def test_height_above_ground_and_covariance():
    al = MapAlignment.at_first_keyframe((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, -1.0))
    # ground points 2 map units below the first view (camera z = down for a level vehicle)
    pts = np.column_stack([np.linspace(-1, 1, 20), np.zeros(20), np.full(20, 2.0)])
    assert al.height_above_ground_map(np.zeros(3), pts) == pytest.approx(2.0)
    assert al.height_above_ground_map(np.array([0, 0, -0.5]), pts) == pytest.approx(2.5)
    assert math.isnan(al.height_above_ground_map(np.zeros(3), pts[:5]))
    c = al.covariance_ned(np.eye(6) * 1e-4, np.array([0.0, 0.0, -1.0]), 0.5, 0.01)
    assert np.all(np.linalg.eigvalsh(c) > 0)
    assert c[2, 2] > c[0, 0]  # the scale's uncertainty acts along the offset (vertical)


def test_init_streams_then_climbs_then_finishes():
    p = InitParams(climb_m=0.3, stream_s=0.3, settle_band_m=0.03, settle_s=0.3)
    init = InitProcedure(p)
    assert init.start(0, 1.4)
    steps = [init.update(t, 1.4) for t in range(0, 400_000, 100_000)]
    assert steps[0].action is InitAction.NONE
    assert any(s.action is InitAction.REQUEST_OFFBOARD for s in steps)
    assert steps[-1].action is InitAction.START and steps[-1].height_sp_up_m == pytest.approx(1.7)
    assert init.phase is InitPhase.CLIMB
    # not settled yet
    assert init.update(500_000, 1.5).action is InitAction.NONE
    acts = [init.update(t, 1.69).action for t in range(600_000, 1_100_000, 100_000)]
    assert acts[-1] is InitAction.FINISH
    init.finished(1_000_000, True, "")
    assert init.phase is InitPhase.DONE and not init.active
    assert init.update(1_100_000, 1.7).height_sp_up_m == pytest.approx(1.4)


@pytest.mark.parametrize("height_m, asked_m, climb_m", [
    (1.4, math.nan, 1.0),    # the paper's indoor height: the 1.0 m floor
    (3.3, math.nan, 1.0),    # outdoor: still the floor
    (6.0, math.nan, 1.2),    # higher: the same parallax, 20 % of the height
    (3.3, 0.4, 0.4),         # a climb the ground asks for is flown as asked
])
def test_init_climb_keeps_the_parallax_of_the_two_views(height_m, asked_m, climb_m):
    init = InitProcedure(InitParams(stream_s=0.0))
    assert init.start(0, height_m, asked_m)
    step = init.update(100, height_m)
    assert step.action is InitAction.START
    assert step.height_sp_up_m == pytest.approx(height_m + climb_m)


def test_init_retries_then_fails():
    init = InitProcedure(InitParams(attempts=2, stream_s=0.0, settle_s=0.0))
    assert init.start(0, 1.0)
    assert not init.start(0, 1.0)  # already running
    assert init.update(100, 1.0).action is InitAction.START
    assert init.update(200, 2.0).action is InitAction.FINISH  # the 1.0 m climb done
    init.finished(200, False, "no geometry")
    assert init.phase is InitPhase.STREAM and init.attempt == 2
    assert init.update(300, 1.0).action is InitAction.START
    assert init.update(400, 2.0).action is InitAction.FINISH
    init.finished(400, False, "no geometry")
    assert init.phase is InitPhase.FAILED and "2 attempts" in init.message


@pytest.mark.parametrize("climb_m, off_m, done", [
    (1.0, 0.09, True),    # 10 % of a 1.0 m climb: over
    (1.0, 0.11, False),   # beyond it: still climbing
    (0.2, 0.025, True),   # a short climb keeps the 3 cm floor
    (0.2, 0.035, False),
])
def test_init_climb_is_over_within_a_band_relative_to_the_climb(climb_m, off_m, done):
    # GIVEN a climb held at a height off its target by off_m (turbulence, a biased loop)
    init = InitProcedure(InitParams(climb_m=climb_m, climb_per_height=0.0, stream_s=0.0,
                                    settle_s=0.3, timeout_s=60.0))
    assert init.start(0, 1.4)
    assert init.update(100, 1.4).action is InitAction.START
    # WHEN it holds there for a second THEN the second view is taken only within the band
    acts = [init.update(t, 1.4 + climb_m - off_m).action for t in range(200_000, 1_300_000,
                                                                           100_000)]
    assert (InitAction.FINISH in acts) is done
    assert init.settle_band_m == pytest.approx(max(0.03, 0.1 * climb_m))


def test_a_climb_given_up_is_said_and_retried_from_the_hover_height():
    # GIVEN a climb that never gets within its band (a held downdraft, a weak vehicle)
    init = InitProcedure(InitParams(climb_m=1.0, climb_per_height=0.0, stream_s=0.0,
                                    timeout_s=2.0, attempts=2))
    assert init.start(0, 3.3)
    assert init.update(100, 3.3).action is InitAction.START
    # WHEN it stays 0.3 m short past the timeout
    steps = [init.update(t, 4.0) for t in range(100_000, 2_300_000, 100_000)]
    # THEN exactly one step says the attempt was given up and why, and the next begins
    said = [s.text for s in steps if s.text]
    assert said == ["attempt 1 failed (the climb did not complete); retrying"]
    assert init.phase is InitPhase.STREAM and init.attempt == 2
    assert steps[-1].height_sp_up_m == pytest.approx(3.3)  # back to the hover height first


def test_init_refuses_without_height():
    init = InitProcedure()
    assert not init.start(0, NAN) and "height" in init.message


def test_navigator_flies_waypoints_with_holds_then_holds_the_last():
    nav = Navigator(acceptance_m=0.1)
    wps = [Waypoint((1.0, 0.0, -1.4), 0.5), Waypoint((1.0, 1.0, -1.4), 0.0)]
    nav.upload(wps)
    assert nav.start() != ""  # not streaming yet
    nav.hold((0.0, 0.0, -1.4))
    assert nav.start() == ""
    assert nav.update(0.05, (0.0, 0.0, -1.4)).pos_ned_m == (1.0, 0.0, -1.4)
    for _ in range(9):  # at the first waypoint, held 0.45 s: not yet reached
        nav.update(0.05, (1.0, 0.0, -1.4))
    assert nav.reached == []
    nav.update(0.05, (1.0, 0.0, -1.4))
    assert nav.reached == [0]
    assert nav.update(0.05, (1.0, 0.5, -1.4)).pos_ned_m == (1.0, 1.0, -1.4)
    nav.update(0.05, (1.0, 1.0, -1.4))
    assert nav.reached == [0, 1] and not nav.active
    assert nav.update(0.05, (1.0, 1.0, -1.4)).pos_ned_m == (1.0, 1.0, -1.4)
    nav.stop()
    assert nav.update(0.05, (1.0, 1.0, -1.4)) is None


@pytest.mark.parametrize("bad", [(NAN, 0.0, -1.0), (0.0, 0.0, 2e4)])
def test_waypoint_rejects_bad_positions(bad):
    with pytest.raises(ValueError, match="waypoint"):
        Waypoint(bad)


def _tilted_ground(tilt_deg: float, depth: float, n_side: int = 12, seed: int = 3,
                   outliers: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Map points on a plane tilted ``tilt_deg`` about the map's x axis, ``depth`` below the
    origin along its normal, plus ``outliers`` points 0.5 map units above it (boxes).
    Returns (points (N, 3), the plane's unit normal pointing down)."""
    rng = np.random.default_rng(seed)
    a = math.radians(tilt_deg)
    n = np.array([0.0, -math.sin(a), math.cos(a)])       # map z is down for a level camera
    u = np.array([1.0, 0.0, 0.0])
    v = np.cross(n, u)
    g = np.linspace(-2.0, 2.0, n_side)
    uu, vv = np.meshgrid(g, g)
    pts = depth * n + uu.reshape(-1, 1) * u + vv.reshape(-1, 1) * v
    pts = pts + rng.normal(0.0, 1e-3, pts.shape) * n
    if outliers:
        k = rng.choice(len(pts), outliers, replace=False)
        pts[k] -= 0.5 * n
    return pts, n


@pytest.mark.parametrize("tilt_deg", [0.0, 3.0, 10.0])
def test_height_above_ground_is_the_distance_to_the_fitted_plane_wherever_the_camera_is(
        tilt_deg):
    """GIVEN a ground plane tilted against the map's vertical (an alignment error) with
    boxes on it WHEN the camera moves sideways THEN h_v is its distance to the plane
    (within 3 mm of 2 map units), not the depth along the map's vertical, which would change
    by the sideways move times tan(tilt)."""
    al = MapAlignment.at_first_keyframe((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, -1.0))
    pts, n = _tilted_ground(tilt_deg, 2.0, outliers=14)
    for side in (0.0, 0.5, -0.8):
        cam = np.array([0.0, side, 0.0])
        expect = 2.0 - n @ cam
        assert al.height_above_ground_map(cam, pts) == pytest.approx(expect, abs=3e-3)


def test_the_ground_plane_is_none_for_a_wall_or_a_line():
    down = np.array([0.0, 0.0, 1.0])
    wall = np.column_stack([np.full(50, 1.0), np.linspace(-1, 1, 50),
                            np.tile(np.linspace(0.5, 2.0, 10), 5)])
    assert fit_ground_plane(wall, down) is None
    line = np.column_stack([np.linspace(-1, 1, 20), np.zeros(20), np.full(20, 2.0)])
    assert fit_ground_plane(line, down) is None
    pts, n = _tilted_ground(5.0, 1.5)
    plane = fit_ground_plane(pts, down)
    assert plane is not None
    assert plane.normal == pytest.approx(n, abs=1e-3)
    assert plane.offset_map == pytest.approx(1.5, abs=1e-3)
    assert plane.sigma_map == pytest.approx(1e-3, rel=0.3)  # the points' 1 mm scatter
