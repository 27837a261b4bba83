"""The mapper in its own thread (the default of `python -m vision.run` and of the companion).

Issue 12, item 1: with ``--mapping thread`` the offline runner hung for ever at the
initialisation. The tracker finishes the init in the middle of a frame (automatic init), so
``Mapper.initialise`` ran its bundle adjustment in the tracker's own thread, and the
adjustment's yield waited for the tracker to finish the frame: the thread waited for itself.

GIVEN a rendered image folder (the sim's camera renderer over a scripted flight)
WHEN `python -m vision.run` tracks it with the default mapping thread, in a subprocess
THEN it finishes well within a generous timeout (a hang is the failure) and writes a
     TUM trajectory: every frame after the init tracked, following the true path.

The in-process tests pin the mapper's side of it: the initial map built inside a tracked
frame does not wait for its own thread, a failing keyframe step does not kill the worker
(which would leave the mapper busy for ever and close() blocked), and a request the worker
starts only after a reset is not put into the new map.
"""

from __future__ import annotations

import os
import queue
import re
import signal
import subprocess
import sys
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

import vision.mapper
from sim.camera import Waypoint, scripted_flight
from vision.evaluation import absolute_trajectory_error, associate, read_tum
from vision.geometry import Pose
from vision.initialiser import initialise_two_view
from vision.mapper import KeyframeRequest, Mapper

from .photo_sequence import write_sequence

REPO = Path(__file__).resolve().parents[2]
CALIB = REPO / "cameras" / "downward_fov150.json"
# a hover, a sideways move (the init's parallax) and a diagonal leg with a yaw
WPS = [Waypoint(0, (0, 0, -2.0)), Waypoint(0.5, (0, 0, -2.0)), Waypoint(3.0, (0, 0.6, -2.0)),
       Waypoint(4.5, (0.8, 0.6, -2.1), 0.3)]
T0_NS = 1_403_636_579_763_555_584
HANG_TIMEOUT_S = 120.0  # only detects a hang: the run takes a few seconds
SUMMARY = re.compile(r"frames (\d+)  tracked (\d+)  lost (\d+)  initialising (\d+)")


@pytest.fixture
def image_dir(tmp_path, outdoor_renderer):
    """(folder of <t_ns>.png frames, the flight's samples)."""
    samples = scripted_flight(WPS, 20.0)
    d = tmp_path / "cam0"
    d.mkdir()
    for s in samples:
        img = outdoor_renderer.render(s.pos_ned_m, s.q_wxyz)
        assert cv2.imwrite(str(d / f"{T0_NS + s.time_usec * 1000}.png"), img)
    return d, samples


def _run_vision(args: list[str]) -> subprocess.CompletedProcess[str]:
    """`python -m vision.run ARGS` from the repository root; on a hang, its threads' stacks
    (faulthandler on SIGABRT) are in the failure message."""
    env = {**os.environ, "PYTHONFAULTHANDLER": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "vision.run", *args], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate(timeout=HANG_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGABRT)  # faulthandler dumps every thread's stack
        try:
            out, err = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
        pytest.fail(f"python -m vision.run {' '.join(args)} hung (no exit within "
                    f"{HANG_TIMEOUT_S:g} s):\n{err[-4000:]}")
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def test_run_with_the_mapping_thread_finishes_and_writes_the_trajectory(tmp_path, image_dir):
    d, samples = image_dir
    out = tmp_path / "traj.tum"
    # no --mapping: the default is the thread
    res = _run_vision(["--images", str(d), "--calib", str(CALIB), "--out", str(out)])
    assert res.returncode == 0, res.stderr
    m = SUMMARY.search(res.stdout)
    assert m, res.stdout
    n, tracked, lost, initialising = (int(g) for g in m.groups())
    assert n == len(samples)
    # the init finished (after the sideways move), and from there on the frames are tracked
    assert 0 < initialising < n / 2, res.stdout
    assert tracked >= 0.95 * (n - initialising) and tracked + lost + initialising == n, (
        res.stdout)
    t, p, q = read_tum(out)
    assert len(t) == tracked
    assert np.all(np.diff(t) > 0) and np.isfinite(p).all()
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
    t_true = np.array([T0_NS / 1e9 + s.time_usec / 1e6 for s in samples])
    i, j = associate(t, t_true, max_dt_s=1e-3)
    assert len(i) == len(t)  # every line is one of the frames
    gt = np.array([samples[k].pos_ned_m for k in j])
    ate = absolute_trajectory_error(p[i], gt)  # similarity-aligned (monocular scale)
    assert ate.rmse < 0.01 * np.linalg.norm(gt[-1] - gt[0]), ate


