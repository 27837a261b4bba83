"""Start `sitl up --isolated` for a test and read its ports from the line it prints."""

import re
import subprocess
import sys
import time
from dataclasses import dataclass

import pytest

UP_LINE = re.compile(r"GCS link: udp 127\.0\.0\.1:(\d+) sends to (\d+); onboard/API link: "
                     r"udp 127\.0\.0\.1:(\d+) sends to (\d+);")


@dataclass(frozen=True)
class UpPorts:
    """The links of a running `sitl up`."""

    gcs_bind: int
    gcs_remote: int
    onboard_bind: int
    onboard_remote: int


def start_up(out, speed=1.0):
    """Popen of `sitl up` and its ports, once every child runs; fails with its output."""
    proc = subprocess.Popen([sys.executable, "-m", "sitl.launcher", "up", "--isolated",
                             "--speed", str(speed), "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stderr.readline()
    m = UP_LINE.search(line)
    if not m:
        proc.kill()
        raise AssertionError(f"sitl up did not come up: {line}{proc.stderr.read()}")
    return proc, UpPorts(*(int(g) for g in m.groups()))


def until(cond, timeout_s, what):
    """Poll ``cond`` (MAVSDK's blocking getters) until true; fail with ``what``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.1)
    pytest.fail(f"timed out waiting for {what}")


def arm_when_ready(action, action_error, timeout_s=20.0):
    """Arm through MAVSDK's ``action``, retrying while it is denied (``action_error``: the
    attitude has not converged yet)."""
    def try_arm():
        try:
            action.arm()
            return True
        except action_error:
            return False

    until(try_arm, timeout_s, "arming")
