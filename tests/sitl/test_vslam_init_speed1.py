"""A VSLAM init from `gcs` on a real-time camera SITL (the companion's mapper in its thread).

GIVEN `sitl up --vision camera --isolated --speed 1` (real time: the companion runs free,
     not in frame lockstep, so its tracker's mapper runs in its own thread, as in flight);
     `gcs --connect udpin://127.0.0.1:<GCS port> --json ...` run in-process
WHEN gcs switches to ALTCTL, arms, takes off to 1.4 m on height alone and starts the VSLAM
THEN the companion makes the map (the initial bundle adjustment runs while its mapping
     thread is up) and the vehicle flies on vision: tracking, quality good, OFFBOARD and a
     local position at the autopilot, with a map of at least two keyframes; Ctrl-C then
     stops every process. Issue 12, item 1: a threaded mapper's initial map must not hang.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from gcs_cli import cli

UP_LINE = re.compile(r"GCS link: udp 127\.0\.0\.1:(\d+) sends to (\d+);")
HOVER_M = 1.4  # take-off height [m]
TILT_MAX_DEG = 6.0  # MPC_TILTMAX_AIR: gentle corrections once vision comes (as camera_flow)
# generous limits that only detect a hang (real time, on a shared machine)
UP_TIMEOUT_S = 120.0
VISION_TIMEOUT_S = 120.0


def start_up(out: Path) -> tuple[subprocess.Popen[bytes], int]:
    """`sitl up --vision camera --isolated --speed 1` and its GCS remote port, once it
    printed its ports (every child is running by then)."""
    err = out / "sitl_up.err"
    with open(err, "wb") as f:
        proc = subprocess.Popen([sys.executable, "-m", "sitl.launcher", "up", "--vision",
                                 "camera", "--isolated", "--no-router", "--speed", "1",
                                 "--out", str(out)], stdout=subprocess.DEVNULL, stderr=f)
    deadline = time.monotonic() + UP_TIMEOUT_S
    while True:
        text = err.read_text(errors="replace")
        m = UP_LINE.search(text)
        if m:
            return proc, int(m.group(2))
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            proc.wait()
            raise AssertionError(f"sitl up did not come up:\n{text}")
        time.sleep(0.2)  # the launcher prints the line once its last child is ready


@pytest.fixture
def sitl(tmp_path):
    proc, gcs_port = start_up(tmp_path)
    yield proc, gcs_port, tmp_path
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def gcs(port: int, *args: str) -> dict[str, Any]:
    """`gcs --connect udpin://127.0.0.1:PORT --json ARGS` in this process; must succeed."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = cli.main(["--connect", f"udpin://127.0.0.1:{port}", "--json", *args])
    try:
        out = json.loads(buf.getvalue())
    except json.JSONDecodeError:
        pytest.fail(f"gcs {' '.join(args)}: not one JSON object: {buf.getvalue()!r}")
    assert rc == 0 and out["ok"], f"gcs {' '.join(args)}: {out}"
    return out


def wait_status(port: int, cond: Any, what: str, timeout_s: float, logs: Path) -> dict[str, Any]:
    """Poll `gcs status` (each call waits for the vehicle's messages) until ``cond``."""
    deadline = time.monotonic() + timeout_s
    while True:
        st = gcs(port, "status", "--timeout", "5")
        if cond(st):
            return st
        if time.monotonic() > deadline:
            comp = (logs / "companion.log").read_text(errors="replace")[-3000:]
            pytest.fail(f"{what} not within {timeout_s:g} s: {st}\ncompanion log:\n{comp}")


def test_vslam_init_from_gcs_reaches_vision_flight_at_speed_1(sitl):
    proc, port, logs = sitl
    wait_status(port, lambda s: s["health"]["attitude_ok"], "attitude estimate", 60, logs)
    assert gcs(port, "param", "set", "MPC_TILTMAX_AIR", str(TILT_MAX_DEG))["value"] == (
        pytest.approx(TILT_MAX_DEG))
    assert gcs(port, "mode", "ALTCTL")["mode"] == "ALTCTL"
    assert gcs(port, "arm")["armed"]
    out = gcs(port, "takeoff", "--alt", str(HOVER_M), "--timeout", "30")
    assert out["position_ned_m"][2] == pytest.approx(-HOVER_M, abs=0.1)
    out = gcs(port, "vslam", "init")
    assert out["status"]["state"] in ("initialising", "tracking")
    st = wait_status(port, lambda s: s["vslam"]["state"] == "tracking"
                     and s["vslam"]["quality"] == "good" and s["mode"] == "OFFBOARD"
                     and s["health"]["local_position_ok"], "VSLAM tracking and OFFBOARD",
                     VISION_TIMEOUT_S, logs)
    assert st["armed"]
    vs = gcs(port, "vslam", "status")
    assert vs["state"] == "tracking" and vs["keyframes"] >= 2 and vs["points"] > 50
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=60) == 0
