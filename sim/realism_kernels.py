"""The realistic world's per-millisecond arithmetic, compiled (numba).

The realistic IMU (:class:`sim.realism.RealisticImu`) and rotors
(:class:`sim.vehicle.RealisticRotors`, :class:`sim.rotor_inflow.InflowThrust`) run once per
1 ms step on the lockstep's critical path: the sim computes them while the autopilot waits.
In numpy and Python their few dozen numbers cost 30-50 numpy calls and a few hundred
bytecodes a step, about 150 us, which made the realistic camera flight run at two thirds
of the ideal world's real-time factor (issue 14 asks for 80 %). Here the same equations
are plain loops compiled once per machine (``cache=True``: numba keeps the machine code
beside this file, or in its user cache where that is read-only).

No fast-math: every operation is IEEE double in the order written, as in Python. The
results differ from the numpy formulation they replace only in the rounding of sums
(the matrix product's, which numpy's BLAS orders its own way); each kernel's caller keeps
its contract and its tests.

Shapes and units are the callers'; the kernels do no I/O and allocate nothing per call.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

TWO_PI = 2.0 * math.pi


@njit(cache=True)
def inflow_ratio(lam: float, climb_mps: float, edgewise_mps: float, omega_rad_s: float,
                 radius_m: float, lam_c_min: float, half_sigma_a: float, theta_75_rad: float,
                 ct0: float) -> tuple[float, float]:
    """(thrust ratio [-], the inflow ratio after two Newton steps) of one rotor from the
    inflow ``lam`` of the last call: :meth:`sim.rotor_inflow.InflowThrust.ratio`'s
    equations (blade element with Glauert's momentum inflow). A rotor all but stopped
    (tip speed < 1 m/s) returns (1, lam)."""
    tip = abs(omega_rad_s) * radius_m
    if tip < 1.0:
        return 1.0, lam
    lam_c = climb_mps / tip
    if lam_c < lam_c_min:
        lam_c = lam_c_min
    mu = edgewise_mps / tip
    th = theta_75_rad * (1.0 + 1.5 * mu * mu) / 3.0
    for _ in range(2):
        s = math.sqrt(mu * mu + lam * lam)
        ct = half_sigma_a * (th - 0.5 * lam)
        g = lam - lam_c - ct / (2.0 * s)
        dg = 1.0 + half_sigma_a / (4.0 * s) + ct * lam / (2.0 * s ** 3)
        lam -= g / dg
    return max(0.0, half_sigma_a * (th - 0.5 * lam)) / ct0, lam


@njit(cache=True)
def imu_step(w: np.ndarray, z: np.ndarray, state: np.ndarray, shaft_rad: np.ndarray,
             omega_rad_s: np.ndarray, dt_s: float, sub_t: np.ndarray, orders: np.ndarray,
             vibrate: bool, ref_omega2: float, clip: bool, bounds: np.ndarray,
             x: np.ndarray, out: np.ndarray) -> bool:
    """One output period of the IMU's linear chain (:class:`sim.realism.RealisticImu`).

    ``z`` (ns + 12 + 2 m) is the chain's input ``[state; x; gm; g sin(k theta); g cos(k
    theta)]``, m = sub x rotors x harmonics (row-major), ``g = (omega / ref)^2`` per rotor
    (1 when ``ref_omega2`` is NaN); ``x`` (12) the mount truth (specific force [m/s^2],
    rates [rad/s]) and the Gauss-Markov bias; the shaft angles ``shaft_rad`` advance by
    ``omega dt`` (wrapped to [0, 2 pi)). Then, unless ``clip`` and the full-scale bound
    (``bounds``: accel and gyro row norms, vibration sums, full scales) says an internal
    sample could reach full scale, ``[out; state] = w @ z`` and True; else False and z
    holds the vibration for the caller's explicit path (state and out untouched)."""
    ns = state.shape[0]
    n_rot = shaft_rad.shape[0]
    n_h = orders.shape[0]
    n_sub = sub_t.shape[0]
    for i in range(ns):
        z[i] = state[i]
    for i in range(12):
        z[ns + i] = x[i]
    if vibrate:
        base = ns + 12
        m = n_sub * n_rot * n_h
        scaled = not math.isnan(ref_omega2)
        for r in range(n_rot):
            om = omega_rad_s[r]
            adv = om * dt_s
            gain = om * om / ref_omega2 if scaled else 1.0
            s0 = shaft_rad[r]
            for j in range(n_sub):
                a = s0 + sub_t[j] * adv
                for h in range(n_h):
                    k = (j * n_rot + r) * n_h + h
                    arg = a * orders[h]
                    sv = math.sin(arg)
                    cv = math.cos(arg)
                    if scaled:
                        sv *= gain
                        cv *= gain
                    z[base + k] = sv
                    z[base + m + k] = cv
            shaft_rad[r] = (s0 + sub_t[n_sub - 1] * adv) % TWO_PI
    if clip:
        xa = max(abs(x[0]), abs(x[1]), abs(x[2]))
        xg = max(abs(x[3]), abs(x[4]), abs(x[5]))
        ga = max(abs(x[6]), abs(x[7]), abs(x[8]))
        gg = max(abs(x[9]), abs(x[10]), abs(x[11]))
        # the gyro rows also carry g-sensitivity times the accel: bound with both
        bound_a = bounds[0] * (xa + bounds[2]) + ga
        bound_g = bounds[1] * (max(xa, xg) + max(bounds[2], bounds[3])) + gg
        if not (bound_a < bounds[4] and bound_g < bounds[5]):
            return False
    n_col = w.shape[1]
    for row in range(w.shape[0]):
        acc = 0.0
        for c in range(n_col):
            acc += w[row, c] * z[c]
        if row < 6:
            out[row] = acc
        else:
            state[row - 6] = acc
    return True


