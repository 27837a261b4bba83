"""The launcher stops everything it started and shows a failing child's error."""

import json
import signal
import subprocess
import sys

import psutil
import pytest

SCENARIO = {"name": "ci_short", "seed": 2, "takeoff_alt_m": 1.0, "settle_s": 30.0,
            "hover_s": 30.0}


def _scenario(tmp_path):
    p = tmp_path / "s.json"
    p.write_text(json.dumps(SCENARIO))
    return p


def test_a_failing_child_is_reported_with_its_error_and_nothing_is_left_running(tmp_path):
    bad = tmp_path / "bad_params.json"
    bad.write_text(json.dumps({"MPC_XY_P": -4}))
    r = subprocess.run([sys.executable, "-m", "sitl.launcher", "run", "--scenario",
                        str(_scenario(tmp_path)), "--isolated", "--params", str(bad),
                        "--out", str(tmp_path / "out")], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 1
    assert "autopilot exited with code 2" in r.stderr
    assert "MPC_XY_P: -4 is less than the minimum" in r.stderr
    assert "Traceback" not in r.stderr


def test_invalid_scenario_is_one_clear_line(tmp_path):
    p = tmp_path / "s.json"
    p.write_text(json.dumps({**SCENARIO, "hover_s": -1}))
    r = subprocess.run([sys.executable, "-m", "sitl.launcher", "run", "--scenario", str(p),
                        "--out", str(tmp_path / "o")], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        f"sitl: error: {p}: hover_s: -1 is less than or equal to the minimum of 0"]


def test_ctrl_c_stops_every_process(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "sitl.launcher", "run", "--scenario",
                             str(_scenario(tmp_path)), "--isolated", "--speed", "1",
                             "--out", str(tmp_path / "out")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    line = proc.stderr.readline()  # the launcher says so once every child runs
    if not line.startswith("sitl: flying"):
        proc.kill()
        pytest.fail(f"the SITL did not start: {line}{proc.stderr.read()}")
    kids = psutil.Process(proc.pid).children(recursive=True)
    assert len(kids) == 3
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130
    assert "interrupted" in err
    for k in kids:
        assert not k.is_running() or k.status() == psutil.STATUS_ZOMBIE, k.cmdline()


def test_sigterm_stops_every_process_too(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "sitl.launcher", "up", "--isolated",
                             "--speed", "1", "--out", str(tmp_path / "up")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    line = proc.stderr.readline()
    assert line.startswith("sitl: up"), line + proc.stderr.read()
    kids = psutil.Process(proc.pid).children(recursive=True)
    assert len(kids) == 3
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=30)
    for k in kids:
        assert not k.is_running() or k.status() == psutil.STATUS_ZOMBIE, k.cmdline()
