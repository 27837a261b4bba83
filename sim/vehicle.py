"""Rotor and airframe realism: the vehicle a seed realises from a realism profile's
``vehicle`` section (:mod:`sim.realism`), and the rotor core that flies it.

Model mismatch: the autopilot is handed the nominal airframe (``airframes/*.json``, by
the launcher), the plant flies the vehicle :func:`realise` draws per seed from the
profile's stated spreads: per rotor, the motor's spin-up and spin-down time constants,
the thrust and torque coefficients and the tilt of its axis; the centre of gravity's
offset from the nominal one (the rotors' arms about the true CG differ).

:class:`RealisticRotors` replaces :class:`sim.rotor.RotorModel` in the plant. Per 1 ms
step (``update(dt_s, commands, armed, air_vel_frd_mps, rates_frd_rad_s)``):

- motors: first order toward ``max(omega_min, u omega_max V / V_full)`` with the spin-up
  constant when speeding up and the spin-down one when slowing down; ``V`` is the pack's
  terminal voltage (:class:`Battery`), ``V_full`` its open-circuit voltage at full charge;
- thrust ``k_t,i omega_i^2 (1 + n_i)`` along each rotor's axis (``n_i``: Gauss-Markov
  thrust noise); reaction torque ``k_q,i omega_i^2`` about the axis;
- thrust with inflow (:mod:`sim.rotor_inflow`): the thrust times its ratio to the hover
  value for the hub's air-relative velocity, along the axis (climb) and in the disc
  (edgewise), from blade-element and momentum theory;
- rotor drag and blade flapping at each hub, from the air-relative velocity there (wind
  included): a force ``-|omega| c_d v_perp`` and a moment ``|omega| c_f (v_perp x n)``
  (``n`` the rotor axis, up; ``v_perp`` the velocity in the rotor plane), the forces' own
  moment about the CG from the hubs' height above it;
- the battery: shaft power ``sum k_q omega^3`` over the efficiency drawn from the pack,
  terminal voltage ``V = E - R I``, the charge spent.

Outputs, as :class:`~sim.rotor.RotorModel` has them: ``omega_rad_s``, ``thrust_n``,
``yaw_torque_nm`` (body z, FRD), plus the rest of the wrench that the plant applies at
the CG: ``force_frd_n`` and ``moment_frd_nm`` (x and y; z is in ``yaw_torque_nm``).

With every effect off, or a profile without ``vehicle``, the plant is the ideal one bit
for bit (:class:`~sim.rotor.RotorModel` and the unchanged JSBSim model).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from sim.airframe import Airframe, RotorGeometry
from sim.rotor_inflow import InflowThrust

Vec3 = tuple[float, float, float]

#: the vehicle effects by their profile name -> the flag of :class:`VehicleRealism`
EFFECTS = {"motor_dynamics": "motor_enabled", "rotor_spread": "spread_enabled",
           "thrust_noise": "noise_enabled", "motor_tilt": "tilt_enabled",
           "cg_offset": "cg_enabled", "rotor_drag": "drag_enabled",
           "inflow": "inflow_enabled", "battery": "battery_enabled"}

NOMINAL_AXIS_FRD: Vec3 = (0.0, 0.0, -1.0)


@dataclass(frozen=True)
class BatterySpec:
    """A LiPo pack: ``cells`` in series of ``capacity_ah`` each; a cell's open-circuit
    voltage [V] of its state of charge s is ``a0 exp(a1 s) + a2 + a3 s + a4 s^2 + a5 s^3``
    (``ocv_coefficients`` = a0..a5); its series resistance [ohm] is that of the reference
    cell (``reference_capacity_ah``) scaled by reference capacity over capacity."""

    cells: int
    capacity_ah: float
    ocv_coefficients: tuple[float, float, float, float, float, float]
    series_resistance_ohm: float
    reference_capacity_ah: float
    efficiency: float
    initial_soc: float

    def cell_ocv_v(self, soc: float) -> float:
        """One cell's open-circuit voltage [V] at state of charge ``soc`` (0..1)."""
        a0, a1, a2, a3, a4, a5 = self.ocv_coefficients
        return a0 * math.exp(a1 * soc) + a2 + soc * (a3 + soc * (a4 + soc * a5))

    @property
    def pack_resistance_ohm(self) -> float:
        """The pack's series resistance [ohm]."""
        return (self.cells * self.series_resistance_ohm * self.reference_capacity_ah
                / self.capacity_ah)

    def load_point(self, shaft_power_w: float, soc: float) -> tuple[float, float]:
        """(terminal voltage [V], current [A]) drawing ``shaft_power_w`` [W] (over the
        efficiency) at state of charge ``soc``: ``V = E - R I`` with ``I = P / V`` gives
        ``V = (E + sqrt(E^2 - 4 R P)) / 2``; a load beyond the pack's maximum power
        ``E^2 / 4R`` is held at that point (``V = E/2``)."""
        e = self.cells * self.cell_ocv_v(soc)
        p = max(0.0, shaft_power_w) / self.efficiency
        disc = e * e - 4.0 * self.pack_resistance_ohm * p
        v = 0.5 * (e + math.sqrt(disc)) if disc > 0.0 else 0.5 * e
        return v, (p / v if v > 0.0 else 0.0)

    @property
    def full_voltage_v(self) -> float:
        """The pack's open-circuit voltage at full charge [V] (omega_max holds there)."""
        return self.cells * self.cell_ocv_v(1.0)


