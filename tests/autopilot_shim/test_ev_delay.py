"""The vision stamps' lag: a fixed OBS_EV_DELAY, and the in-flight estimate OBS_EV_DLY_EST.

GIVEN a vehicle rocking about all three axes (body rates of a few tenths of a rad/s) and
      vision attitudes at 10 Hz whose stamps lag the true instant by a known offset
WHEN the online estimator is fed the 1 kHz gyro and the vision attitudes
THEN after a window it reports the offset within 2 ms, observable; a still vehicle gives
     none (NaN), and a later still window keeps the offset found before;
AND the flight core applies each position input at its stamp minus the lag: OBS_EV_DELAY
    when the estimate is off or has found nothing, the estimate once it has.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot_shim.flight import G_MPS2, FlightCore, SensorInput
from autopilot_shim.params import PARAMS, ParamError, ParamStore
from autopilot_shim.quat import quat_integrate_body_rate
from vision.time_offset import OnlineDelayEstimator, OnlineDelayParams


def body_rates(t_s: float, amp_rad_s: float) -> tuple[float, float, float]:
    """Incommensurate sines on the three axes [rad/s] (a vehicle rocking in gusts)."""
    return (amp_rad_s * math.sin(2 * math.pi * 0.7 * t_s),
            amp_rad_s * math.sin(2 * math.pi * 1.13 * t_s + 1.0),
            0.5 * amp_rad_s * math.sin(2 * math.pi * 0.31 * t_s + 2.0))


def feed(est: OnlineDelayEstimator, offset_s: float, t0_s: float, t1_s: float,
         amp_rad_s: float, q: tuple[float, float, float, float]
         ) -> tuple[float, float, float, float]:
    """1 kHz gyro and 10 Hz vision (stamped ``offset_s`` late) over [t0, t1); the attitude
    at the end."""
    n = int(round((t1_s - t0_s) * 1000))
    vis_due = []
    for k in range(n):
        t = t0_s + (k + 1) * 1e-3
        w = body_rates(t - 0.5e-3, amp_rad_s)  # the rate over the millisecond
        q = quat_integrate_body_rate(q, w, 1e-3)
        t_us = int(round(t * 1e6))
        est.add_gyro(t_us, 1e-3, w)
        if t_us % 100_000 == 0:
            vis_due.append((t_us + int(round(offset_s * 1e6)), q))
        while vis_due and vis_due[0][0] <= t_us:
            ts, qv = vis_due.pop(0)
            est.add_vision(ts, qv, 0)
        est.update(t_us)
    return q


@pytest.mark.parametrize("offset_ms", [0, 20, 50, 100])
def test_the_online_estimate_finds_the_offset_to_2_ms(offset_ms):
    est = OnlineDelayEstimator(OnlineDelayParams(window_s=15.0))
    feed(est, offset_ms * 1e-3, 0.0, 22.0, 0.4, (1.0, 0.0, 0.0, 0.0))
    assert est.accepted >= 1
    assert abs(est.delay_s * 1e3 - offset_ms) <= 2.0, est.last
    assert est.last is not None and est.last.observable


def test_a_still_vehicle_gives_no_estimate_and_a_found_one_is_kept_through_stillness():
    est = OnlineDelayEstimator(OnlineDelayParams(window_s=12.0))
    q = feed(est, 0.05, 0.0, 16.0, 0.0, (1.0, 0.0, 0.0, 0.0))
    assert est.estimates >= 1 and est.accepted == 0 and math.isnan(est.delay_s)
    q = feed(est, 0.05, 16.0, 34.0, 0.4, q)
    found = est.delay_s
    assert abs(found - 0.05) <= 0.002
    q = feed(est, 0.05, 34.0, 47.0, 0.0, q)  # the window slides past the motion
    n, kept = est.accepted, est.delay_s
    assert abs(kept - 0.05) <= 0.002
    feed(est, 0.05, 47.0, 60.0, 0.0, q)
    assert est.accepted == n and est.delay_s == kept  # still windows change nothing
    assert est.last is not None and not est.last.observable


def test_vision_without_an_attitude_is_not_taken():
    est = OnlineDelayEstimator()
    est.add_vision(100_000, (math.nan,) * 4, 0)
    assert len(est._vision) == 0


def level(t_usec: int) -> SensorInput:
    return SensorInput(t_usec, (0.0, 0.0, -G_MPS2), (0.0, 0.0, 0.0), (0.21, 0.0, 0.43),
                       True, 0.0, True)


@pytest.mark.parametrize("delay_ms", [0.0, 40.0, 120.0])
def test_the_core_applies_a_position_at_its_stamp_minus_obs_ev_delay(delay_ms):
    core = FlightCore(ParamStore({"OBS_EV_DELAY": delay_ms}))
    for k in range(1, 401):
        core.tick(level(k * 1000))
    assert core.ev_delay_usec == int(delay_ms * 1e3)
    assert core.position_input(390_000, (0.1, 0.2, -1.0), 0, (1.0, 0.0, 0.0, 0.0))
    assert core.obs.last_measurement_usec == 390_000 - int(delay_ms * 1e3)


def test_the_core_takes_the_online_estimate_over_obs_ev_delay_once_found():
    core = FlightCore(ParamStore({"OBS_EV_DELAY": 10.0, "OBS_EV_DLY_EST": 1,
                                  "OBS_EV_DLY_WIN": 12.0}))
    assert core.ev_delay_usec == 10_000  # nothing found yet: the fixed value
    core.ev_delay.delay_s = 0.062  # as an observable window would have set it
    assert core.ev_delay_usec == 62_000
    core.params.set("OBS_EV_DLY_EST", 0)
    core.apply_params()
    assert core.ev_delay_usec == 10_000


def test_the_core_feeds_the_estimator_only_when_it_is_on():
    off = FlightCore(ParamStore({}))
    on = FlightCore(ParamStore({"OBS_EV_DLY_EST": 1}))
    for core in (off, on):
        for k in range(1, 201):
            core.tick(level(k * 1000))
        core.position_input(150_000, (0.0, 0.0, -1.0), 0, (1.0, 0.0, 0.0, 0.0))
    assert len(off.ev_delay._gyro) == 0 and len(off.ev_delay._vision) == 0
    assert len(on.ev_delay._gyro) == 40 and len(on.ev_delay._vision) == 1  # 200 Hz means


def test_the_parameters_are_bounded_and_default_to_the_stamps_as_sent():
    assert PARAMS["OBS_EV_DELAY"].default == 0.0 and PARAMS["OBS_EV_DLY_EST"].default == 0
    for bad in ({"OBS_EV_DELAY": 400.0}, {"OBS_EV_DLY_EST": 2}, {"OBS_EV_DLY_WIN": 5.0}):
        with pytest.raises(ParamError, match=next(iter(bad))):
            ParamStore(bad)


def test_an_estimate_from_motion_is_deterministic():
    runs = []
    for _ in range(2):
        est = OnlineDelayEstimator(OnlineDelayParams(window_s=12.0))
        feed(est, 0.03, 0.0, 14.0, 0.3, (1.0, 0.0, 0.0, 0.0))
        runs.append(est.delay_s)
    assert runs[0] == runs[1] and np.isfinite(runs[0])
