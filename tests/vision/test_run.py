"""The offline runner on rendered image folders and videos."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from sim.camera import Waypoint, scripted_flight
from vision.evaluation import absolute_trajectory_error, associate, read_tum
from vision.run import iter_image_dir, main

WPS = [Waypoint(0, (0, 0, -2.0)), Waypoint(0.5, (0, 0, -2.0)), Waypoint(3.0, (0, 0.6, -2.0)),
       Waypoint(4.5, (0.8, 0.6, -2.1), 0.3)]


@pytest.fixture
def rendered(outdoor_renderer):
    samples = scripted_flight(WPS, 20.0)
    frames = [outdoor_renderer.render(s.pos_ned_m, s.q_wxyz) for s in samples]
    return samples, frames


@pytest.mark.parametrize("t0_ns", [
    1_403_636_579_763_555_584,  # EuRoC-style: every name has 19 digits
    0,  # names from "0.png" on: their digit counts change, name order is not time order
])
def test_image_folder_to_tum(tmp_path, rendered, capsys, t0_ns):
    samples, frames = rendered
    d = tmp_path / "cam0"
    d.mkdir()
    for s, img in zip(samples, frames, strict=True):
        cv2.imwrite(str(d / f"{t0_ns + s.time_usec * 1000}.png"), img)
    out = tmp_path / "traj.tum"
    cal = "cameras/downward_fov150.json"
    assert main(["--images", str(d), "--calib", cal, "--out", str(out),
                 "--mapping", "inline"]) == 0
    text = capsys.readouterr().out
    assert f"frames {len(samples)}" in text and "lost 0" in text and "ms/frame" in text
    t, p, q = read_tum(out)
    tracked = int(text.split("tracked ")[1].split()[0])
    assert len(t) == tracked > 0.6 * len(samples)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
    t_true = np.array([t0_ns / 1e9 + s.time_usec / 1e6 for s in samples])
    i, j = associate(t, t_true, max_dt_s=1e-3)
    assert len(i) == len(t)
    gt = np.array([samples[k].pos_ned_m for k in j])
    ate = absolute_trajectory_error(p[i], gt)
    assert ate.rmse < 0.01 * np.linalg.norm(gt[-1] - gt[0])


def test_video_to_tum(tmp_path, rendered, capsys):
    _, frames = rendered
    path = tmp_path / "flight.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 20.0, (752, 480), False)
    assert vw.isOpened()
    for img in frames:
        vw.write(img)
    vw.release()
    out = tmp_path / "v.tum"
    assert main(["--video", str(path), "--fps", "20", "--calib", "cameras/downward_fov150.json",
                 "--out", str(out), "--mapping", "inline"]) == 0
    t, _, _ = read_tum(out)
    assert len(t) > 0.6 * len(frames)
    np.testing.assert_allclose(np.diff(t), 0.05, atol=1e-6)
    assert "frames" in capsys.readouterr().out


def test_bad_inputs(tmp_path, capsys):
    bad = tmp_path / "cal.json"
    bad.write_text(json.dumps({"width": 752}))
    d = tmp_path / "imgs"
    d.mkdir()
    cv2.imwrite(str(d / "100.png"), np.zeros((240, 320), np.uint8))
    assert main(["--images", str(d), "--calib", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "cal.json" in capsys.readouterr().err
    assert main(["--images", str(d), "--calib", "cameras/downward_fov150.json",
                 "--out", str(tmp_path / "o")]) == 2
    assert "calibration is 752 x 480" in capsys.readouterr().err
    cv2.imwrite(str(d / "frame.png"), np.zeros((480, 752), np.uint8))
    with pytest.raises(SystemExit, match="integer timestamp"):
        main(["--images", str(d), "--calib", "cameras/downward_fov150.json",
              "--out", str(tmp_path / "o")])
    with pytest.raises(SystemExit):
        main(["--video", str(tmp_path / "none.avi"), "--calib", "cameras/downward_fov150.json",
              "--out", str(tmp_path / "o")])


def test_images_come_in_time_order_not_name_order(tmp_path):
    # GIVEN frames whose ns names have 9, 10 and 11 digits
    stamps_ns = [900_000_000, 950_000_000, 1_000_000_000, 9_950_000_000, 10_000_000_000]
    for k, t in enumerate(reversed(stamps_ns)):
        cv2.imwrite(str(tmp_path / f"{t}.png"), np.full((8, 8), k, np.uint8))
    # WHEN the folder is read THEN the frames come by their stamps, each with its image
    got = list(iter_image_dir(tmp_path))
    assert [t for t, _ in got] == [t // 1000 for t in stamps_ns]
    assert [int(img[0, 0]) for _, img in got] == [4, 3, 2, 1, 0]


def test_two_images_with_one_timestamp_are_refused_naming_both(tmp_path):
    cv2.imwrite(str(tmp_path / "42.png"), np.zeros((8, 8), np.uint8))
    cv2.imwrite(str(tmp_path / "0042.png"), np.zeros((8, 8), np.uint8))
    with pytest.raises(SystemExit,
                       match=r"0042\.png and 42\.png: two images with the timestamp 42"):
        list(iter_image_dir(tmp_path))
