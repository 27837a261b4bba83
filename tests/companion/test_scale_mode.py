"""--scale-mode: the scale EKF (the paper's) against the plain height ratio (for comparison).

GIVEN a map made at 1.4 m with a true scale of 2 map units per metre, the EKF initialised on
     it, and a pressure sensor that now reads 0.2 m too high
WHEN a good tracking frame gives its map position
THEN with scale_mode "ekf" the vision position uses the EKF's scale (2.0),
AND with scale_mode "ratio" it uses h_v / h_p of this frame (2.8 / 1.6 = 1.75), with no
    filter, and sends nothing without a pressure height.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from companion.alignment import MapAlignment
from companion.core import CompanionCore, CompanionParams
from companion.daemon import build_parser
from vision.camera import CameraModel, default_calibration_path
from vision.tracker import TrackerState, TrackingQuality, TrackResult

GROUND_ALT_M = 488.0  # pressure altitude of the ground plane
SCALE = 2.0  # map units per metre
H_FIRST_M = 1.4  # the first view's height above the ground


def hpa(alt_m: float) -> float:
    """Static pressure [hPa] of an ISA pressure altitude (inverse of the core's formula)."""
    return 1013.25 * (1.0 - alt_m / 44330.77) ** (1.0 / 0.190263)


def track(t_usec: int, p_map: tuple[float, float, float]) -> TrackResult:
    return TrackResult(t_usec, TrackerState.TRACKING, TrackingQuality.GOOD, np.array(p_map),
                       np.array([1.0, 0.0, 0.0, 0.0]), np.eye(6) * 1e-6, 80, 80, 1.0, 2, 120,
                       0, False, False, 0.01)


@pytest.fixture(scope="module")
def camera():
    return CameraModel.load(default_calibration_path())


def core_with_map(camera, mode: str, monkeypatch, baro_alt_m: float | None) -> CompanionCore:
    core = CompanionCore(camera, CompanionParams(scale_mode=mode), threaded_mapper=False)
    core.align = MapAlignment.at_first_keyframe((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, -H_FIRST_M))
    # ground points H_FIRST_M below the first view, in map units (camera z is down)
    g = np.linspace(-1, 1, 6)
    gx, gy = np.meshgrid(g, g)
    pts = np.column_stack([gx.ravel(), gy.ravel(), np.full(36, SCALE * H_FIRST_M)])
    monkeypatch.setattr(core.tracker, "tracked", lambda: SimpleNamespace(positions_map=pts))
    # h_v is measured against the whole map's ground plane
    monkeypatch.setattr(core.tracker.mapper, "_snapshot", SimpleNamespace(positions=pts))
    for k in range(1, 1001):  # 1 s of IMU at rest
        core.ekf.predict(k * 1000, 0.0)
    assert core.ekf.initialise(500_000, SCALE * H_FIRST_M, GROUND_ALT_M + H_FIRST_M,
                               GROUND_ALT_M).accepted
    core._ground_plane_alt_m = GROUND_ALT_M  # what the init procedure's end records
    if baro_alt_m is not None:
        core.on_pressure(990_000, hpa(baro_alt_m))
    return core


@pytest.mark.parametrize("mode, scale", [("ekf", SCALE), ("ratio", SCALE * H_FIRST_M / 1.6)])
def test_vision_position_uses_the_selected_scale(camera, monkeypatch, mode, scale):
    core = core_with_map(camera, mode, monkeypatch, GROUND_ALT_M + H_FIRST_M + 0.2)
    p_map = (0.6, -0.4, 0.0)  # 0.3 m / 0.2 m off the first view at the true scale
    v = core._vision(1_000_000, track(1_000_000, p_map), [])
    assert v is not None
    want = core.align.position_ned(np.array(p_map), scale)
    assert v.pos_ned_m == pytest.approx(tuple(want), abs=1e-3)
    if mode == "ratio":
        assert core.ratio_scale[0] == pytest.approx(scale, rel=1e-3)
        # one pressure reading's noise over the height, relative
        rel_sd = core.p.ekf.pressure_noise_m / 1.6
        assert math.sqrt(core.ratio_scale[1]) == pytest.approx(scale * rel_sd, rel=1e-3)
    else:
        assert math.isnan(core.ratio_scale[0])


def test_ratio_sends_nothing_without_a_pressure_height(camera, monkeypatch):
    core = core_with_map(camera, "ratio", monkeypatch, None)
    assert core._vision(1_000_000, track(1_000_000, (0.0, 0.0, 0.0)), []) is None
    low = core_with_map(camera, "ratio", monkeypatch, GROUND_ALT_M + 0.1)  # 10 cm: on the ground
    assert low._vision(1_000_000, track(1_000_000, (0.0, 0.0, 0.0)), []) is None


def test_scale_mode_is_checked_and_on_the_command_line():
    with pytest.raises(ValueError, match="scale_mode"):
        CompanionParams(scale_mode="median")
    assert build_parser().parse_args([]).scale_mode == "ekf"
    assert build_parser().parse_args(["--scale-mode", "ratio"]).scale_mode == "ratio"
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--scale-mode", "median"])
