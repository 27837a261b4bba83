"""Plant step rate: this sim's 1 ms step against RotorPy's, same airframe, same step.

Subjects, each stepped 1 ms at a time on ``airframes/pelican.json`` (loaded with
:func:`sim.airframe.load_airframe`), airborne, at hover thrust:

* ``plant``: :class:`sim.rotor.RotorModel` (first-order motors) + ``JsbsimPlant.step`` +
  ``JsbsimPlant.truth()``: motors, rigid body, atmosphere, drag and the full state out, the
  same work as one RotorPy ``Multirotor.step``;
* ``simulation``: one :class:`sim.simulation.Simulation` step as the daemon runs it:
  ``sensors()`` (IMU, mag, baro with their noise), ``step()`` and the truth;
* baseline ``rotorpy``: RotorPy's ``Multirotor.step(state, {"cmd_motor_speeds": ...},
  0.001)`` with its default integrator (``scipy.integrate.solve_ivp``, RK45), aero on, the
  Pelican's mass, inertia, rotor positions and directions, thrust and torque coefficients,
  rotor limits and motor time constant (converted to RotorPy's FLU body frame; its
  parasitic drag is the Pelican's quadratic drag, its rotor drag ``k_d``/``k_z`` is chosen
  so that at hover it equals the Pelican's linear drag);
* reference ``numpy_rk4``: a plain numpy rigid-body quadrotor (motors, thrust, body drag,
  Euler's equations, quaternion kinematics) integrated with one classic RK4 step per 1 ms,
  written here. It is the baseline when RotorPy is not installed (then the ``rotorpy``
  figures are NaN and ``rotorpy_available`` is 0).

The subjects are timed in interleaved rounds (the CPU is shared) and each keeps its best
round. Figures: steps per second of each and the ratios to RotorPy and to the numpy RK4.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from sim.airframe import Airframe, load_airframe
from sim.plant import JsbsimPlant
from sim.rotor import RotorModel
from sim.scenario import Scenario
from sim.simulation import Simulation

AIRFRAME = Path(__file__).resolve().parent.parent / "airframes" / "pelican.json"
DT_S = 0.001
G_MPS2 = 9.80665


def hover_omega_rad_s(af: Airframe) -> float:
    """Rotor speed at which the rotors carry the weight [rad/s]."""
    return math.sqrt(af.mass_kg * G_MPS2 / (len(af.rotors) * af.rotor.thrust_coeff_n_per_rad2s2))


def rotorpy_params(af: Airframe) -> dict[str, Any]:
    """RotorPy ``quad_params`` for ``af`` (RotorPy's body frame is FLU: x fwd, y left, z up).

    Rotor hubs convert FRD -> FLU as (x, -y, -z). A rotor's reaction torque about FRD z is
    ``yaw_sign * k_q w^2`` (positive for CCW rotors), so about FLU z it is the opposite:
    RotorPy's ``rotor_directions`` is ``-yaw_sign``.
    """
    w_hover = hover_omega_rad_s(af)
    n = len(af.rotors)
    lin = af.drag.linear_ns_per_m
    quad = af.drag.quadratic_ns2_per_m2
    ixx, iyy, izz = af.inertia_kgm2
    return {
        "mass": af.mass_kg, "Ixx": ixx, "Iyy": iyy, "Izz": izz,
        "Ixy": 0.0, "Iyz": 0.0, "Ixz": 0.0,
        "num_rotors": n,
        "rotor_radius": 0.0254 * af.rotor.diameter_in / 2.0
        if not math.isnan(af.rotor.diameter_in) else 0.127,
        "rotor_pos": {f"r{i + 1}": np.array([r.pos_frd_m[0], -r.pos_frd_m[1], -r.pos_frd_m[2]])
                      for i, r in enumerate(af.rotors)},
        "rotor_directions": np.array([-r.yaw_sign for r in af.rotors]),
        "rI": np.zeros(3),
        "c_Dx": quad[0], "c_Dy": quad[1], "c_Dz": quad[2],
        "k_eta": af.rotor.thrust_coeff_n_per_rad2s2,
        "k_m": af.rotor.torque_coeff_nm_per_rad2s2,
        # H force -k_d w v summed over the rotors equals the linear body drag at hover
        "k_d": lin[0] / (n * w_hover), "k_z": lin[2] / (n * w_hover),
        "k_h": 0.0, "k_flap": 0.0,
        "tau_m": af.rotor.time_constant_s,
        "rotor_speed_min": af.rotor.omega_min_rad_s,
        "rotor_speed_max": af.rotor.omega_max_rad_s,
        "motor_noise_std": 0.0,
    }


class NumpyQuad:
    """Plain numpy quadrotor: state [pos NED (3), vel NED (3), q_wxyz (4), rates FRD (3),
    rotor speeds (n)], one RK4 step per :meth:`step` (``dt_s`` [s], commanded rotor speeds
    [rad/s], shape (n,))."""

    def __init__(self, af: Airframe) -> None:
        self.m = af.mass_kg
        self.inertia = np.diag(af.inertia_kgm2)
        self.inv_inertia = np.diag([1.0 / v for v in af.inertia_kgm2])
        self.pos = np.array([r.pos_frd_m for r in af.rotors])
        self.signs = np.array([r.yaw_sign for r in af.rotors])
        self.kt = af.rotor.thrust_coeff_n_per_rad2s2
        self.kq = af.rotor.torque_coeff_nm_per_rad2s2
        self.tau = af.rotor.time_constant_s
        self.c1 = np.array(af.drag.linear_ns_per_m)
        self.c2 = np.array(af.drag.quadratic_ns2_per_m2)
        n = len(af.rotors)
        w = hover_omega_rad_s(af)
        self.state = np.concatenate([[0.0, 0.0, -1.4], np.zeros(3), [1.0, 0.0, 0.0, 0.0],
                                     np.zeros(3), np.full(n, w)])

    @staticmethod
    def _rot(q: np.ndarray) -> np.ndarray:
        w, x, y, z = q
        return np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])

    def _deriv(self, s: np.ndarray, cmd: np.ndarray) -> np.ndarray:
        v, q, om, w = s[3:6], s[6:10], s[10:13], s[13:]
        r = self._rot(q)
        thrust = self.kt * w * w
        v_body = r.T @ v
        f_body = np.array([0.0, 0.0, -thrust.sum()]) - self.c1 * v_body \
            - self.c2 * v_body * np.abs(v_body)
        m_body = np.cross(self.pos, np.column_stack([np.zeros_like(thrust),
                                                     np.zeros_like(thrust), -thrust])).sum(0)
        m_body[2] += float(self.signs @ (self.kq * w * w))
        acc = r @ f_body / self.m + np.array([0.0, 0.0, G_MPS2])
        om_dot = self.inv_inertia @ (m_body - np.cross(om, self.inertia @ om))
        qw, qx, qy, qz = q
        p, qq, rr = om
        q_dot = 0.5 * np.array([-qx * p - qy * qq - qz * rr, qw * p + qy * rr - qz * qq,
                                qw * qq - qx * rr + qz * p, qw * rr + qx * qq - qy * p])
        return np.concatenate([v, acc, q_dot, om_dot, (cmd - w) / self.tau])

    def step(self, dt_s: float, cmd_rad_s: np.ndarray) -> np.ndarray:
        """Advance ``dt_s`` with constant commanded rotor speeds; returns the new state."""
        s = self.state
        k1 = self._deriv(s, cmd_rad_s)
        k2 = self._deriv(s + 0.5 * dt_s * k1, cmd_rad_s)
        k3 = self._deriv(s + 0.5 * dt_s * k2, cmd_rad_s)
        k4 = self._deriv(s + dt_s * k3, cmd_rad_s)
        s = s + dt_s / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        s[6:10] /= np.linalg.norm(s[6:10])
        self.state = s
        return s


@contextlib.contextmanager
def quiet_stdout() -> Iterator[None]:
    """Silence file descriptor 1 (JSBSim prints its banner from C++ when it loads)."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def _timed(step: Callable[[], Any], n: int) -> float:
    """Steps per second of ``n`` calls of ``step``."""
    t0 = time.perf_counter()
    for _ in range(n):
        step()
    return n / (time.perf_counter() - t0)


def _plant_subject(af: Airframe) -> Callable[[], Any]:
    plant = JsbsimPlant(af)
    rotors = RotorModel(af)
    climb = [min(1.0, af.hover_command * 1.05)] * len(af.rotors)
    for _ in range(1500):  # lift off the skids: every measured step is airborne
        rotors.update(DT_S, climb, True)
        plant.step(rotors.thrust_n, rotors.yaw_torque_nm)
    hover = [af.hover_command] * len(af.rotors)

    def step() -> Any:
        rotors.update(DT_S, hover, True)
        plant.step(rotors.thrust_n, rotors.yaw_torque_nm)
        return plant.truth()

    return step


def _simulation_subject(af: Airframe) -> Callable[[], Any]:
    sim = Simulation(af, Scenario(name="bench", takeoff_alt_m=1.0, hover_s=1.0), seed=1)
    climb = [min(1.0, af.hover_command * 1.05)] * len(af.rotors)
    for _ in range(1500):
        sim.sensors()
        sim.step(climb, True)
    hover = [af.hover_command] * len(af.rotors)

    def step() -> Any:
        sim.sensors()
        sim.step(hover, True)
        return sim.truth

    return step


def _rotorpy_subject(af: Airframe) -> Callable[[], Any] | None:
    try:
        from rotorpy.vehicles.multirotor import Multirotor
    except ImportError:
        return None
    w = hover_omega_rad_s(af)
    n = len(af.rotors)
    state = {"x": np.array([0.0, 0.0, 1.4]), "v": np.zeros(3), "q": np.array([0.0, 0.0, 0.0, 1.0]),
             "w": np.zeros(3), "wind": np.zeros(3), "rotor_speeds": np.full(n, w)}
    vehicle = Multirotor(rotorpy_params(af), initial_state=state,
                         control_abstraction="cmd_motor_speeds", aero=True)
    control = {"cmd_motor_speeds": np.full(n, w)}
    box = [state]

    def step() -> Any:
        box[0] = vehicle.step(box[0], control, DT_S)
        return box[0]

    return step


def _numpy_subject(af: Airframe) -> Callable[[], Any]:
    quad = NumpyQuad(af)
    cmd = np.full(len(af.rotors), hover_omega_rad_s(af))
    return lambda: quad.step(DT_S, cmd)


def run(n_fast: int = 10000, n_slow: int = 1000, rounds: int = 3,
        airframe: str | Path = AIRFRAME) -> dict[str, float]:
    """Measure and return the figures (see the module docstring).

    ``n_fast`` steps per round for this sim's plant and simulation, ``n_slow`` for RotorPy
    and the numpy RK4 (each is 10-100 x slower); ``rounds`` interleaved rounds.
    """
    af = load_airframe(airframe)
    with quiet_stdout():
        subjects: dict[str, tuple[Callable[[], Any] | None, int]] = {
            "plant": (_plant_subject(af), n_fast),
            "simulation": (_simulation_subject(af), n_fast),
            "rotorpy": (_rotorpy_subject(af), n_slow),
            "numpy_rk4": (_numpy_subject(af), n_slow),
        }
    best = {k: math.nan for k in subjects}
    for _ in range(rounds):
        for k, (step, n) in subjects.items():
            if step is None:
                continue
            rate = _timed(step, n)
            best[k] = rate if math.isnan(best[k]) else max(best[k], rate)
    out: dict[str, float] = {
        "plant_steps_per_s": best["plant"],
        "simulation_steps_per_s": best["simulation"],
        "rotorpy_steps_per_s": best["rotorpy"],
        "numpy_rk4_steps_per_s": best["numpy_rk4"],
        "plant_over_rotorpy": best["plant"] / best["rotorpy"],
        "simulation_over_rotorpy": best["simulation"] / best["rotorpy"],
        "plant_over_numpy_rk4": best["plant"] / best["numpy_rk4"],
        "simulation_over_numpy_rk4": best["simulation"] / best["numpy_rk4"],
        "plant_real_time_factor": best["plant"] * DT_S,
        "rotorpy_available": 0.0 if subjects["rotorpy"][0] is None else 1.0,
    }
    return out


def main() -> int:
    """Print the figures."""
    for k, v in run().items():
        print(f"{k:28s} {v:12.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