@dataclass(frozen=True)
class VehicleRealism:
    """The ``vehicle`` section of a realism profile (units in the names; tolerances and
    spreads are fractions, drawn uniform within +-)."""

    motor_enabled: bool
    time_constant_up_s: float
    time_constant_down_s: float
    time_constant_spread: float
    spread_enabled: bool
    thrust_coeff_tolerance: float
    torque_coeff_tolerance: float
    noise_enabled: bool
    thrust_noise_relative_std: float
    thrust_noise_correlation_time_s: float
    tilt_enabled: bool
    tilt_tolerance_rad: float
    cg_enabled: bool
    cg_tolerance_frd_m: Vec3
    drag_enabled: bool
    rotor_drag_coeff_n_per_rad_s_per_mps: float
    flapping_coeff_nm_per_rad_s_per_mps: float
    hub_height_above_cg_m: float
    battery_enabled: bool
    battery: BatterySpec
    inflow_enabled: bool = False
    propeller_pitch_m: float = float("nan")
    inflow_air_density_kg_m3: float = 1.225

    @property
    def any_enabled(self) -> bool:
        """True when at least one effect is on (else the plant is the ideal one)."""
        return any(getattr(self, f) for f in EFFECTS.values())

    def without(self, *effects: str) -> VehicleRealism:
        """This section with the named effects (:data:`EFFECTS` keys) switched off."""
        off: dict[str, Any] = {}
        for e in effects:
            if e not in EFFECTS:
                raise ValueError(f"unknown vehicle effect {e!r} (one of {', '.join(EFFECTS)})")
            off[EFFECTS[e]] = False
        return replace(self, **off)


def _v(d: dict[str, Any]) -> float:
    return float(d["value"])


def vehicle_from_dict(v: dict[str, Any]) -> VehicleRealism:
    """Convert a profile's (already validated) ``vehicle`` section."""
    md, rs, tn, mt = v["motor_dynamics"], v["rotor_spread"], v["thrust_noise"], v["motor_tilt"]
    cg, rd, b = v["cg_offset"], v["rotor_drag"], v["battery"]
    inflow = v.get("inflow")
    ocv = [float(x) for x in b["open_circuit_voltage"]["value"]]
    cgt = cg["tolerance_frd"]["value"]
    return VehicleRealism(
        motor_enabled=md["enabled"], time_constant_up_s=_v(md["time_constant_up"]),
        time_constant_down_s=_v(md["time_constant_down"]),
        time_constant_spread=_v(md["spread"]),
        spread_enabled=rs["enabled"], thrust_coeff_tolerance=_v(rs["thrust_coeff_tolerance"]),
        torque_coeff_tolerance=_v(rs["torque_coeff_tolerance"]),
        noise_enabled=tn["enabled"], thrust_noise_relative_std=_v(tn["relative_std"]),
        thrust_noise_correlation_time_s=_v(tn["correlation_time"]),
        tilt_enabled=mt["enabled"], tilt_tolerance_rad=_v(mt["tolerance"]),
        cg_enabled=cg["enabled"], cg_tolerance_frd_m=(float(cgt[0]), float(cgt[1]),
                                                      float(cgt[2])),
        drag_enabled=rd["enabled"],
        rotor_drag_coeff_n_per_rad_s_per_mps=_v(rd["drag_coefficient"]),
        flapping_coeff_nm_per_rad_s_per_mps=_v(rd["flapping_moment_coefficient"]),
        hub_height_above_cg_m=_v(rd["hub_height_above_cg"]),
        battery_enabled=b["enabled"],
        battery=BatterySpec(
            cells=int(b["cells"]["value"]), capacity_ah=_v(b["capacity"]),
            ocv_coefficients=(ocv[0], ocv[1], ocv[2], ocv[3], ocv[4], ocv[5]),
            series_resistance_ohm=_v(b["series_resistance"]),
            reference_capacity_ah=_v(b["reference_capacity"]),
            efficiency=_v(b["efficiency"]),
            initial_soc=_v(b["initial_state_of_charge"])),
        inflow_enabled=bool(inflow and inflow["enabled"]),
        propeller_pitch_m=_v(inflow["propeller_pitch"]) if inflow else float("nan"),
        inflow_air_density_kg_m3=_v(inflow["air_density"]) if inflow else 1.225,
    )


