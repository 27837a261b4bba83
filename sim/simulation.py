"""The sim core: plant + motors + sensors + disturbances, one 1 ms step at a time.

No sockets here. ``Simulation.sensors()`` gives the HIL_SENSOR fields for the current
instant, ``Simulation.step(commands, armed)`` applies the autopilot's motor commands for
the next 1 ms. The daemon (``sim.daemon``) moves these over PX4's simulator protocol.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from sim.airframe import Airframe
from sim.environment import DisturbanceSchedule
from sim.jsbsim_model import FT_PER_M
from sim.mag_realism import RealisticMag, field_magnitude_gauss, reference_shaft_power_w
from sim.plant import G0_MPS2, JsbsimPlant, Truth
from sim.realism import RealismProfile, RealisticBaro, RealisticImu
from sim.rotor import RotorModel
from sim.scenario import Scenario
from sim.sensors import Barometer, Imu, Magnetometer
from sim.turbulence import DrydenParams, DrydenTurbulence
from sim.vehicle import RealisedVehicle, RealisticRotors, realise

KG_M3_PER_SLUG_FT3 = 515.378818

#: the turbulence's stream of the run's seed (``default_rng([seed, TURBULENCE_STREAM])``)
TURBULENCE_STREAM = 0x7475726275

# HIL_SENSOR fields_updated bits (MAVLink HIL_SENSOR_UPDATED_FLAGS).
UPDATED_ACCEL = 0b111
UPDATED_GYRO = 0b111 << 3
UPDATED_MAG = 0b111 << 6
UPDATED_BARO = (1 << 9) | (1 << 11) | (1 << 12)  # abs pressure, pressure alt, temperature


class SensorSample(NamedTuple):
    """One HIL_SENSOR worth of data (body FRD, SI units, pressure in hPa); a named tuple,
    not a frozen dataclass: one is made per 1 kHz step (a frozen dataclass's ``__init__``
    costs several times a tuple's)."""

    time_usec: int
    accel_frd_mps2: tuple[float, float, float]
    gyro_frd_rad_s: tuple[float, float, float]
    mag_frd_gauss: tuple[float, float, float]
    abs_pressure_hpa: float
    pressure_alt_m: float
    temperature_degc: float
    fields_updated: int


class Simulation:
    """Deterministic sim core for one scenario and seed.

    ``yaw0_rad``: the heading at the start [rad, from north towards east].
    ``realism``: a realism profile (:mod:`sim.realism`) whose effects act on the sensors;
    None (``--realism ideal``) leaves them as :mod:`sim.sensors` has them, bit for bit (the
    realism draws its randoms from a generator seeded after the sensors' own).
    """

    DT_S = JsbsimPlant.DT_S

    def __init__(self, af: Airframe, scenario: Scenario, seed: int,
                 realism: RealismProfile | None = None, yaw0_rad: float = 0.0) -> None:
        rng = np.random.default_rng(seed)
        self.af = af
        self.scenario = scenario
        self.imu = Imu(af.imu, np.random.default_rng(rng.integers(2**63)))
        self.mag = Magnetometer(af.mag, np.random.default_rng(rng.integers(2**63)))
        self.baro = Barometer(af.baro, np.random.default_rng(rng.integers(2**63)))
        self.realism = realism
        self.real_imu: RealisticImu | None = None
        self.real_baro: RealisticBaro | None = None
        if realism is not None:
            real_rng = np.random.default_rng(rng.integers(2**63))
            self.real_imu = RealisticImu(self.imu, realism.imu,
                                         np.random.default_rng(real_rng.integers(2**63)),
                                         len(af.rotors), 1.0 / self.DT_S,
                                         af.hover_rotor_speed_rad_s)
            self.real_baro = RealisticBaro(self.baro, realism.baro,
                                           np.random.default_rng(real_rng.integers(2**63)))
            veh_rng = np.random.default_rng(real_rng.integers(2**63))
        #: the vehicle the plant flies (None: the nominal airframe, ideal rotors)
        self.vehicle: RealisedVehicle | None = None
        self.rotors: RotorModel | RealisticRotors
        if realism is not None and realism.vehicle is not None and realism.vehicle.any_enabled:
            self.vehicle = realise(af, realism.vehicle, veh_rng)
            self.plant = JsbsimPlant(self.vehicle.plant_airframe(af), scenario.home,
                                     scenario.wind, seed=seed, yaw0_rad=yaw0_rad, wrench=True)
            self.rotors = RealisticRotors(af, realism.vehicle, self.vehicle,
                                          np.random.default_rng(veh_rng.integers(2**63)))
        else:
            self.plant = JsbsimPlant(af, scenario.home, scenario.wind, seed=seed,
                                     yaw0_rad=yaw0_rad)
            self.rotors = RotorModel(af)
        #: the magnetometer's calibration residuals and motor interference (None: none)
        self.real_mag: RealisticMag | None = None
        if realism is not None and realism.mag is not None and realism.mag.any_enabled:
            # seeded after every other realism draw, so a profile without ``mag`` flies the
            # same vehicle and sensors it always did
            mag_rng = np.random.default_rng(real_rng.integers(2**63))
            self.real_mag = RealisticMag(
                realism.mag, field_magnitude_gauss(af.mag.field_ned_gauss), mag_rng,
                *self._mag_reference(realism))
        self.disturbances = DisturbanceSchedule(scenario.timeline, scenario.hover_start_s)
        wind = scenario.wind
        #: the MIL-F-8785C turbulence (None: the scenario has none); its own stream of the
        #: seed, so the other draws are those of a scenario without turbulence
        self.turbulence: DrydenTurbulence | None = None
        if wind.turbulent:
            self.turbulence = DrydenTurbulence(
                DrydenParams(wind.turbulence_wind_at_6m_mps),
                np.random.default_rng([seed & 0x7FFFFFFFFFFFFFFF, TURBULENCE_STREAM]))
        self._wind_ned = tuple(float(v) for v in wind.steady_ned_mps)
        self._wind_azimuth_rad = math.atan2(self._wind_ned[1], self._wind_ned[0])
        self.push_ned_n: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._prepared_usec = -1
        self._truth: Truth | None = self.plant.truth()
        self._imu = self.plant.imu_truth()

    @property
    def truth(self) -> Truth:
        """Ground truth of the current instant (computed once per step, on first use).

        The IMU path does not need it: the daemon sends HIL_SENSOR first and reads the
        truth while the autopilot computes.
        """
        if self._truth is None:
            self._truth = self.plant.truth()
        return self._truth

    @property
    def time_usec(self) -> int:
        """Sim time [us] of the current instant."""
        return self.plant.time_usec

    def sensors(self) -> SensorSample:
        """Sample every sensor at the current instant (1 kHz IMU; mag and baro when due)."""
        now = self.plant.time_usec
        sf, rates = self._imu
        if self.real_imu is None:
            acc, gyr = self.imu.update(self.DT_S, sf, rates)
        else:
            acc, gyr = self.real_imu.update(self.DT_S, sf, rates, self.rotors.omega_rad_s)
        flags = UPDATED_ACCEL | UPDATED_GYRO
        if self.mag.due(now) and self.mag.update(now, self.truth.q_wxyz):
            flags |= UPDATED_MAG
            if self.real_mag is not None:
                self.mag.last = self.real_mag.apply(self.mag.last, *self._load())
        if self.baro.due(now):
            self.baro.alt_offset_m = self.disturbances.baro_offset_m(now * 1e-6)
            p_pa, t_degc = self.plant.air_data if self._truth is None else (
                self._truth.pressure_pa, self._truth.temperature_degc)
            if self.real_baro is None:
                taken = self.baro.update(now, p_pa, t_degc)
            else:
                taken = self.real_baro.update(now, p_pa, t_degc, *self._baro_air())
            if taken:
                flags |= UPDATED_BARO
        baro = self.baro
        # positional: a named tuple's keyword construction costs more (1 kHz)
        return SensorSample(now, acc, gyr, self.mag.last, baro.pressure_pa * 0.01,
                            baro.pressure_alt_m, baro.temperature_degc, flags)

    def _mag_reference(self, realism: RealismProfile) -> tuple[float, float | None]:
        """The magnetometer interference's reference load: (the rotors' shaft power at the
        reference throttle [W], the pack's current there [A] or None without a battery)."""
        assert realism.mag is not None
        af = self.af
        kq = (list(self.vehicle.torque_coeff_nm_per_rad2s2) if self.vehicle is not None
              else [af.rotor.torque_coeff_nm_per_rad2s2] * len(af.rotors))
        p_w = reference_shaft_power_w(kq, af.rotor.omega_max_rad_s,
                                      realism.mag.reference_throttle)
        battery = self.rotors.battery if isinstance(self.rotors, RealisticRotors) else None
        if battery is None:
            return p_w, None
        return p_w, battery.spec.load_point(p_w, 1.0)[1]  # a full pack

    def _load(self) -> tuple[float, float | None]:
        """The rotors' shaft power now [W] and the pack's current [A] (None: no battery)."""
        if isinstance(self.rotors, RealisticRotors):
            battery = self.rotors.battery
            return (self.rotors.shaft_power_w,
                    None if battery is None else battery.current_a)
        kq = self.af.rotor.torque_coeff_nm_per_rad2s2  # the ideal rotors: nominal coefficient
        return sum(kq * abs(w) ** 3 for w in self.rotors.omega_rad_s), None

    def _baro_air(self) -> tuple[float, float, float]:
        """What the barometer's realism needs: (total thrust / weight, true airspeed [m/s],
        air density [kg/m^3]); the air data only when the airspeed effect is on."""
        w = self.af.mass_kg * G0_MPS2
        ratio = sum(self.rotors.thrust_n) / w
        assert self.realism is not None
        if not self.realism.baro.airspeed_error_enabled:
            return ratio, 0.0, 1.225
        fdm = self.plant.fdm
        return (ratio, fdm["velocities/vt-fps"] / FT_PER_M,
                fdm["atmosphere/rho-slugs_ft3"] * KG_M3_PER_SLUG_FT3)

    def vision_blocked(self, time_usec: int) -> bool:
        """True while the scenario's timeline has a vision dropout on at ``time_usec``."""
        return self.disturbances.vision_blocked(time_usec * 1e-6)

    def prepare_step(self) -> None:
        """Work for the next step that does not need the motor commands (disturbances).

        The daemon calls it while the autopilot computes, to keep it off the lockstep's
        critical path; :meth:`step` calls it itself if it was not called.
        """
        push, gusts = self.disturbances.update(self.plant.time_usec * 1e-6)
        for g in gusts:
            self.plant.gust(g.gust_ned_mps, g.rise_s, g.hold_s)
        self.push_ned_n = push
        turb = self.turbulence
        if turb is not None:
            tr = self.truth
            v, w = tr.vel_ned_mps, self._wind_ned
            airspeed = math.sqrt((v[0] - w[0]) ** 2 + (v[1] - w[1]) ** 2 + (v[2] - w[2]) ** 2)
            self.plant.set_gust_ned(turb.update(self.DT_S, -tr.pos_ned_m[2], airspeed,
                                                self._wind_azimuth_rad))
        self._prepared_usec = self.plant.time_usec

    def step(self, commands: list[float] | tuple[float, ...], armed: bool) -> None:
        """Advance 1 ms with the given motor commands in [0, 1] (truth: :attr:`truth`)."""
        if self._prepared_usec != self.plant.time_usec:
            self.prepare_step()
        rotors = self.rotors
        if isinstance(rotors, RotorModel):
            rotors.update(self.DT_S, commands, armed)
            self.plant.step(rotors.thrust_n, rotors.yaw_torque_nm, self.push_ned_n)
        else:
            air = (self.plant.air_velocity_frd_mps()
                   if rotors.cfg.drag_enabled or rotors.cfg.inflow_enabled else (0.0,) * 3)
            rotors.update(self.DT_S, commands, armed, air, self._imu[1])
            self.plant.step(rotors.thrust_n, rotors.yaw_torque_nm, self.push_ned_n,
                            rotors.force_frd_n, rotors.moment_frd_nm)
        self._imu = self.plant.imu_truth()
        self._truth = None

    def close(self) -> None:
        """Release the plant's files."""
        self.plant.close()
