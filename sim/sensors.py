"""Sensor models driven by the simulated truth: IMU, magnetometer, pressure sensor.

Each model is a pure core ``update(dt_s, ...)`` fed from :class:`sim.plant.Truth`, seeded
through a ``numpy.random.Generator`` so a run is repeatable. White noise is drawn in
blocks (one numpy call per 1000 samples) because these models run at 1 kHz.

Noise figures are continuous-time densities (datasheet style); the discrete standard
deviation at rate f is ``density * sqrt(f)`` for white noise and ``density * sqrt(dt)``
per step for the bias random walks.
"""

from __future__ import annotations

import math

import numpy as np

from sim.airframe import BaroSpec, ImuSpec, MagSpec

Vec3 = tuple[float, float, float]

# International Standard Atmosphere, troposphere.
ISA_P0_PA = 101325.0
ISA_T0_K = 288.15
ISA_LAPSE_K_PER_M = 0.0065
ISA_EXP = 5.25588


def pressure_altitude_m(pressure_pa: float) -> float:
    """ISA pressure altitude [m] for a static pressure [Pa]."""
    return ISA_T0_K / ISA_LAPSE_K_PER_M * (1.0 - (pressure_pa / ISA_P0_PA) ** (1.0 / ISA_EXP))


def isa_pressure_pa(pressure_alt_m: float) -> float:
    """ISA static pressure [Pa] at a pressure altitude [m] (inverse of the above)."""
    return ISA_P0_PA * (1.0 - ISA_LAPSE_K_PER_M * pressure_alt_m / ISA_T0_K) ** ISA_EXP


class _Block:
    """Standard-normal numbers served one row at a time, refilled in blocks."""

    def __init__(self, rng: np.random.Generator, width: int, rows: int = 1000) -> None:
        self._rng = rng
        self._width = width
        self._rows = rows
        self._data: list[list[float]] = []
        self._i = 0

    def next(self) -> list[float]:
        if self._i >= len(self._data):
            self._data = self._rng.standard_normal((self._rows, self._width)).tolist()
            self._i = 0
        row = self._data[self._i]
        self._i += 1
        return row


class Imu:
    """Accelerometer and gyro: truth + bias (random walk) + white noise, body FRD.

    Noise and bias walk are drawn 1000 samples at a time (one numpy call and a cumulative
    sum), so a sample costs six additions in the 1 kHz loop.
    """

    BLOCK = 1000

    def __init__(self, spec: ImuSpec, rng: np.random.Generator, rate_hz: float = 1000.0) -> None:
        self.spec = spec
        self._rng = rng
        sa = spec.accel_bias_initial_mps2
        sg = spec.gyro_bias_initial_rad_s
        b = rng.standard_normal(6)
        self._bias = np.array([b[0] * sa, b[1] * sa, b[2] * sa, b[3] * sg, b[4] * sg, b[5] * sg])
        self._bias_rows: np.ndarray = self._bias[None, :]
        self._white = np.array([spec.accel_noise_density_mps2_per_sqrthz] * 3
                               + [spec.gyro_noise_density_rad_s_per_sqrthz] * 3) * math.sqrt(
                                   rate_hz)
        self._off: list[list[float]] = []
        self._i = 0

    def _refill(self, dt_s: float) -> None:
        n = self._rng.standard_normal((self.BLOCK, 12))
        rw = math.sqrt(dt_s)
        walk = np.array([self.spec.accel_bias_random_walk_mps3_per_sqrthz] * 3
                        + [self.spec.gyro_bias_random_walk_rad_s2_per_sqrthz] * 3) * rw
        bias = self._bias + np.cumsum(n[:, 6:] * walk, axis=0)
        self._bias = bias[-1].copy()
        self._bias_rows = bias
        self._off = (bias + n[:, :6] * self._white).tolist()
        self._i = 0

    @property
    def accel_bias_frd_mps2(self) -> Vec3:
        """Current accelerometer bias [m/s^2]."""
        b = self._bias_rows[max(0, self._i - 1)]
        return (float(b[0]), float(b[1]), float(b[2]))

    @property
    def gyro_bias_frd_rad_s(self) -> Vec3:
        """Current gyro bias [rad/s]."""
        b = self._bias_rows[max(0, self._i - 1)]
        return (float(b[3]), float(b[4]), float(b[5]))

    def update(self, dt_s: float, specific_force_frd_mps2: Vec3, rates_frd_rad_s: Vec3
               ) -> tuple[Vec3, Vec3]:
        """Return (accelerometer [m/s^2], gyro [rad/s]) for one sample."""
        if self._i >= len(self._off):
            self._refill(dt_s)
        o = self._off[self._i]
        self._i += 1
        f, w = specific_force_frd_mps2, rates_frd_rad_s
        return ((f[0] + o[0], f[1] + o[1], f[2] + o[2]),
                (w[0] + o[3], w[1] + o[4], w[2] + o[5]))


