"""The sim renders its camera at sim times and publishes the frames on Zenoh (loopback,
multicast scouting off)."""

import socket
import subprocess
import sys
import threading
import time

import zenoh

from sim.camera import CameraFrame
from wire.mav import Encoder, Parser, mavlink
from wire.zenoh_keys import camera_frame_key, zenoh_config


def free_tcp():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def answer_hil(port, stop):
    """A minimal autopilot: answer every HIL_SENSOR with motors off."""
    deadline = time.monotonic() + 30
    while True:
        try:
            s = socket.create_connection(("127.0.0.1", port), timeout=1)
            break
        except OSError:
            if time.monotonic() > deadline:
                return
            time.sleep(0.05)
    s.settimeout(5)
    enc, parser = Encoder(1, 1), Parser()
    pkt = enc.pack(mavlink.MAVLink_hil_actuator_controls_message(0, [0.0] * 16, 0, 0))
    while not stop.is_set():
        try:
            data = s.recv(65536)
        except OSError:
            break
        if not data:
            break
        for m in parser.feed(data):
            if m.get_type() == "HIL_SENSOR":
                s.sendall(pkt)
    s.close()


def test_camera_frames_arrive_on_zenoh_at_the_camera_rate_with_sim_exposure_times():
    zport, hport = free_tcp(), free_tcp()
    sub_session = zenoh.open(zenoh_config(listen=[f"tcp/127.0.0.1:{zport}"]))
    frames = []
    got_all = threading.Event()

    def on_frame(sample):
        frames.append(CameraFrame.decode(bytes(sample.payload.to_bytes())))
        if len(frames) >= 6:
            got_all.set()

    sub = sub_session.declare_subscriber(camera_frame_key("down"), on_frame)
    sim = subprocess.Popen(
        [sys.executable, "-m", "sim", "--scenario", "scenarios/hover_outdoor.json",
         "--camera", "cameras/downward_fov150.json", "--camera-rate-hz", "20",
         "--zenoh-connect", f"tcp/127.0.0.1:{zport}", "--hil-port", str(hport),
         "--sync-port", str(free_tcp()), "--max-time", "0.3"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stop = threading.Event()
    # The sim only steps once its autopilot is connected: connect it once the sim's Zenoh
    # session has reached ours, so no frame is published before we listen.
    deadline = time.monotonic() + 60
    while not list(sub_session.info.peers_zid()) and time.monotonic() < deadline:
        time.sleep(0.05)
    th = threading.Thread(target=answer_hil, args=(hport, stop), daemon=True)
    th.start()
    try:
        assert got_all.wait(60), f"{len(frames)} frames; sim said: {sim.stderr.read()}"
        sim.wait(60)
    finally:
        stop.set()
        sub.undeclare()
        sub_session.close()
    assert sim.returncode == 0
    times = [f.exposure_time_usec for f in frames]
    assert times[:6] == [0, 50_000, 100_000, 150_000, 200_000, 250_000]
    f = frames[0]
    assert (f.width, f.height) == (752, 480)
    img = f.image()
    assert img.std() > 10  # the textured ground, not a blank frame


def test_a_bad_camera_calibration_is_one_clear_error(tmp_path):
    bad = tmp_path / "cal.json"
    bad.write_text('{"width": 752}')
    r = subprocess.run([sys.executable, "-m", "sim", "--camera", str(bad)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.startswith("sim: error: camera:") and str(bad) in r.stderr
    assert "Traceback" not in r.stderr