def _two_views(renderer, camera):
    """Key frame requests and the two-view points of a sideways move of 0.4 m at 2 m."""
    a = renderer.render(np.array([0.0, 0.0, -2.0]), np.array([1.0, 0, 0, 0]))
    b = renderer.render(np.array([0.0, 0.4, -2.0]), np.array([1.0, 0, 0, 0]))
    pts = cv2.goodFeaturesToTrack(a, 300, 0.01, 12).reshape(-1, 2)
    p1, st, _ = cv2.calcOpticalFlowPyrLK(a, b, pts.astype(np.float32), None, winSize=(21, 21),
                                         maxLevel=4)
    ok = st.ravel() == 1
    pts, p1 = pts[ok].astype(np.float64), p1.reshape(-1, 2)[ok].astype(np.float64)
    res = initialise_two_view(camera.unproject(pts), camera.unproject(p1), camera.focal_px())
    assert res is not None
    none = (np.zeros(0, np.int64), np.zeros((0, 2)))
    return (KeyframeRequest(a, Pose.identity(), 0, *none),
            KeyframeRequest(b, res.pose_2_1, 1_000_000, *none),
            res.points_1, pts[res.index], p1[res.index])


def test_initialise_inside_a_tracked_frame_does_not_wait_for_itself(camera, outdoor_renderer,
                                                                     monkeypatch):
    """GIVEN a threaded mapper and a tracker in the middle of a frame (tracking_started)
    WHEN the tracker's thread builds the initial map (its bundle adjustment yields)
    THEN it returns with the map: the yield never waits for the calling thread."""
    first, second, x, px1, px2 = _two_views(outdoor_renderer, camera)
    yields = []
    real = vision.mapper.bundle_adjust

    def counting(prob, **kw):
        inner = kw.pop("should_yield")

        def should_yield():
            yields.append(threading.get_ident())
            inner()

        return real(prob, should_yield=should_yield, **kw)

    monkeypatch.setattr(vision.mapper, "bundle_adjust", counting)
    mapper = Mapper(camera, threaded=True)
    out = []
    try:
        def tracker_frame():
            mapper.tracking_started()
            try:
                out.append(mapper.initialise(first, second, x, px1, px2))
            finally:
                mapper.tracking_finished()

        th = threading.Thread(target=tracker_frame, daemon=True)
        th.start()
        th.join(HANG_TIMEOUT_S)
        assert not th.is_alive(), "Mapper.initialise waited for its own thread"
    finally:
        mapper.close()
    (snap, ids), = out
    assert yields and set(yields) == {th.ident}  # it did yield, in the caller's thread
    assert len(snap.keyframes) == 2 and (ids >= 0).sum() >= 20


def test_the_worker_survives_a_failing_step_and_close_never_blocks(camera, outdoor_renderer,
                                                                    monkeypatch, capsys):
    """GIVEN a threaded mapper whose keyframe step raises
    WHEN a keyframe is submitted, then another, then the mapper is closed
    THEN the worker reports the error and stays alive (the mapper becomes idle again, the
         next keyframe is taken), and close() returns."""
    def broken(self, req, epoch):
        raise np.linalg.LinAlgError("singular")

    monkeypatch.setattr(Mapper, "_process", broken)
    mapper = Mapper(camera, threaded=True)
    img = outdoor_renderer.render(np.array([0.0, 0.0, -2.0]), np.array([1.0, 0, 0, 0]))
    req = KeyframeRequest(img, Pose.identity(), 0, np.zeros(0, np.int64), np.zeros((0, 2)))
    try:
        for k in (1, 2):
            assert mapper.submit(req)
            assert mapper.wait_idle(HANG_TIMEOUT_S)
            assert mapper.stats["errors"] == k
        assert isinstance(mapper.last_error, np.linalg.LinAlgError)
    finally:
        mapper.close()
    assert "LinAlgError" in capsys.readouterr().err
    assert not mapper.submit(req)  # closed: refused, nothing queued


