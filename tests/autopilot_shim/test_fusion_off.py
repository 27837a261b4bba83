"""OBS_FUSION: the paper's observer (1, default) against no fusion (0, for comparison).

GIVEN a flight core with vision samples at 10 Hz
WHEN OBS_FUSION = 0
THEN the controller's position is the last vision sample held and its velocity the finite
     difference of the last two samples, constant between samples whatever the IMU reads;
AND with OBS_FUSION = 1 the estimate moves on at 1 kHz between samples (the observer).
"""

from __future__ import annotations

import pytest

from autopilot_shim.flight import G_MPS2, FlightCore, SensorInput
from autopilot_shim.params import PARAMS, ParamError, ParamStore


def imu(t_usec: int, accel_x_mps2: float = 0.0) -> SensorInput:
    """Level, at rest but for ``accel_x_mps2`` along body x (= north at zero yaw)."""
    return SensorInput(t_usec, (accel_x_mps2, 0.0, -G_MPS2), (0.0, 0.0, 0.0),
                       (0.21, 0.0, 0.43), True, 0.0, True)


def fly(fusion: int, samples: list[tuple[float, tuple[float, float, float], int]],
        until_s: float, accel_x_mps2: float = 0.0) -> FlightCore:
    """Tick a core at 1 kHz up to ``until_s``, feeding ``(t_s, pos, reset_counter)`` samples."""
    core = FlightCore(ParamStore({"OBS_FUSION": fusion}))
    todo = sorted(samples)
    t_usec = 1000
    while t_usec <= int(until_s * 1e6):
        core.tick(imu(t_usec, accel_x_mps2))
        while todo and int(todo[0][0] * 1e6) <= t_usec:
            ts, p, rc = todo.pop(0)
            assert core.position_input(int(ts * 1e6), p, rc)
        t_usec += 1000
    return core


def test_parameter_defaults_to_the_papers_fusion_and_is_bounded():
    p = PARAMS["OBS_FUSION"]
    assert (p.default, p.lo, p.hi, p.is_int) == (1, 0, 1, True)
    with pytest.raises(ParamError, match="OBS_FUSION"):
        ParamStore({"OBS_FUSION": 2})


@pytest.mark.parametrize("p1, p2", [
    ((0.0, 0.0, -1.4), (0.05, -0.02, -1.41)),
    ((1.0, 2.0, -3.0), (0.9, 2.1, -3.0)),
])
def test_fusion_off_holds_the_last_sample_and_differentiates(p1, p2):
    core = fly(0, [(0.5, p1, 0), (0.6, p2, 0)], until_s=0.68, accel_x_mps2=1.0)
    pos, vel = core.estimate()
    assert pos == pytest.approx(p2, abs=1e-12)
    assert vel == pytest.approx(tuple((b - a) / 0.1 for a, b in zip(p1, p2, strict=True)), abs=1e-9)
    assert core.status().pos_ned_m == pytest.approx(p2, abs=1e-12)


RAMP = [(0.1 * k, (0.1 * k, 0.0, -1.4), 0) for k in range(1, 11)]  # 1 m/s north, 10 Hz


def test_fusion_off_holds_between_samples():
    core = fly(0, RAMP, until_s=1.03, accel_x_mps2=1.0)
    early = core.estimate()
    for k in range(60):  # to 1.09 s, no new sample
        core.tick(imu(1_031_000 + 1000 * k, 1.0))
    assert core.estimate() == early == ((1.0, 0.0, -1.4), pytest.approx((1.0, 0.0, 0.0)))


def test_fusion_on_moves_between_samples():
    core = fly(1, RAMP, until_s=1.03)
    p_early, v_early = core.estimate()
    for k in range(60):
        core.tick(imu(1_031_000 + 1000 * k))
    p_late, _ = core.estimate()
    assert v_early[0] > 0.5  # the observer has picked up the motion
    assert p_late[0] - p_early[0] > 0.02  # and carries it on at 1 kHz between samples


def test_fusion_off_velocity_restarts_on_a_vslam_reset():
    core = fly(0, [(0.5, (0.0, 0.0, -1.4), 0), (0.6, (0.5, 0.0, -1.4), 1)], until_s=0.65)
    pos, vel = core.estimate()
    assert pos == pytest.approx((0.5, 0.0, -1.4))
    assert vel == (0.0, 0.0, 0.0)  # a new map: no difference across the jump


def test_fusion_switch_applies_in_flight():
    core = fly(1, RAMP, until_s=1.05)
    fused = core.estimate()
    core.params.set("OBS_FUSION", 0)
    core.apply_params()
    assert core.estimate() != fused
    assert core.estimate()[0] == (1.0, 0.0, -1.4)
    core.params.set("OBS_FUSION", 1)
    core.apply_params()
    assert core.estimate() == fused