# ------------------------------------------------------------------ the realised vehicle
@dataclass(frozen=True)
class RealisedVehicle:
    """The vehicle one seed flies: per rotor (airframe order) its coefficients, motor
    time constants [s] and axis (unit, body FRD, nominal ``(0, 0, -1)``: up); the true
    CG's offset from the nominal one [m, body FRD]; the hubs' height above the CG [m]."""

    thrust_coeff_n_per_rad2s2: tuple[float, ...]
    torque_coeff_nm_per_rad2s2: tuple[float, ...]
    time_constant_up_s: tuple[float, ...]
    time_constant_down_s: tuple[float, ...]
    axis_frd: tuple[Vec3, ...]
    cg_offset_frd_m: Vec3
    hub_height_above_cg_m: float

    def hub_frd_m(self, af: Airframe) -> tuple[Vec3, ...]:
        """Each rotor hub's position about the true CG [m, body FRD]."""
        cx, cy, cz = self.cg_offset_frd_m
        h = self.hub_height_above_cg_m
        return tuple((r.pos_frd_m[0] - cx, r.pos_frd_m[1] - cy, r.pos_frd_m[2] - h - cz)
                     for r in af.rotors)

    def plant_airframe(self, af: Airframe) -> Airframe:
        """The nominal airframe ``af`` as the plant flies it: rotor hubs about the true CG,
        rotor axes tilted (the JSBSim model is generated from it)."""
        rotors = tuple(RotorGeometry(pos, r.spin, axis) for r, pos, axis in
                       zip(af.rotors, self.hub_frd_m(af), self.axis_frd, strict=True))
        return replace(af, rotors=rotors)

    def summary(self) -> str:
        """One line for the sim's log: the realised figures."""
        def f(xs: tuple[float, ...], fmt: str) -> str:
            return "/".join(format(x, fmt) for x in xs)
        tilt = tuple(math.degrees(math.acos(max(-1.0, min(1.0, -a[2])))) for a in self.axis_frd)
        return (f"k_t {f(self.thrust_coeff_n_per_rad2s2, '.4e')} N/(rad/s)^2, "
                f"k_q {f(self.torque_coeff_nm_per_rad2s2, '.4e')} N m/(rad/s)^2, "
                f"tau up {f(self.time_constant_up_s, '.4f')} s, "
                f"down {f(self.time_constant_down_s, '.4f')} s, "
                f"tilt {f(tilt, '.2f')} deg, CG offset "
                f"{f(self.cg_offset_frd_m, '+.4f')} m FRD")


def _tilted_axis(about_x_rad: float, about_y_rad: float) -> Vec3:
    """The nominal axis (0, 0, -1) rotated about body x, then about body y."""
    if about_x_rad == 0.0 and about_y_rad == 0.0:
        return NOMINAL_AXIS_FRD
    ca, sa = math.cos(about_x_rad), math.sin(about_x_rad)
    cb, sb = math.cos(about_y_rad), math.sin(about_y_rad)
    return (-ca * sb, sa, -ca * cb)


