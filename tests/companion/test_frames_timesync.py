"""Frame sources (the sim's Zenoh payload, OpenCV VideoCapture) and TIMESYNC."""

from __future__ import annotations

import struct
import time

import cv2
import numpy as np
import pytest

from companion.frames import FRAME_HEADER, Frame, VideoCaptureSource, _Queue, decode_frame
from companion.timesync import TimeSync


def payload(t_us, w=8, h=4, magic=b"MFCF", version=1, fmt=0, extra=0):
    return FRAME_HEADER.pack(magic, version, fmt, t_us, w, h) + bytes(range(w * h + extra))


def test_decode_the_sims_documented_payload():
    f = decode_frame(payload(123_000))
    assert f.time_usec == 123_000 and f.image.shape == (4, 8) and f.image.dtype == np.uint8
    assert int(f.image[1, 0]) == 8  # row-major, top row first


@pytest.mark.parametrize("bad, what", [
    (b"MF", "shorter than the header"),
    (payload(1, magic=b"XXXX"), "bad magic"),
    (payload(1, version=2), "unsupported version"),
    (payload(1, fmt=3), "pixel format"),
    (payload(1, extra=5), "pixel bytes"),
    (struct.pack("<4sHHQII", b"MFCF", 1, 0, 0, 0, 0), "pixel bytes"),
])
def test_malformed_payloads_name_what_is_wrong(bad, what):
    with pytest.raises(ValueError, match=what):
        decode_frame(bad)


def test_lockstep_queue_finds_the_frame_of_a_time_and_drops_older_ones():
    q = _Queue(maxlen=3)
    img = np.zeros((2, 2), np.uint8)
    for t in (0, 100, 200, 300):
        q.put(Frame(t, img))
    assert q.dropped == 1  # bounded: the oldest went
    assert q.wait_for(200, 0.1).time_usec == 200
    assert q.pop_ready(250) is None and q.pop_ready(300).time_usec == 300
    assert q.wait_for(400, 0.01) is None  # never came


def test_video_capture_source_reads_a_file_grey_with_clock_stamps(tmp_path):
    path = str(tmp_path / "clip.avi")
    w = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (64, 48))
    assert w.isOpened()
    rng = np.random.default_rng(0)
    for _ in range(6):
        w.write(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
    w.release()
    src = VideoCaptureSource(path, lambda t: int(t * 1e6) + 5_000_000, fps=50.0, maxlen=10)
    try:
        frames = []
        deadline = time.monotonic() + 10.0
        while len(frames) < 6 and time.monotonic() < deadline:
            f = src.pop_ready(1 << 62)
            if f is not None:
                frames.append(f)
            elif src.ended.is_set():
                break
            else:
                src.ended.wait(0.02)
        assert len(frames) >= 5
        assert all(f.image.shape == (48, 64) and f.image.ndim == 2 for f in frames)
        ts = [f.time_usec for f in frames]
        assert ts == sorted(ts) and ts[0] > 5_000_000  # on the mapped clock
    finally:
        src.close()


def test_video_source_error_names_the_source():
    with pytest.raises(ValueError, match="no/such.mp4"):
        VideoCaptureSource("no/such.mp4", lambda t: 0)


def test_timesync_keeps_the_offset_of_the_fastest_round_trip():
    ts = TimeSync()
    assert not ts.valid and ts.offset_ns == 0
    # autopilot clock = ours + 1 s; one slow round trip (asymmetric delay), one fast
    assert ts.add(ts1_ns=0, tc1_ns=1_000_000_000 + 9_000_000, now_ns=10_000_000)
    assert ts.add(ts1_ns=100_000_000, tc1_ns=1_100_500_000, now_ns=101_000_000)
    assert ts.valid and ts.rtt_ns == 1_000_000
    assert ts.offset_ns == 1_000_000_000
    assert ts.to_autopilot_usec(2_000_000_000) == 3_000_000
    assert not ts.add(ts1_ns=5, tc1_ns=7, now_ns=4)  # negative round trip: ignored
