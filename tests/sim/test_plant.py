"""JSBSim plant, motor model, sensors and disturbance schedule."""

import math

import numpy as np
import pytest

from sim.airframe import autopilot_params, load_airframe
from sim.environment import DisturbanceSchedule
from sim.plant import JsbsimPlant, WindConfig
from sim.rotor import RotorModel
from sim.scenario import Disturbance
from sim.sensors import Barometer, Imu, Magnetometer, pressure_altitude_m

AF = load_airframe("airframes/pelican.json")


@pytest.fixture(scope="module")
def plant():
    p = JsbsimPlant(AF)
    yield p
    p.close()


def test_vehicle_rests_on_the_ground_before_takeoff():
    p = JsbsimPlant(AF)
    for _ in range(2000):
        p.step([0.0] * 4, 0.0)
    t = p.truth()
    p.close()
    assert t.on_ground
    assert abs(t.vel_ned_mps[2]) < 1e-3
    # CG sits about the gear height above the ground (z is down, origin on the ground).
    assert -0.12 < t.pos_ned_m[2] < -0.08
    assert t.specific_force_frd_mps2[2] == pytest.approx(-9.80665, abs=0.05)


def test_hover_thrust_balances_gravity_in_the_air():
    p = JsbsimPlant(AF)
    w = AF.mass_kg * 9.80665
    # Lift off with extra thrust, then hold exactly the weight: vertical acceleration ~ 0.
    for _ in range(800):
        p.step([w * 1.3 / 4] * 4, 0.0)
    v0 = p.truth().vel_ned_mps[2]
    for _ in range(100):
        p.step([w / 4] * 4, 0.0)
    t = p.truth()
    p.close()
    assert not t.on_ground
    # What is left is the body drag (z axis) at the climb speed reached.
    v = -0.5 * (v0 + t.vel_ned_mps[2])
    c1, c2 = AF.drag.linear_ns_per_m[2], AF.drag.quadratic_ns2_per_m2[2]
    drag_accel = (c1 * v + c2 * v * v) / AF.mass_kg
    assert (t.vel_ned_mps[2] - v0) / 0.1 == pytest.approx(drag_accel, abs=0.1)


def test_yaw_torque_and_differential_thrust_rotate_the_body_the_right_way():
    p = JsbsimPlant(AF)
    w = AF.mass_kg * 9.80665
    for _ in range(500):
        p.step([w * 1.2 / 4] * 4, 0.0)
    # Rotor 0 is front right: more thrust there rolls left (negative p) and pitches up (+q).
    f = [w / 4 * 1.1, w / 4 * 0.9, w / 4, w / 4]
    for _ in range(50):
        p.step(f, 0.05)
    t = p.truth()
    p.close()
    assert t.rates_frd_rad_s[0] < -0.05
    assert t.rates_frd_rad_s[1] > 0.05
    # Positive yaw torque gives positive yaw rate (FRD): 0.05 N m / Izz for 50 ms.
    assert t.rates_frd_rad_s[2] == pytest.approx(0.05 / AF.inertia_kgm2[2] * 0.05, rel=0.1)


def test_disturbance_force_pushes_along_ned():
    p = JsbsimPlant(AF)
    w = AF.mass_kg * 9.80665
    for _ in range(500):
        p.step([w * 1.2 / 4] * 4, 0.0)
    for _ in range(200):
        p.step([w / 4] * 4, 0.0, (0.0, 5.0, 0.0))
    t = p.truth()
    p.close()
    # 5 N east on 1.3 kg for 0.2 s: about 0.77 m/s east, less a little drag.
    assert 0.6 < t.vel_ned_mps[1] < 0.8
    assert abs(t.vel_ned_mps[0]) < 0.05


def test_steady_wind_drags_the_vehicle_downwind():
    p = JsbsimPlant(AF, wind=WindConfig(steady_ned_mps=(5.0, 0.0, 0.0)))
    w = AF.mass_kg * 9.80665
    for _ in range(500):
        p.step([w * 1.2 / 4] * 4, 0.0)
    for _ in range(1000):
        p.step([w / 4] * 4, 0.0)
    t = p.truth()
    p.close()
    assert t.vel_ned_mps[0] > 0.2