def realise(af: Airframe, cfg: VehicleRealism, rng: np.random.Generator) -> RealisedVehicle:
    """Draw the vehicle of one seed from ``cfg``'s spreads around the nominal ``af``.

    The draws are always made, in one order, whichever effects are on, so switching one
    effect off leaves every other effect's realisation as it was."""
    n = len(af.rotors)
    rc = af.rotor
    tau_u = rng.uniform(-1.0, 1.0, (n, 2)) * cfg.time_constant_spread
    kt_u = rng.uniform(-1.0, 1.0, n) * cfg.thrust_coeff_tolerance
    kq_u = rng.uniform(-1.0, 1.0, n) * cfg.torque_coeff_tolerance
    tilt = rng.uniform(-1.0, 1.0, (n, 2)) * cfg.tilt_tolerance_rad
    cg = rng.uniform(-1.0, 1.0, 3) * np.array(cfg.cg_tolerance_frd_m)
    if cfg.motor_enabled:
        up = tuple(cfg.time_constant_up_s * (1.0 + float(tau_u[i, 0])) for i in range(n))
        down = tuple(cfg.time_constant_down_s * (1.0 + float(tau_u[i, 1])) for i in range(n))
    else:
        up = down = (rc.time_constant_s,) * n
    if cfg.spread_enabled:
        kt = tuple(rc.thrust_coeff_n_per_rad2s2 * (1.0 + float(x)) for x in kt_u)
        kq = tuple(rc.torque_coeff_nm_per_rad2s2 * (1.0 + float(x)) for x in kq_u)
    else:
        kt = (rc.thrust_coeff_n_per_rad2s2,) * n
        kq = (rc.torque_coeff_nm_per_rad2s2,) * n
    axes = (tuple(_tilted_axis(float(tilt[i, 0]), float(tilt[i, 1])) for i in range(n))
            if cfg.tilt_enabled else (NOMINAL_AXIS_FRD,) * n)
    cg_m: Vec3 = (float(cg[0]), float(cg[1]), float(cg[2])) if cfg.cg_enabled else (0.0,) * 3
    return RealisedVehicle(kt, kq, up, down, axes, cg_m,
                           cfg.hub_height_above_cg_m
                           if cfg.drag_enabled or cfg.inflow_enabled else 0.0)


# ---------------------------------------------------------------------------- the battery
class Battery:
    """The pack's state: ``update(dt_s, shaft_power_w)`` draws the power (over the
    efficiency) for ``dt_s``; ``voltage_v`` is the terminal voltage under that load,
    ``current_a`` the current, ``soc`` the state of charge (0..1)."""

    def __init__(self, spec: BatterySpec) -> None:
        self.spec = spec
        self.soc = spec.initial_soc
        self.voltage_v = spec.cells * spec.cell_ocv_v(self.soc)
        self.current_a = 0.0
        self._as_per_soc = 3600.0 * spec.capacity_ah

    def update(self, dt_s: float, shaft_power_w: float) -> float:
        """Draw ``shaft_power_w`` [W] for ``dt_s`` [s]; returns the terminal voltage [V]
        (:meth:`BatterySpec.load_point`)."""
        v, i = self.spec.load_point(shaft_power_w, self.soc)
        self.voltage_v, self.current_a = v, i
        self.soc = max(0.0, self.soc - i * dt_s / self._as_per_soc)
        return v


