"""Thrust with inflow (issue 14): blade-element and momentum theory for the air through a
rotor (sim.rotor_inflow) and its use in the realised vehicle's rotors.

GIVEN the Pelican's rotor (k_t, 10 in) with the profile's propeller pitch
WHEN the hub moves through the air along the axis (climb, descent) or in the disc (wind)
THEN hover is the airframe's thrust exactly; climbing lowers and descending or edgewise
     flow raises the thrust, monotonically; the solution satisfies both theories'
     equations; its small-climb slope is the linearised theory's; the per-step warm start
     tracks the converged solution; in the rotors the thrust is k_t omega^2 times it.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from sim.airframe import load_airframe
from sim.realism import load_realism, profile_path, realism_from_dict
from sim.rotor_inflow import InflowThrust
from sim.vehicle import RealisticRotors, realise

AF = load_airframe("airframes/pelican.json")
KT = AF.rotor.thrust_coeff_n_per_rad2s2
R = 0.5 * AF.rotor.diameter_in * 0.0254
PITCH = load_realism("pelican_real").vehicle.propeller_pitch_m
W_HOVER = math.sqrt(AF.mass_kg * 9.80665 / (4 * KT))


def model() -> InflowThrust:
    return InflowThrust(KT, R, PITCH)


@pytest.mark.parametrize("omega", [100.0, W_HOVER, 850.0])
def test_hover_is_the_airframes_thrust(omega):
    assert model().solve(0.0, 0.0, omega) == pytest.approx(1.0, abs=1e-12)
    assert model().ratio(0.0, 0.0, omega) == pytest.approx(1.0, abs=1e-12)


def test_climb_lowers_descent_and_wind_raise_the_thrust_monotonically():
    climbs = np.linspace(-2.0, 3.0, 26)
    r = [model().solve(v, 0.0, W_HOVER) for v in climbs]
    assert np.all(np.diff(r) < 0)
    edge = np.linspace(0.0, 8.0, 17)
    e = [model().solve(0.0, v, W_HOVER) for v in edge]
    assert np.all(np.diff(e) > 0)
    # the sizes a Pelican meets: a 0.3 m/s climb costs a few per cent, 3 m/s wind adds some
    assert 0.95 < model().solve(0.3, 0.0, W_HOVER) < 0.99
    assert 1.02 < model().solve(0.0, 3.0, W_HOVER) < 1.15


@pytest.mark.parametrize("climb, edge", [(0.5, 0.0), (-0.7, 0.0), (1.5, 2.0), (0.0, 4.0),
                                         (-0.3, 6.0)])
def test_the_solution_satisfies_both_theories(climb, edge):
    m = model()
    ratio = m.solve(climb, edge, W_HOVER)
    tip = W_HOVER * R
    lam_c, mu = climb / tip, edge / tip
    ct = ratio * m.ct0
    # blade element: C_T = (sigma a / 2)(theta (1 + 1.5 mu^2) / 3 - lambda / 2) -> lambda
    lam = 2.0 * (m.theta_75_rad * (1 + 1.5 * mu * mu) / 3.0 - 2.0 * ct / m.sigma_a)
    # momentum (Glauert): lambda = lambda_c + C_T / (2 sqrt(mu^2 + lambda^2))
    assert lam == pytest.approx(lam_c + ct / (2.0 * math.hypot(mu, lam)), rel=1e-9)
    if edge == 0.0 and climb > 0:  # the closed climb solution of momentum theory
        lam_i = lam - lam_c
        assert lam_i == pytest.approx(-lam_c / 2 + math.sqrt(lam_c ** 2 / 4 + ct / 2), rel=1e-9)


def test_small_climb_slope_is_the_linearised_theorys():
    m = model()
    tip = W_HOVER * R
    dv = 1e-3
    slope = (m.solve(dv, 0.0, W_HOVER) - m.solve(-dv, 0.0, W_HOVER)) / (2 * dv / tip)
    # dC_T/dlambda_c = -(sigma a / 8) / (1 + sigma a / (16 lambda_h)), over C_T0
    want = -(m.sigma_a / 8) / (1 + m.sigma_a / (16 * m.lambda_h)) / m.ct0
    assert slope == pytest.approx(want, rel=1e-4)


def test_the_warm_start_tracks_the_converged_solution():
    m = model()
    for k in range(200):  # a climb ramping up over 0.2 s in 1 ms steps, with wind
        v = 0.8 * k / 199
        r = m.ratio(v, 2.5, W_HOVER)
    assert r == pytest.approx(model().solve(0.8, 2.5, W_HOVER), abs=1e-9)


@pytest.mark.parametrize("kwargs, word", [
    ({"pitch_m": 0.001}, "pitch"), ({"radius_m": -0.1}, "radius_m"),
    ({"thrust_coeff_n_per_rad2s2": 0.0}, "thrust_coeff"),
])
def test_impossible_rotors_are_refused_naming_the_figure(kwargs, word):
    args = {"thrust_coeff_n_per_rad2s2": KT, "radius_m": R, "pitch_m": PITCH, **kwargs}
    with pytest.raises(ValueError, match=word):
        InflowThrust(**args)


def rotors(inflow: bool) -> RealisticRotors:
    cfg = load_realism("pelican_real").vehicle
    cfg = replace(cfg, noise_enabled=False, battery_enabled=False, drag_enabled=False,
                  motor_enabled=False, inflow_enabled=inflow)
    veh = realise(AF, cfg, np.random.default_rng(1))
    return RealisticRotors(AF, cfg, veh, np.random.default_rng(2))


def test_in_the_rotors_the_thrust_is_kt_omega_squared_times_the_ratio():
    on, off = rotors(True), rotors(False)
    u = [W_HOVER / AF.rotor.omega_max_rad_s] * 4
    climb_frd = (0.0, 0.0, -0.6)  # moving up through still air (FRD: z down)
    for _ in range(400):
        on.update(0.001, u, True, climb_frd)
        off.update(0.001, u, True, climb_frd)
    assert on.omega_rad_s == off.omega_rad_s
    want = model().solve(0.6, 0.0, on.omega_rad_s[0])
    for t_on, t_off in zip(on.thrust_n, off.thrust_n, strict=True):
        assert t_on == pytest.approx(t_off * want, rel=1e-9)
    assert want < 0.98


def test_a_profile_without_the_section_has_no_inflow():
    data = json.loads(profile_path("pelican_real").read_text())
    del data["vehicle"]["inflow"]
    prof = realism_from_dict(data)
    assert prof.vehicle is not None and not prof.vehicle.inflow_enabled
    assert "vehicle.inflow" in prof.effects()  # still switchable (off)
    assert not load_realism("pelican_real").without("vehicle.inflow").vehicle.inflow_enabled
