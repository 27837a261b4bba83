"""A camera flight on ODOMETRY (`sitl run --vision-msg odometry`, issue 16).

GIVEN `sitl run --vision camera --seed 1 --speed 0 --isolated --vslam-reset-at 4` of
      hover_indoor with a 12 s hover (scenario written here), once with
      `--vision-msg odometry` and once with the default VISION_POSITION_ESTIMATE
WHEN the runs' report.json and tlogs are read
THEN on ODOMETRY the vehicle hovers (x/y RMS under 1 cm, z under 15 cm: the window holds
     the reset's 0.5 m re-initialisation climb), the tlog holds the companion's ODOMETRY
     (LOCAL_NED, BODY_FRD, VIO, quality 1-100) and no VPE, the VSLAM reset takes the
     ODOMETRY reset_counter from 0 to 1 and the autopilot's estimate steps by under 5 cm;
     `gcs log analyze` reads the vision from the ODOMETRY;
AND the hover and reset figures are within 10 % of the VPE flight's (in lockstep they are
     the same: the autopilot takes the same position, stamp and reset counter from either).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import mavutil

from gcs_cli.log_cli import analyze_file

REPO = Path(__file__).resolve().parents[2]
HOVER_S = 12.0
XY_RMS_MAX_M = 0.01
Z_RMS_MAX_M = 0.15
RESET_JUMP_MAX_M = 0.05
REL_TOL = 0.10
RESET_CLIMB_M = 0.5


def fly(tmp: Path, vision_msg: str) -> tuple[dict, Path]:
    sc = json.loads((REPO / "scenarios" / "hover_indoor.json").read_text())
    sc.update(name="hover_indoor_short", hover_s=HOVER_S)
    path = tmp / "short.json"
    path.write_text(json.dumps(sc))
    out = tmp / vision_msg
    r = subprocess.run([sys.executable, "-m", "sitl.launcher", "run", "--scenario", str(path),
                        "--world", "ideal",  # bounded in the ideal world (not the default)
                        "--vision", "camera", "--seed", "1", "--speed", "0", "--isolated",
                        "--vslam-reset-at", "4", "--vision-msg", vision_msg,
                        # the bounds below are for a 0.5 m re-initialisation climb inside the
                        # 12 s hover window (the default is 1.0 m since 8cce6fd: 0.31 m z
                        # RMS); what is tested here is the message, not the climb
                        f"--companion-arg=--climb={RESET_CLIMB_M}",
                        "--out", str(out)],
                       capture_output=True, text=True, timeout=600, cwd=REPO)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads((out / "report.json").read_text()), out


def vision_messages(tlog: Path) -> dict[str, list]:
    log = mavutil.mavlink_connection(str(tlog), dialect="common", robust_parsing=True)
    out: dict[str, list] = {"VISION_POSITION_ESTIMATE": [], "ODOMETRY": []}
    while (m := log.recv_match(type=list(out))) is not None:
        out[m.get_type()].append(m)
    return out


@pytest.fixture(scope="module")
def odometry_run(tmp_path_factory):
    return fly(tmp_path_factory.mktemp("odometry_flight"), "odometry")


@pytest.fixture(scope="module")
def vpe_run(tmp_path_factory):
    return fly(tmp_path_factory.mktemp("vpe_flight"), "vpe")


def test_the_vehicle_hovers_on_odometry_and_the_tlog_holds_no_vpe(odometry_run):
    rep, out = odometry_run
    assert not rep["crashed"]
    rms = rep["hover_rms_m"]
    assert rms["xy"] < XY_RMS_MAX_M and rms["z"] < Z_RMS_MAX_M, rms
    msgs = vision_messages(out / "flight.tlog")
    assert msgs["VISION_POSITION_ESTIMATE"] == []
    odo = msgs["ODOMETRY"]
    assert len(odo) == rep["vslam"]["vision_sent"] > 100
    for m in odo:
        assert m.get_srcComponent() == 197
        assert (m.frame_id, m.child_frame_id, m.estimator_type) == (1, 12, 3)
        assert 1 <= m.quality <= 100


def test_a_vslam_reset_increments_the_counter_and_the_estimate_does_not_jump(odometry_run):
    rep, out = odometry_run
    counters = [m.reset_counter for m in vision_messages(out / "flight.tlog")["ODOMETRY"]]
    assert counters[0] == 0 and counters[-1] == 1
    assert sorted(counters) == counters  # one step, never back
    reset = rep["vslam_reset"]
    assert reset["position_jump_m"] < RESET_JUMP_MAX_M
    assert reset["vision_back_after_s"] < 1.0


def test_log_analyze_reads_the_vision_from_odometry(odometry_run, tmp_path):
    _, out = odometry_run
    doc = analyze_file(out / "flight.tlog", tmp_path)
    assert doc["vision"]["source"] == "ODOMETRY"
    assert doc["vision"]["resets"]["count"] == 1
    assert doc["vision_link"]["source"] == "ODOMETRY"
    assert "VISION_POSITION_ESTIMATE" not in doc["missing_topics"]


def test_odometry_flies_within_ten_percent_of_vpe_on_the_same_seed(odometry_run, vpe_run):
    odo, _ = odometry_run
    vpe, vpe_out = vpe_run
    assert vision_messages(vpe_out / "flight.tlog")["ODOMETRY"] == []
    for axis in ("xy", "z"):
        assert odo["hover_rms_m"][axis] == pytest.approx(vpe["hover_rms_m"][axis], rel=REL_TOL)
    assert odo["vslam_reset"]["position_jump_m"] == pytest.approx(
        vpe["vslam_reset"]["position_jump_m"], rel=REL_TOL)
    assert odo["scale"]["error_pct"] == pytest.approx(vpe["scale"]["error_pct"], rel=REL_TOL)


@pytest.mark.parametrize("cmd", ["run", "up"])
def test_vision_msg_is_an_option_of_run_and_up_and_needs_the_camera(cmd, capsys):
    from sitl.launcher import build_parser, main

    extra = ["--scenario", str(REPO / "scenarios" / "hover_indoor.json")]
    args = build_parser().parse_args([cmd, *extra, "--vision", "camera", "--vision-msg", "both"])
    assert args.vision_msg == "both"
    assert build_parser().parse_args([cmd, *extra]).vision_msg == "vpe"
    # the mocap sends VPE only: refused before anything starts
    assert main([cmd, *extra, "--vision-msg", "odometry", "--out", "/nonexistent/x"]) == 2
    assert "--vision-msg odometry needs --vision camera" in capsys.readouterr().err