@njit(cache=True)
def rotor_step(dt_s: float, commands: np.ndarray, n_commands: int, armed: bool,
               omega_max_rad_s: float, omega_min_rad_s: float, alpha_up: np.ndarray,
               alpha_down: np.ndarray, omega_rad_s: np.ndarray, kt: np.ndarray,
               kq: np.ndarray, signs: np.ndarray, axes: np.ndarray, hubs: np.ndarray,
               tilted: bool, noise: np.ndarray, use_noise: bool, inflow: bool,
               inflow_par: np.ndarray, lam: np.ndarray, drag: bool, drag_coeff: float,
               flap_coeff: float, air_vel_frd_mps: np.ndarray, rates_frd_rad_s: np.ndarray,
               thrust_n: np.ndarray, wrench: np.ndarray) -> None:
    """One 1 ms step of the realised vehicle's rotors (:class:`sim.vehicle.RealisticRotors`).

    Per rotor i: the motor first order toward ``max(omega_min, u omega_max)`` (``u`` in
    [0, 1], NaN or disarmed: 0) with ``alpha_up`` / ``alpha_down`` (``1 - exp(-dt / tau)``);
    the thrust ``kt omega^2`` times the inflow ratio (``inflow_par`` per rotor: radius,
    lowest axial ratio, half solidity x lift slope, theta_75, C_T0; ``lam`` the inflow
    state) times ``1 + noise``; the reaction torque ``kq omega^2`` about the axis; the
    rotor drag ``-|omega| c_d v_perp`` and flapping ``|omega| c_f (v_perp x n)`` at the hub
    from the air-relative velocity ``v + w x r`` [m/s, FRD]. ``omega_rad_s``, ``lam`` and
    ``thrust_n`` are updated in place; ``wrench`` gets (yaw torque [N m], force x, y, z [N],
    moment x, y [N m], shaft power [W])."""
    n = omega_rad_s.shape[0]
    p, q, r = rates_frd_rad_s[0], rates_frd_rad_s[1], rates_frd_rad_s[2]
    torque = 0.0
    mx = 0.0
    my = 0.0
    power = 0.0
    fx = 0.0
    fy = 0.0
    fz = 0.0
    dmz = 0.0
    for i in range(n):
        u = commands[i] if i < n_commands else 0.0
        if not armed or u != u:  # NaN means "not set": motor off
            target = 0.0
        else:
            u = 0.0 if u < 0.0 else (1.0 if u > 1.0 else u)
            target = u * omega_max_rad_s
            if target < omega_min_rad_s:
                target = omega_min_rad_s
        w0 = omega_rad_s[i]
        w = w0 + (alpha_up[i] if target > w0 else alpha_down[i]) * (target - w0)
        omega_rad_s[i] = w
        # the hub's air-relative velocity, split on the rotor axis n (up)
        rx, ry, rz = hubs[i, 0], hubs[i, 1], hubs[i, 2]
        nx, ny, nz = axes[i, 0], axes[i, 1], axes[i, 2]
        vx = air_vel_frd_mps[0] + q * rz - r * ry
        vy = air_vel_frd_mps[1] + r * rx - p * rz
        vz = air_vel_frd_mps[2] + p * ry - q * rx
        d = vx * nx + vy * ny + vz * nz
        px, py, pz = vx - d * nx, vy - d * ny, vz - d * nz
        t = kt[i] * w * w
        if inflow:
            ratio, lam_i = inflow_ratio(lam[i], d, math.sqrt(px * px + py * py + pz * pz), w,
                                        inflow_par[i, 0], inflow_par[i, 1], inflow_par[i, 2],
                                        inflow_par[i, 3], inflow_par[i, 4])
            lam[i] = lam_i
            t *= ratio
        thrust_n[i] = t * (1.0 + noise[i]) if use_noise else t
        qm = kq[i] * w * w
        power += qm * w
        if tilted:  # the reaction torque is about the tilted axis: -sign q n
            s = signs[i]
            mx -= s * qm * nx
            my -= s * qm * ny
            torque -= s * qm * nz
        else:
            torque += signs[i] * qm
        if drag:
            k = abs(w)
            kd = -k * drag_coeff
            kf = k * flap_coeff
            gx, gy, gz = kd * px, kd * py, kd * pz
            fx += gx
            fy += gy
            fz += gz
            # the drag force's moment about the CG (r x g) and the flapping moment
            mx += ry * gz - rz * gy + kf * (py * nz - pz * ny)
            my += rz * gx - rx * gz + kf * (pz * nx - px * nz)
            dmz += rx * gy - ry * gx + kf * (px * ny - py * nx)
    wrench[0] = torque + dmz
    wrench[1] = fx
    wrench[2] = fy
    wrench[3] = fz
    wrench[4] = mx
    wrench[5] = my
    wrench[6] = power


def warm() -> None:
    """Compile (and cache) every kernel with the argument types the sim passes: one step of
    a realistic :class:`~sim.simulation.Simulation` on the default airframe and profile.
    The Docker image runs it at build time (``python -m sim.realism_kernels``), so that a
    container's first flight does not spend seconds compiling."""
    from sim.airframe import load_airframe
    from sim.realism import DEFAULT_PROFILE, load_realism
    from sim.scenario import Scenario
    from sim.simulation import Simulation

    af = load_airframe("airframes/pelican.json")
    sim = Simulation(af, Scenario(name="warm", takeoff_alt_m=1.0, hover_s=1.0), seed=1,
                     realism=load_realism(DEFAULT_PROFILE))
    try:
        sim.sensors()
        sim.step([af.hover_command] * len(af.rotors), True)
        inflow_ratio(0.05, 0.0, 0.0, 500.0, 0.127, -0.03, 0.3, 0.2, 0.01)
    finally:
        sim.close()


if __name__ == "__main__":
    warm()