def test_rotor_model_is_first_order_with_the_airframe_time_constant():
    r = RotorModel(AF)
    tau = AF.rotor.time_constant_s
    n = int(round(tau / 0.001))
    for _ in range(n):
        r.update(0.001, [1.0] * 4, True)
    w_max = AF.rotor.omega_max_rad_s
    w_min = AF.rotor.omega_min_rad_s
    assert r.omega_rad_s[0] == pytest.approx(w_max * (1 - math.exp(-1)), rel=0.02)
    for _ in range(20 * n):
        r.update(0.001, [1.0] * 4, True)
    assert r.thrust_n[0] == pytest.approx(AF.rotor.max_thrust_n, rel=1e-3)
    assert r.yaw_torque_nm == pytest.approx(0.0, abs=1e-9)  # two CW, two CCW
    r.update(10.0, [0.0] * 4, True)
    assert r.omega_rad_s[0] == pytest.approx(w_min)  # armed: idle
    r.update(10.0, [0.5] * 4, False)
    assert r.omega_rad_s[0] == pytest.approx(0.0, abs=1e-6)  # disarmed: stopped


def test_imu_noise_matches_the_datasheet_density_and_is_seeded():
    a = Imu(AF.imu, np.random.default_rng(3))
    b = Imu(AF.imu, np.random.default_rng(3))
    xs = []
    for _ in range(5000):
        acc, gyr = a.update(0.001, (0.0, 0.0, -9.81), (0.0, 0.0, 0.0))
        assert (acc, gyr) == b.update(0.001, (0.0, 0.0, -9.81), (0.0, 0.0, 0.0))
        xs.append(acc[0])
    std = np.std(xs)
    expected = AF.imu.accel_noise_density_mps2_per_sqrthz * math.sqrt(1000)
    assert std == pytest.approx(expected, rel=0.1)


def test_magnetometer_and_baro_sample_at_their_rates():
    mag = Magnetometer(AF.mag, np.random.default_rng(1))
    baro = Barometer(AF.baro, np.random.default_rng(2))
    n_mag = sum(mag.update(t * 1000, (1.0, 0.0, 0.0, 0.0)) for t in range(1000))
    n_baro = sum(baro.update(t * 1000, 95000.0, 10.0) for t in range(1000))
    assert n_mag == AF.mag.rate_hz
    assert n_baro == AF.baro.rate_hz
    assert mag.last[0] == pytest.approx(AF.mag.field_ned_gauss[0], abs=0.01)
    assert baro.pressure_pa == pytest.approx(95000.0, abs=10.0)


def test_pressure_altitude_is_isa():
    assert pressure_altitude_m(101325.0) == pytest.approx(0.0, abs=1e-6)
    assert pressure_altitude_m(89874.6) == pytest.approx(1000.0, abs=1.0)


def test_disturbance_schedule_applies_impulses_and_holds_in_hover_time():
    sched = DisturbanceSchedule((
        Disturbance(t_s=1.0, kind="impulse", axis=1, force_n=10.0, duration_s=0.1),
        Disturbance(t_s=2.0, kind="hold_force", axis=2, force_n=-3.0, duration_s=1.0),
        Disturbance(t_s=2.5, kind="gust", gust_ned_mps=(1.0, 0.0, 0.0), rise_s=1.0),
    ), t0_s=10.0)
    assert sched.update(10.5)[0] == (0.0, 0.0, 0.0)
    assert sched.update(11.05)[0] == (0.0, 10.0, 0.0)
    assert sched.update(11.2)[0] == (0.0, 0.0, 0.0)
    f, gusts = sched.update(12.6)
    assert f == (0.0, 0.0, -3.0) and len(gusts) == 1
    assert sched.update(12.7)[1] == []


def test_autopilot_params_describe_the_airframe_as_px4_control_allocation():
    p = autopilot_params(AF)
    assert p["CA_ROTOR_COUNT"] == 4
    assert p["CA_ROTOR0_PX"] > 0 and p["CA_ROTOR0_PY"] > 0
    assert p["CA_ROTOR0_KM"] > 0 and p["CA_ROTOR2_KM"] < 0  # CCW positive, CW negative
    assert sum(p[f"CA_ROTOR{i}_CT"] for i in range(4)) == pytest.approx(32.0, rel=0.01)


def test_imu_bias_random_walk_grows_with_the_datasheet_density():
    # 60 seeded IMUs, 4 s each: the spread of the gyro-bias change is density * sqrt(t).
    changes = []
    for seed in range(60):
        imu = Imu(AF.imu, np.random.default_rng(seed))
        imu.update(0.001, (0.0, 0.0, -9.81), (0.0, 0.0, 0.0))
        b0 = imu.gyro_bias_frd_rad_s[0]
        for _ in range(4000):
            imu.update(0.001, (0.0, 0.0, -9.81), (0.0, 0.0, 0.0))
        changes.append(imu.gyro_bias_frd_rad_s[0] - b0)
    expected = AF.imu.gyro_bias_random_walk_rad_s2_per_sqrthz * math.sqrt(4.0)
    assert np.std(changes) == pytest.approx(expected, rel=0.3)
