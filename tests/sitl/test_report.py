"""The SITL report (sitl/report.py) and `gcs log analyze` on one real camera flight (issue 13).

GIVEN one `sitl run --scenario scenarios/hover_indoor.json --vision camera --seed 1
      --isolated` flight
WHEN its report.json is read and its tlog analysed by `gcs log analyze`
THEN report.json reads back into the typed FlightReport and writes the same text again,
     the report's hover RMS and scale error are the ones recomputed here from the run's own
     records (truth.npz, the tlog's commands and vision positions, companion.npz; see
     tests/gcs_cli/truth_check.py), and `gcs log analyze` gives the same hover RMS to 1 mm
     per axis and the same scale error to 0.1 percentage points, its VSLAM frame
     registration to its truth's quantisation.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gcs_cli.log_cli import analyze_file
from gcs_cli.metrics import BIAS_BAND_M, BIAS_TRUTH_HALF_WINDOW_S
from sitl.report import FlightReport
from tests.gcs_cli.truth_check import (
    expected_bias_convergence,
    expected_height_slope,
    expected_hover_rms_m,
    expected_registration_m,
    expected_scale_error_pct,
)

REPO = Path(__file__).resolve().parents[2]
RMS_TOL_M = 1e-3
SCALE_TOL_PP = 0.1


#: the worlds the report and the log analysis must agree in: the ideal one, and the
#: default (realistic: the camera's drawn mounting, so the scale's truth is the camera's
#: height, which the log has from the simulator's DEBUG_VECT CAM_ARM)
WORLDS = {"ideal": ("--world", "ideal"), "default": ()}


@pytest.fixture(scope="module", params=sorted(WORLDS))
def camera_run(request, tmp_path_factory):
    out = tmp_path_factory.mktemp(f"report_cam_{request.param}") / "run"
    r = subprocess.run([sys.executable, "-m", "sitl.launcher", "run", "--scenario",
                        str(REPO / "scenarios" / "hover_indoor.json"), "--vision", "camera",
                        *WORLDS[request.param],
                        "--seed", "1", "--speed", "0", "--isolated", "--out", str(out)],
                       capture_output=True, text=True, timeout=600, cwd=REPO)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads((out / "report.json").read_text()), out


@pytest.fixture(scope="module")
def analysis(camera_run, tmp_path_factory):
    _, out = camera_run
    return analyze_file(out / "flight.tlog", tmp_path_factory.mktemp("report_cam_figs"))


def test_report_json_round_trips_through_the_typed_report(camera_run):
    rep, out = camera_run
    text = (out / "report.json").read_text()
    fr = FlightReport.from_json(text)
    assert fr.camera is not None and fr.vision == "camera"
    assert fr.hover_rms_m == rep["hover_rms_m"]
    assert fr.hover_rms_about_mean_m == rep["hover_rms_about_mean_m"]
    assert fr.camera.frame_offset_m == tuple(rep["frame_offset_m"])
    assert "commands" in fr.extra  # added by the launcher, kept
    assert fr.to_json() == text
    assert list(fr.to_dict()) == list(rep)


def test_a_report_written_before_the_bias_convergence_figures_still_loads(camera_run):
    # GIVEN a report.json from before pressure_bias.converged_after_s (and the scale's
    # height slope) were written
    rep, out = camera_run
    old = json.loads((out / "report.json").read_text())
    for key in ("converged_after_s", "error_m_2s_after_init"):
        del old["pressure_bias"][key]
    for key in ("height_slope", "height_offset_m", "error_pct_vs_slope"):
        del old["scale"][key]
    del old["hover_rms_about_mean_m"]
    # WHEN it is read into the typed report
    cam = FlightReport.from_dict(old).camera
    # THEN the figures it has are kept and the missing ones are NaN (not set)
    assert cam is not None
    assert cam.pressure_bias.error_m == rep["pressure_bias"]["error_m"]
    assert np.isnan(cam.pressure_bias.converged_after_s)
    assert np.isnan(cam.pressure_bias.error_m_2s_after_init)
    assert np.isnan(cam.scale.height_slope)
    assert FlightReport.from_dict(old).hover_rms_about_mean_m == {}


def test_report_figures_are_the_ones_recomputed_from_the_records(camera_run):
    rep, out = camera_run
    a, b = rep["hover_phase_s"]
    reg = expected_registration_m(out, a, b)
    assert np.asarray(rep["frame_offset_m"]) == pytest.approx(reg, abs=RMS_TOL_M)
    want = expected_hover_rms_m(out, a, b, reg)
    for axis in ("x", "y", "z", "xy"):
        assert rep["hover_rms_m"][axis] == pytest.approx(want[axis], abs=RMS_TOL_M)
    # about the hover's mean (the paper's outdoor figure): the same error less its mean,
    # never above the RMS about the command (no point has a smaller RMS than the mean)
    about = expected_hover_rms_m(out, a, b, reg, about_mean=True)
    for axis in ("x", "y", "z", "xy"):
        assert rep["hover_rms_about_mean_m"][axis] == pytest.approx(about[axis],
                                                                    abs=RMS_TOL_M)
        assert rep["hover_rms_about_mean_m"][axis] <= rep["hover_rms_m"][axis] + 1e-12
    # the registration matters at this size: without it z is off by centimetres
    assert abs(expected_hover_rms_m(out, a, b)["z"] - want["z"]) > 0.01
    assert rep["scale"]["error_pct"] == pytest.approx(expected_scale_error_pct(out, a, b),
                                                      abs=SCALE_TOL_PP)
    # the map height's slope over the flown heights (the init climb and descent span 1 m)
    slope = expected_height_slope(out, b)
    assert rep["scale"]["height_slope"] == pytest.approx(slope, rel=1e-3)
    assert rep["scale"]["error_pct_vs_slope"] == pytest.approx(
        100 * abs(rep["scale"]["estimate"] / slope - 1), abs=SCALE_TOL_PP)
    # the pressure bias: when it came within one reading's noise of the drifting truth
    conv, err_2s = expected_bias_convergence(out, b, BIAS_BAND_M, BIAS_TRUTH_HALF_WINDOW_S)
    pb = rep["pressure_bias"]
    # (the truth here interpolates the truth record, the report takes the sample at or
    # after each frame: they differ by well under a millimetre)
    assert pb["error_m_2s_after_init"] == pytest.approx(err_2s, abs=2e-3)
    if np.isnan(conv):
        assert np.isnan(pb["converged_after_s"])
    else:
        assert pb["converged_after_s"] == pytest.approx(conv, abs=0.11)  # a frame


def test_log_analyze_gives_the_reports_figures_on_a_camera_flight(camera_run, analysis):
    rep, out = camera_run
    doc = analysis
    assert doc["position_source"] == "truth" and doc["reference"] == "setpoint"
    assert doc["read"]["packets_skipped"] == 0
    for axis in ("x", "y", "z"):
        assert doc["hover_rms_m"][axis] == pytest.approx(rep["hover_rms_m"][axis],
                                                         abs=RMS_TOL_M)
    assert doc["ekf"]["scale_error_pct"] == pytest.approx(rep["scale"]["error_pct"],
                                                          abs=SCALE_TOL_PP)
    # The log's truth is the simulator's float LOCAL_POSITION_NED (not HIL_STATE_QUATERNION's
    # 11 mm latitude steps), so its registration is truth.npz's
    assert "component 51" in doc["vehicle"]["truth_origin"]
    reg = expected_registration_m(out, *rep["hover_phase_s"])
    assert np.asarray(doc["frame_offset_m"]) == pytest.approx(reg, abs=RMS_TOL_M)


def test_log_analyze_figures_against_the_records_directly(camera_run, analysis):
    # The same figures against the independent recomputation over the log's own hover
    # window (it starts at the companion's hold after the VSLAM init, later than the
    # scenario's; both end at the landing command).
    rep, out = camera_run
    ((a, b),) = analysis["table_i"]["hover_phase_s"]
    assert b == pytest.approx(rep["hover_phase_s"][1], abs=0.01)
    assert rep["hover_phase_s"][0] <= a <= rep["hover_phase_s"][0] + 3.0
    want = expected_hover_rms_m(out, a, b, expected_registration_m(out, a, b))
    for axis in ("x", "y", "z"):
        assert analysis["hover_rms_m"][axis] == pytest.approx(want[axis], abs=RMS_TOL_M)
    assert analysis["ekf"]["scale_error_pct"] == pytest.approx(
        expected_scale_error_pct(out, a, b), abs=SCALE_TOL_PP)


@pytest.mark.parametrize(("q_wxyz", "arm_frd_m", "want_up_m"), [
    ((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 2.0),            # camera at the body origin
    ((1.0, 0.0, 0.0, 0.0), (0.03, -0.02, -0.05), 2.05),      # 5 cm above the origin, level
    ((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.04), 1.96),          # 4 cm below
    # rolled 90 deg right: body y (right) points down, so a camera 0.1 m right is 0.1 m lower
    ((np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0), (0.0, 0.1, 0.0), 1.9),
    ((0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 0.05), 2.05),          # upside down: below is above
])
def test_the_scales_truth_is_the_cameras_height(q_wxyz, arm_frd_m, want_up_m):
    from sitl.report import camera_height_up_m

    pos = np.array([[1.0, -2.0, -2.0]])  # 2 m up (NED)
    h = camera_height_up_m(pos, np.array([q_wxyz]), arm_frd_m)
    assert h[0] == pytest.approx(want_up_m, abs=1e-12)
