"""IMU integrator: interval means per consumer, so a stream slower than the IMU does not alias."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from autopilot_shim.flight import FlightCore, SensorInput
from autopilot_shim.imu_integrator import ImuIntegrator
from autopilot_shim.params import ParamStore
from autopilot_shim.telemetry import Telemetry
from wire.mav import mavlink

HIGHRES = mavlink.MAVLINK_MSG_ID_HIGHRES_IMU


def square_wave(k: int) -> float:
    """A specific force with a 10 ms period at 1 kHz: -9.7 for 5 samples, -9.9 for 5
    (mean -9.8). Sampled every 10 ms (or 30 ms) at a fixed phase it reads always -9.7 or
    always -9.9: a 0.1 m/s^2 bias."""
    return -9.7 if (k // 5) % 2 == 0 else -9.9


def test_first_read_is_the_latest_sample_then_each_read_is_the_mean_since_the_last():
    imu = ImuIntegrator()
    imu.update(0.001, 1000, (0.0, 0.0, -9.0), (0.1, 0.0, 0.0))
    mean, mark = imu.mean_since(None)
    assert mean.samples == 0 and mean.accel_frd_mps2 == (0.0, 0.0, -9.0)
    imu.update(0.001, 2000, (1.0, 0.0, -10.0), (0.3, 0.0, 0.0))
    imu.update(0.001, 3000, (3.0, 0.0, -12.0), (0.5, 0.0, 0.0))
    mean, mark = imu.mean_since(mark)
    assert mean.samples == 2 and mean.interval_s == pytest.approx(0.002)
    assert mean.accel_frd_mps2 == pytest.approx((2.0, 0.0, -11.0))
    assert mean.gyro_frd_rad_s == pytest.approx((0.4, 0.0, 0.0))
    # nothing new since: the latest sample again, not a division by zero
    again, _ = imu.mean_since(mark)
    assert again.samples == 0 and again.accel_frd_mps2 == (3.0, 0.0, -12.0)


def test_a_non_finite_sample_is_not_integrated():
    imu = ImuIntegrator()
    _, mark = imu.mean_since(None)
    imu.update(0.001, 1000, (0.0, 0.0, -9.8), (0.0, 0.0, 0.0))
    imu.update(0.001, 2000, (math.nan, 0.0, -9.8), (0.0, 0.0, 0.0))
    imu.update(0.001, 3000, (0.0, 0.0, -9.8), (0.0, 0.0, math.inf))
    imu.update(0.001, 4000, (0.0, 0.0, -9.6), (0.0, 0.0, 0.0))
    mean, _ = imu.mean_since(mark)
    assert mean.samples == 2
    assert mean.accel_frd_mps2 == pytest.approx((0.0, 0.0, -9.7))


@given(st.lists(st.integers(1, 60), min_size=1, max_size=30), st.integers(0, 19))
def test_the_mean_over_any_interval_is_the_mean_of_its_samples(gaps, phase):
    """Each read covers exactly the samples since the previous read, whatever the cadence."""
    imu = ImuIntegrator()
    k = phase
    imu.update(0.001, k * 1000, (0.0, 0.0, square_wave(k)), (0.0, 0.0, 0.0))
    _, mark = imu.mean_since(None)
    for gap in gaps:
        zs = []
        for _ in range(gap):
            k += 1
            zs.append(square_wave(k))
            imu.update(0.001, k * 1000, (0.0, 0.0, zs[-1]), (0.0, 0.0, 0.0))
        mean, mark = imu.mean_since(mark)
        assert mean.samples == gap
        assert mean.accel_frd_mps2[2] == pytest.approx(sum(zs) / gap, abs=1e-9)


def tick_square_wave(core: FlightCore, k: int) -> None:
    core.tick(SensorInput(time_usec=(k + 1) * 1000, accel_frd_mps2=(0.0, 0.0, square_wave(k)),
                          gyro_frd_rad_s=(0.0, 0.0, 0.0), mag_frd_gauss=(0.2, 0.0, 0.4),
                          mag_new=False, pressure_alt_m=488.0, baro_new=False))


def test_highres_imu_at_100_hz_reports_the_period_mean_not_an_aliased_sample():
    """GIVEN a 1 kHz specific force with a 10 ms square wave (mean -9.8 m/s^2)
    WHEN one link streams HIGHRES_IMU every 10 ms and another every 30 ms
    THEN each link's samples average to -9.8 within 1e-3 (one raw sample per 10 ms would
    read -9.7 or -9.9 at every send), and a one-off request gives the latest sample."""
    core = FlightCore(ParamStore())
    tel = Telemetry(core)
    fast: list[float] = []
    slow: list[float] = []
    for k in range(2000):
        tick_square_wave(core, k)
        if k % 10 == 3:
            fast.append(tel.build(HIGHRES, "onboard").zacc)
        if k % 30 == 7:
            slow.append(tel.build(HIGHRES, "gcs").zacc)
    # the first read of each link is its latest raw sample; every later one a 10 / 30 ms mean
    assert sum(fast[1:]) / len(fast[1:]) == pytest.approx(-9.8, abs=1e-3)
    assert sum(slow[1:]) / len(slow[1:]) == pytest.approx(-9.8, abs=1e-3)
    assert all(z == pytest.approx(-9.8, abs=1e-9) for z in fast[1:])  # whole periods
    assert tel.build(HIGHRES).zacc == square_wave(1999)
