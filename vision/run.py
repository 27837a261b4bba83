"""Offline runner: track an image folder or a video, write the camera trajectory (TUM).

::

    python -m vision.run --images DIR --calib CALIB.json --out traj.tum
    python -m vision.run --video FILE --fps 20 --calib CALIB.json --out traj.tum

Images are read in time order; each file name (without extension) is an integer
timestamp in nanoseconds, as in EuRoC (``1403636579763555584.png``), and the order is
the stamps' (names of different lengths sort by value). Video frames are stamped
``index / fps``. Frames must match the calibration's size (colour is converted to grey).
Initialisation is automatic: it starts at ``--start-frame`` and finishes once the features
have moved ``--init-flow-px`` and the two-view geometry is well conditioned. One TUM line
(``t tx ty tz qx qy qz qw``, camera pose in the map frame, t in seconds) is written per
tracked frame (quality good or poor). The summary printed at the end gives the frames
tracked, lost and the mean tracking time per frame.

``--mapping thread`` runs the mapper in its own thread, as in flight. In flight the camera's
frame period leaves the mapper the time between frames; read from disk, frames come as fast
as the tracker takes them, and a mapper that only works between frames would be starved:
no keyframe would be added and the camera would fly off its map. So while the mapper is
busy, the runner gives it what the recording gives: it feeds the next frame no sooner than
the recording's interval after this one began (never waiting when the mapper is idle, so
the run is at most as long as the recording). ``--mapping inline`` maps in the tracker's
thread: slower per frame, and repeatable to the bit.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from vision.camera import CalibrationError, CameraModel
from vision.evaluation import write_tum
from vision.tracker import Tracker, TrackerConfig, TrackerState, TrackingQuality

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".pgm", ".bmp", ".tif", ".tiff")


def iter_image_dir(folder: Path) -> Iterator[tuple[int, np.ndarray]]:
    """(time_usec, grey image) for the images of ``folder`` in time order: each file is
    named by its timestamp [ns] (``<t_ns>.<ext>``), and the order is the stamps', not the
    names' (``9000000000.png`` comes before ``10000000000.png``). Two files with one
    stamp (``0042.png`` and ``42.png``) are an error naming both."""
    files = [p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES]
    if not files:
        raise SystemExit(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)})")
    by_stamp: dict[int, Path] = {}
    for p in sorted(files):
        try:
            t_ns = int(p.stem)
        except ValueError:
            raise SystemExit(f"{p}: file name is not an integer timestamp in ns") from None
        if t_ns in by_stamp:
            raise SystemExit(f"{by_stamp[t_ns]} and {p.name}: two images with the timestamp "
                             f"{t_ns} ns")
        by_stamp[t_ns] = p
    stamps = sorted(by_stamp)
    files = [by_stamp[t] for t in stamps]
    for p, t_ns in zip(files, stamps, strict=True):
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise SystemExit(f"{p}: cannot read image")
        yield t_ns // 1000, img


def iter_video(path: Path, fps: float) -> Iterator[tuple[int, np.ndarray]]:
    """(time_usec, grey image) for the frames of a video at ``fps``."""
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise SystemExit(f"{path}: cannot open video")
    i = 0
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            grey = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
            yield int(round(i * 1e6 / fps)), grey
            i += 1
    finally:
        cap.release()
    if i == 0:
        raise SystemExit(f"{path}: no frames")


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the exit code."""
    ap = argparse.ArgumentParser(prog="python -m vision.run", description=__doc__.split("\n")[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--images", type=Path, help="folder of images named <t_ns>.<ext>")
    src.add_argument("--video", type=Path, help="video file")
    ap.add_argument("--fps", type=float, help="video frame rate (required with --video)")
    ap.add_argument("--calib", type=Path, required=True, help="calibration JSON")
    ap.add_argument("--out", type=Path, required=True, help="output TUM trajectory")
    ap.add_argument("--start-frame", type=int, default=0, help="frame that starts the init")
    ap.add_argument("--init-flow-px", type=float, default=25.0,
                    help="median feature motion before the init may finish")
    ap.add_argument("--max-keyframes", type=int, default=12, help="keyframe cap")
    ap.add_argument("--mapping", choices=("thread", "inline"), default="thread",
                    help="mapper in its own thread (as in flight) or inline (repeatable)")
    ap.add_argument("--reinit-after", type=int, default=0,
                    help="re-initialise after this many lost frames (0: never)")
    args = ap.parse_args(argv)
    if args.video is not None and not args.fps:
        ap.error("--fps is required with --video")
    try:
        cam = CameraModel.load(args.calib)
    except CalibrationError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    base = TrackerConfig()
    cfg = replace(base, auto_initialise=True, init_min_flow_px=args.init_flow_px,
                  mapper=replace(base.mapper, max_keyframes=args.max_keyframes))
    tracker = Tracker(cam, cfg, threaded_mapper=args.mapping == "thread")
    frames = iter_image_dir(args.images) if args.images is not None else iter_video(
        args.video, args.fps)
    times, pos, quat = [], [], []
    n = tracked = lost = 0
    lost_run = 0
    track_s = 0.0
    threaded = args.mapping == "thread"
    t_prev_us = None
    frame_start_s = 0.0
    try:
        for i, (t_us, img) in enumerate(frames):
            if threaded and t_prev_us is not None and tracker.mapper.busy:
                # the recording's frame interval, as the mapper has it in flight
                left_s = (t_us - t_prev_us) * 1e-6 - (time.perf_counter() - frame_start_s)
                if left_s > 0:
                    tracker.mapper.wait_idle(left_s)
            t_prev_us = t_us
            frame_start_s = time.perf_counter()
            if img.shape != (cam.height, cam.width):
                print(f"error: frame {i} is {img.shape[1]} x {img.shape[0]}, calibration is "
                      f"{cam.width} x {cam.height}", file=sys.stderr)
                return 2
            if i == args.start_frame:
                tracker.start_initialisation()
            t0 = time.perf_counter()
            r = tracker.process(img, t_us)
            track_s += time.perf_counter() - t0
            n += 1
            if r.quality is not TrackingQuality.LOST:
                tracked += 1
                lost_run = 0
                times.append(t_us / 1e6)
                pos.append(r.position_map)
                quat.append(r.q_map_cam_wxyz)
            elif r.state in (TrackerState.LOST, TrackerState.TRACKING):
                lost += 1
                lost_run += 1
                if args.reinit_after and lost_run >= args.reinit_after:
                    tracker.reset()
                    tracker.start_initialisation()
                    lost_run = 0
    finally:
        tracker.close()
    write_tum(args.out, np.array(times), np.array(pos).reshape(-1, 3),
              np.array(quat).reshape(-1, 4))
    mean_ms = 1e3 * track_s / max(n, 1)
    print(f"frames {n}  tracked {tracked}  lost {lost}  initialising {n - tracked - lost}  "
          f"mean {mean_ms:.2f} ms/frame  resets {tracker.reset_count}  -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
