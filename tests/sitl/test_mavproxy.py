"""MAVProxy, as a PX4 user runs it, connects to the GCS link and shows PX4 mode names."""

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.sitl.sitl_up import start_up


def test_mavproxy_connects_and_shows_px4_mode_names(tmp_path):
    # the console script installed beside this interpreter (the project's venv)
    mavproxy = str(Path(sys.executable).with_name("mavproxy.py"))
    up, ports = start_up(tmp_path / "up")
    mp = subprocess.Popen([mavproxy, f"--master=udpin:127.0.0.1:{ports.gcs_remote}",
                           "--non-interactive", f"--state-basedir={tmp_path}"],
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    seen = []
    deadline = time.monotonic() + 60
    try:
        assert mp.stdout is not None
        for out in mp.stdout:  # read its console until it names the mode
            seen.append(out)
            if "Mode POSCTL" in out or time.monotonic() > deadline:
                break
    finally:
        mp.send_signal(signal.SIGTERM)
        try:
            mp.wait(10)
        except subprocess.TimeoutExpired:
            mp.kill()
        up.send_signal(signal.SIGINT)
        up.communicate(timeout=30)
    text = "".join(seen)
    assert "Detected vehicle 1:1" in text
    if "Mode POSCTL" not in text:
        pytest.fail(f"MAVProxy did not show the PX4 mode:\n{text[-2000:]}")