class _StarvedWorkerQueue(queue.Queue):
    """A queue whose consumer, having taken a request, is not scheduled again until
    ``resume`` is set (the mapping thread starved by the OS: it runs at nice 10)."""

    resume = threading.Event()

    def get(self, block: bool = True, timeout: float | None = None):
        item = super().get(block, timeout)
        if item is not None:
            self.resume.wait(HANG_TIMEOUT_S)
        return item


def test_a_request_from_before_a_reset_is_not_put_into_the_new_map(camera, outdoor_renderer,
                                                                    monkeypatch):
    """GIVEN a threaded mapper with a map, and a keyframe submitted from that map
    WHEN the map is reset and a new one initialised before the worker starts on it
    THEN the stale keyframe (point ids of the old map) is dropped, not put into the new one."""
    first, second, x, px1, px2 = _two_views(outdoor_renderer, camera)
    _StarvedWorkerQueue.resume.clear()
    with monkeypatch.context() as mp:
        mp.setattr(vision.mapper.queue, "Queue", _StarvedWorkerQueue)
        mapper = Mapper(camera, threaded=True)
    try:
        snap, ids = mapper.initialise(first, second, x, px1, px2)
        alive = ids >= 0
        stale = KeyframeRequest(second.image, second.pose, 2_000_000, ids[alive], px2[alive])
        assert mapper.submit(stale)
        new, _ = mapper.initialise(first, second, x, px1, px2)
        assert new.epoch > snap.epoch
        _StarvedWorkerQueue.resume.set()
        assert mapper.wait_idle(HANG_TIMEOUT_S)
        assert len(mapper.snapshot.keyframes) == 2 and mapper.stats["keyframes_added"] == 4
    finally:
        _StarvedWorkerQueue.resume.set()
        mapper.close()


def test_thread_mode_keeps_its_map_over_real_ground_photographs(tmp_path):
    """GIVEN the issue's kind of sequence: 600 frames at 20 Hz, 752 x 480 pinhole, the
    camera 1.5 m over real ground photographs, a 10 m path, ns-named PNGs (names from 10 to
    11 digits)
    WHEN `python -m vision.run` tracks it with the default mapping thread
    THEN it tracks (nearly) every frame after the init and follows the path. (Read from
    disk, the frames came faster than the mapper thread could add keyframes: 212 of the 600
    frames were tracked, lost from frame 181 on. Paced by the recording, 594 here; the
    bound leaves room for a loaded machine, whose mapper thread gets less of the core.)"""
    d = tmp_path / "cam0"
    truth, t_true = write_sequence(d, frames=600, path_m=10.0, t0_ns=7_000_000_000)
    out = tmp_path / "traj.tum"
    r = _run_vision(["--images", str(d), "--calib", str(tmp_path / "calib.json"),
                     "--out", str(out)])
    assert r.returncode == 0, r.stderr[-3000:]
    n, tracked, lost, _ = (int(g) for g in SUMMARY.search(r.stdout).groups())
    assert n == 600 and tracked >= 0.9 * n
    t, p, _ = read_tum(out)
    i, j = associate(t, t_true, max_dt_s=1e-3)
    assert len(i) == len(t)
    path_m = float(np.sum(np.linalg.norm(np.diff(truth, axis=0), axis=1)))
    assert absolute_trajectory_error(p[i], truth[j]).rmse < 0.005 * path_m
