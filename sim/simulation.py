"""The sim core: plant + motors + sensors + disturbances, one 1 ms step at a time.

No sockets here. ``Simulation.sensors()`` gives the HIL_SENSOR fields for the current
instant, ``Simulation.step(commands, armed)`` applies the autopilot's motor commands for
the next 1 ms. The daemon (``sim.daemon``) moves these over PX4's simulator protocol.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.airframe import Airframe
from sim.environment import DisturbanceSchedule
from sim.plant import JsbsimPlant, Truth
from sim.rotor import RotorModel
from sim.scenario import Scenario
from sim.sensors import Barometer, Imu, Magnetometer

# HIL_SENSOR fields_updated bits (MAVLink HIL_SENSOR_UPDATED_FLAGS).
UPDATED_ACCEL = 0b111
UPDATED_GYRO = 0b111 << 3
UPDATED_MAG = 0b111 << 6
UPDATED_BARO = (1 << 9) | (1 << 11) | (1 << 12)  # abs pressure, pressure alt, temperature


@dataclass(frozen=True)
class SensorSample:
    """One HIL_SENSOR worth of data (body FRD, SI units, pressure in hPa)."""

    time_usec: int
    accel_frd_mps2: tuple[float, float, float]
    gyro_frd_rad_s: tuple[float, float, float]
    mag_frd_gauss: tuple[float, float, float]
    abs_pressure_hpa: float
    pressure_alt_m: float
    temperature_degc: float
    fields_updated: int


class Simulation:
    """Deterministic sim core for one scenario and seed."""

    DT_S = JsbsimPlant.DT_S

    def __init__(self, af: Airframe, scenario: Scenario, seed: int) -> None:
        rng = np.random.default_rng(seed)
        self.af = af
        self.scenario = scenario
        self.plant = JsbsimPlant(af, scenario.home, scenario.wind, seed=seed)
        self.rotors = RotorModel(af)
        self.imu = Imu(af.imu, np.random.default_rng(rng.integers(2**63)))
        self.mag = Magnetometer(af.mag, np.random.default_rng(rng.integers(2**63)))
        self.baro = Barometer(af.baro, np.random.default_rng(rng.integers(2**63)))
        self.disturbances = DisturbanceSchedule(scenario.timeline, scenario.hover_start_s)
        self.push_ned_n: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._prepared_usec = -1
        self.truth: Truth = self.plant.truth()

    @property
    def time_usec(self) -> int:
        """Sim time [us] of the current instant."""
        return self.plant.time_usec

    def sensors(self) -> SensorSample:
        """Sample every sensor at the current instant (1 kHz IMU; mag and baro when due)."""
        t = self.truth
        acc, gyr = self.imu.update(self.DT_S, t.specific_force_frd_mps2, t.rates_frd_rad_s)
        flags = UPDATED_ACCEL | UPDATED_GYRO
        if self.mag.update(t.time_usec, t.q_wxyz):
            flags |= UPDATED_MAG
        if self.baro.update(t.time_usec, t.pressure_pa, t.temperature_degc):
            flags |= UPDATED_BARO
        return SensorSample(
            time_usec=t.time_usec,
            accel_frd_mps2=acc,
            gyro_frd_rad_s=gyr,
            mag_frd_gauss=self.mag.last,
            abs_pressure_hpa=self.baro.pressure_pa * 0.01,
            pressure_alt_m=self.baro.pressure_alt_m,
            temperature_degc=self.baro.temperature_degc,
            fields_updated=flags,
        )

    def prepare_step(self) -> None:
        """Work for the next step that does not need the motor commands (disturbances).

        The daemon calls it while the autopilot computes, to keep it off the lockstep's
        critical path; :meth:`step` calls it itself if it was not called.
        """
        push, gusts = self.disturbances.update(self.plant.time_usec * 1e-6)
        for g in gusts:
            self.plant.gust(g.gust_ned_mps, g.rise_s, g.hold_s)
        self.push_ned_n = push
        self._prepared_usec = self.plant.time_usec

    def step(self, commands: list[float] | tuple[float, ...], armed: bool) -> Truth:
        """Advance 1 ms with the given motor commands in [0, 1]; returns the new truth."""
        if self._prepared_usec != self.plant.time_usec:
            self.prepare_step()
        self.rotors.update(self.DT_S, commands, armed)
        self.plant.step(self.rotors.thrust_n, self.rotors.yaw_torque_nm, self.push_ned_n)
        self.truth = self.plant.truth()
        return self.truth

    def close(self) -> None:
        """Release the plant's files."""
        self.plant.close()