# ------------------------------------------------------------------------------ rotors
class RealisticRotors:
    """The realised vehicle's rotors (see the module docstring): a drop-in for
    :class:`sim.rotor.RotorModel` with the rest of the wrench in ``force_frd_n`` and
    ``moment_frd_nm``. ``rng`` drives the thrust noise."""

    NOISE_BLOCK = 1000

    def __init__(self, af: Airframe, cfg: VehicleRealism, veh: RealisedVehicle,
                 rng: np.random.Generator) -> None:
        rc = af.rotor
        n = len(af.rotors)
        self.cfg = cfg
        self.vehicle = veh
        self._n = n
        self._kt = veh.thrust_coeff_n_per_rad2s2
        self._kq = veh.torque_coeff_nm_per_rad2s2
        self._up = veh.time_constant_up_s
        self._down = veh.time_constant_down_s
        self._wmin = rc.omega_min_rad_s
        self._wmax = rc.omega_max_rad_s
        self._signs = [r.yaw_sign for r in af.rotors]
        self._axes = veh.axis_frd
        self._hubs = veh.hub_frd_m(af)
        self._tilted = any(a != NOMINAL_AXIS_FRD for a in self._axes)
        self._rng = rng
        self._alpha_dt = -1.0  # the step the motors' factors below were made for
        self._noise = [0.0] * n
        self._noise_block = np.zeros((0, n))
        self._noise_row = 0
        self.battery = Battery(cfg.battery) if cfg.battery_enabled else None
        self._inflow: list[InflowThrust] | None = None
        if cfg.inflow_enabled:
            radius_m = 0.5 * rc.diameter_in * 0.0254
            if not radius_m > 0.0:
                raise ValueError("vehicle.inflow needs the airframe's rotor.diameter_in")
            self._inflow = [InflowThrust(k, radius_m, cfg.propeller_pitch_m,
                                         cfg.inflow_air_density_kg_m3) for k in self._kt]
        self._v_full = cfg.battery.full_voltage_v
        self.omega_rad_s: list[float] = [0.0] * n
        self.thrust_n: list[float] = [0.0] * n
        self.yaw_torque_nm = 0.0
        self.force_frd_n: Vec3 = (0.0, 0.0, 0.0)
        self.moment_frd_nm: Vec3 = (0.0, 0.0, 0.0)
        self.shaft_power_w = 0.0
        # the compiled step's arrays (sim.realism_kernels.rotor_step), made once
        f64 = np.float64
        self._a_kt, self._a_kq = np.array(self._kt, f64), np.array(self._kq, f64)
        self._a_signs = np.array(self._signs, f64)
        self._a_axes, self._a_hubs = np.array(self._axes, f64), np.array(self._hubs, f64)
        self._a_up, self._a_down = np.zeros(n), np.zeros(n)
        self._a_omega, self._a_thrust = np.zeros(n), np.zeros(n)
        self._a_cmd, self._a_noise = np.zeros(n), np.zeros(n)
        self._a_air, self._a_rates = np.zeros(3), np.zeros(3)
        self._a_wrench = np.zeros(7)
        inflow = self._inflow or []
        self._a_inflow = np.array([[m.radius_m, m.lam_c_min, m.half_sigma_a, m.theta_75_rad,
                                    m.ct0] for m in inflow], f64).reshape(len(inflow), 5)
        self._a_lam = np.array([m.lambda_h for m in inflow], f64)
        from sim.realism_kernels import rotor_step  # numba: only a realised vehicle pays it

        self._rotor_step = rotor_step

    def _set_alphas(self, dt_s: float) -> None:
        """The motors' first-order factors ``1 - exp(-dt / tau)`` (spin-up, spin-down) for
        ``dt_s``, into the kernel's arrays (made again only when the step changes)."""
        for i, (u, d) in enumerate(zip(self._up, self._down, strict=True)):
            self._a_up[i] = 1.0 - math.exp(-dt_s / u)
            self._a_down[i] = 1.0 - math.exp(-dt_s / d)
        self._alpha_dt = dt_s

    def _step_noise(self, dt_s: float) -> list[float]:
        cfg = self.cfg
        if self._noise_row >= len(self._noise_block):
            self._noise_block = self._rng.standard_normal((self.NOISE_BLOCK, self._n))
            self._noise_row = 0
        w = self._noise_block[self._noise_row]
        self._noise_row += 1
        phi = math.exp(-dt_s / cfg.thrust_noise_correlation_time_s)
        q = cfg.thrust_noise_relative_std * math.sqrt(1.0 - phi * phi)
        self._noise = [phi * x + q * float(wi) for x, wi in zip(self._noise, w, strict=True)]
        return self._noise

    def update(self, dt_s: float, commands: list[float] | tuple[float, ...], armed: bool,
               air_vel_frd_mps: Vec3 = (0.0, 0.0, 0.0),
               rates_frd_rad_s: Vec3 = (0.0, 0.0, 0.0)) -> None:
        """Advance every motor by ``dt_s`` [s]; ``air_vel_frd_mps`` is the body's velocity
        relative to the air at the CG [m/s, body FRD], ``rates_frd_rad_s`` its rates."""
        cfg = self.cfg
        if dt_s != self._alpha_dt:
            self._set_alphas(dt_s)
        wmax = self._wmax
        if self.battery is not None:
            wmax = wmax * (self.battery.voltage_v / self._v_full)
        if cfg.noise_enabled:
            self._a_noise[:] = self._step_noise(dt_s)
        n_cmd = min(len(commands), self._n)
        self._a_cmd[:n_cmd] = commands[:n_cmd]
        self._a_air[:] = air_vel_frd_mps
        self._a_rates[:] = rates_frd_rad_s
        out = self._a_wrench
        self._rotor_step(dt_s, self._a_cmd, n_cmd, armed, wmax, self._wmin, self._a_up,
                         self._a_down, self._a_omega, self._a_kt, self._a_kq, self._a_signs,
                         self._a_axes, self._a_hubs, self._tilted, self._a_noise,
                         cfg.noise_enabled, self._inflow is not None, self._a_inflow,
                         self._a_lam, cfg.drag_enabled,
                         cfg.rotor_drag_coeff_n_per_rad_s_per_mps,
                         cfg.flapping_coeff_nm_per_rad_s_per_mps, self._a_air, self._a_rates,
                         self._a_thrust, out)
        self.omega_rad_s = self._a_omega.tolist()
        self.thrust_n = self._a_thrust.tolist()
        torque, fx, fy, fz, mx, my, power = out.tolist()
        self.yaw_torque_nm = torque
        self.force_frd_n = (fx, fy, fz)
        self.moment_frd_nm = (mx, my, 0.0)
        self.shaft_power_w = power
        if self.battery is not None:
            self.battery.update(dt_s, power)
