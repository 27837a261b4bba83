"""The companion's camera time-offset estimate (``CompanionParams.time_offset_est``).

GIVEN a companion core fed HIGHRES_IMU (specific force and body rates) and pressure every
     10 ms
WHEN it estimates the camera's time offset and has found one
THEN each frame's autopilot inputs go into the scale EKF up to the frame's stamp minus the
     offset (what was measured after the exposure waits for the next frame), while the
     estimate it sends keeps the stamp as given; off (the default), nothing changes.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.core import CompanionCore, CompanionParams
from sim.sensors import isa_pressure_pa
from vision.camera import CameraModel, default_calibration_path

G_MPS2 = 9.80665
LEVEL = (1.0, 0.0, 0.0, 0.0)
PERIOD_US = 10_000


def _core(on: bool) -> CompanionCore:
    return CompanionCore(CameraModel.load(default_calibration_path()),
                         CompanionParams(time_offset_est=on), threaded_mapper=False)


def _feed(core: CompanionCore, t0_usec: int, t1_usec: int,
          gyro: tuple[float, float, float] = (0.01, -0.02, 0.03)) -> None:
    """Level attitude, 1 g up, pressure at 488 m and ``gyro`` [rad/s] every 10 ms in
    ``(t0_usec, t1_usec]``."""
    for t in range(t0_usec + PERIOD_US, t1_usec + 1, PERIOD_US):
        core.on_attitude(t, LEVEL)
        core.on_imu(t, (0.0, 0.0, -G_MPS2), gyro)
        core.on_pressure(t, isa_pressure_pa(488.0) / 100.0)


def test_on_by_default_and_off_applies_no_offset():
    assert CompanionParams().time_offset_est is True
    core = _core(False)
    try:
        assert core.time_offset is None and core.time_offset_usec == 0
        assert "VS_DT_MS" not in core.named_values()
    finally:
        core.close()


def test_the_gyro_goes_to_the_estimator_as_means_over_each_interval():
    core = _core(True)
    try:
        _feed(core, 0, 200_000, gyro=(0.1, 0.2, 0.3))
        est = core.time_offset
        assert est is not None
        g = np.array(est._gyro)
        # the first sample has no interval before it: 19 intervals of 10 ms
        assert len(g) == 19
        np.testing.assert_allclose(g[:, 1:], [[0.1, 0.2, 0.3]] * 19)
        np.testing.assert_allclose(g[:, 0], np.arange(20_000, 200_001, PERIOD_US) * 1e-6)
    finally:
        core.close()


@pytest.mark.parametrize("gyro", [(math.nan, 0.0, 0.0), (0.0, math.inf, 0.0), (0.0, 0.0, 1e6)])
def test_a_gyro_sample_that_is_not_finite_or_absurd_is_not_used(gyro):
    core = _core(True)
    try:
        _feed(core, 0, 50_000, gyro=gyro)
        assert core.time_offset is not None and len(core.time_offset._gyro) == 0
    finally:
        core.close()


@pytest.mark.parametrize(("on", "offset_ms"), [(False, 0.0), (True, math.nan), (True, 100.0),
                                              (True, -40.0)])
def test_a_frame_feeds_the_ekf_up_to_its_stamp_minus_the_offset(on, offset_ms):
    core = _core(on)
    try:
        if core.time_offset is not None:
            # as an observable window would have set it (NaN: none found yet)
            core.time_offset.delay_s = offset_ms * 1e-3
            # no window computed in this test: the next one is not due
            core.time_offset._next_usec = 10**12
        t_frame = 2_000_000
        _feed(core, 0, t_frame + 100_000)  # telemetry runs 100 ms ahead of the frame
        out = core.process_frame(t_frame, np.zeros((480, 752), np.uint8))
        applied_us = 0 if not math.isfinite(offset_ms) else int(offset_ms * 1e3)
        assert core.time_offset_usec == applied_us
        left = sorted({t for t, _, _ in core._pending})
        # everything up to the exposure went in; everything after it waits
        assert left[0] == t_frame - applied_us + PERIOD_US
        assert left[-1] == t_frame + 100_000
        assert out.time_usec == t_frame  # the outputs keep the stamp as given
        if on:
            assert core.named_values()["VS_DT_MS"] == pytest.approx(applied_us * 1e-3)
    finally:
        core.close()


def test_the_params_carry_the_estimators_window():
    p = CompanionParams(time_offset_est=True)
    p = dataclasses.replace(p, time_offset=dataclasses.replace(p.time_offset, window_s=30.0))
    core = CompanionCore(CameraModel.load(default_calibration_path()), p,
                         threaded_mapper=False)
    try:
        assert core.time_offset is not None and core.time_offset.params.window_s == 30.0
    finally:
        core.close()


@pytest.mark.parametrize(("argv", "on"), [([], True), (["--time-offset-est", "on"], True),
                                          (["--time-offset-est", "off"], False)])
def test_the_command_line_switch(argv, on):
    from companion.daemon import build_parser, companion_params

    assert companion_params(build_parser().parse_args(argv)).time_offset_est is on


def test_a_bad_switch_value_is_refused_by_name(capsys):
    from companion.daemon import build_parser

    with pytest.raises(SystemExit):
        build_parser().parse_args(["--time-offset-est", "yes"])
    assert "--time-offset-est" in capsys.readouterr().err


def test_the_companion_recomputes_every_5_s():
    core = _core(True)
    try:
        est = core.time_offset
        assert est is not None and est.params.every_s == 5.0
        _feed(core, 0, 100_000)
        est.update(0)
        assert est._next_usec == 5_000_000
    finally:
        core.close()