def rotate_world_to_body(q_wxyz: tuple[float, float, float, float], v: Vec3) -> Vec3:
    """Rotate a NED vector into body FRD with the body-to-NED quaternion ``q_wxyz``."""
    w, x, y, z = q_wxyz
    # R^T v with R the rotation matrix of q.
    r00 = 1 - 2 * (y * y + z * z)
    r01 = 2 * (x * y - w * z)
    r02 = 2 * (x * z + w * y)
    r10 = 2 * (x * y + w * z)
    r11 = 1 - 2 * (x * x + z * z)
    r12 = 2 * (y * z - w * x)
    r20 = 2 * (x * z - w * y)
    r21 = 2 * (y * z + w * x)
    r22 = 1 - 2 * (x * x + y * y)
    return (
        r00 * v[0] + r10 * v[1] + r20 * v[2],
        r01 * v[0] + r11 * v[1] + r21 * v[2],
        r02 * v[0] + r12 * v[1] + r22 * v[2],
    )


class Magnetometer:
    """Earth field rotated into the body frame plus white noise, at ``spec.rate_hz``."""

    def __init__(self, spec: MagSpec, rng: np.random.Generator) -> None:
        self.spec = spec
        self._noise = _Block(rng, 3, 200)
        self._period_usec = int(round(1e6 / spec.rate_hz))
        self._next_usec = 0
        self.last: Vec3 = (0.0, 0.0, 0.0)

    def due(self, time_usec: int) -> bool:
        """True when a sample is due at ``time_usec``."""
        return time_usec >= self._next_usec

    def update(self, time_usec: int, q_wxyz: tuple[float, float, float, float]) -> bool:
        """Take a new sample if one is due at ``time_usec``; returns True when it did."""
        if time_usec < self._next_usec:
            return False
        self._next_usec = time_usec + self._period_usec
        m = rotate_world_to_body(q_wxyz, self.spec.field_ned_gauss)
        n = self._noise.next()
        s = self.spec.noise_gauss
        self.last = (m[0] + s * n[0], m[1] + s * n[1], m[2] + s * n[2])
        return True


class Barometer:
    """Static pressure from JSBSim's atmosphere plus white noise and a slow drift.

    The drift is a random walk in pressure, as the paper's pressure sensor shows a slow
    bias (section IV-C); the companion's scale EKF estimates it as the state ``b``.
    ``alt_offset_m`` is a fault: the reading is shifted by this much pressure altitude [m]
    (a step in the sensor's output, set by the sim from the scenario's timeline).
    """

    def __init__(self, spec: BaroSpec, rng: np.random.Generator) -> None:
        self.spec = spec
        self._noise = _Block(rng, 3, 200)
        self._period_usec = int(round(1e6 / spec.rate_hz))
        self._dt_s = self._period_usec * 1e-6
        self._next_usec = 0
        self.drift_pa = 0.0
        self.pressure_pa = ISA_P0_PA
        self.temperature_degc = 15.0
        self.alt_offset_m = 0.0

    @property
    def pressure_alt_m(self) -> float:
        """ISA pressure altitude of the last sample [m]."""
        return pressure_altitude_m(self.pressure_pa)

    def due(self, time_usec: int) -> bool:
        """True when a sample is due at ``time_usec``."""
        return time_usec >= self._next_usec

    def update(self, time_usec: int, true_pressure_pa: float, true_temperature_degc: float
               ) -> bool:
        """Take a new sample if one is due at ``time_usec``; returns True when it did."""
        if time_usec < self._next_usec:
            return False
        self._next_usec = time_usec + self._period_usec
        n = self._noise.next()
        self.drift_pa += self.spec.drift_random_walk_pa_per_sqrts * math.sqrt(self._dt_s) * n[0]
        self.pressure_pa = true_pressure_pa + self.drift_pa + self.spec.noise_pa * n[1]
        if self.alt_offset_m != 0.0:
            self.pressure_pa = isa_pressure_pa(pressure_altitude_m(self.pressure_pa)
                                               + self.alt_offset_m)
        self.temperature_degc = true_temperature_degc + self.spec.temperature_noise_degc * n[2]
        return True
