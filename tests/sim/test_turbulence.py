"""sim.turbulence: MIL-F-8785C low-altitude Dryden turbulence at the height above the ground."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.airframe import load_airframe
from sim.plant import GeoOrigin, JsbsimPlant, WindConfig
from sim.scenario import load_scenario
from sim.simulation import Simulation
from sim.turbulence import DrydenParams, DrydenTurbulence, dryden_scales

FT = 0.3048


@pytest.mark.parametrize(("height_m", "length_u_ft", "length_w_ft", "sigma_u_per_w"), [
    # MIL-F-8785C Figs. 10 and 11 at the bottom of the low-altitude range (10 ft, where the
    # figures start: lower heights take these), at 100 ft and at its top (1000 ft, where
    # the three components meet)
    (0.5, 75.6, 10.0, 1.964),
    (10 * FT, 75.6, 10.0, 1.964),
    (100 * FT, 505.2, 100.0, 1.716),
    (1000 * FT, 1000.0, 1000.0, 1.0),
    (3000.0, 1000.0, 1000.0, 1.0),
])
def test_scales_are_the_specs_low_altitude_figures(height_m, length_u_ft, length_w_ft,
                                                   sigma_u_per_w):
    sc = dryden_scales(height_m, 6.0)
    assert sc.length_u_m / FT == pytest.approx(length_u_ft, rel=2e-3)
    assert sc.length_w_m / FT == pytest.approx(length_w_ft, rel=1e-9)
    assert sc.sigma_w_mps == pytest.approx(0.6)  # 0.1 W20
    assert sc.sigma_u_mps / sc.sigma_w_mps == pytest.approx(sigma_u_per_w, rel=2e-3)


def _series(seed: int, n: int, dt_s: float, height_m: float, airspeed_mps: float,
            w20: float = 6.0) -> np.ndarray:
    t = DrydenTurbulence(DrydenParams(w20), np.random.default_rng(seed))
    return np.array([t.update(dt_s, height_m, airspeed_mps, 0.0) for _ in range(n)])


def test_intensities_over_a_long_flight_are_the_specs():
    # GIVEN 3.3 m over the ground (the outdoor hover) in W20 = 6 m/s, crossed at 3.35 m/s
    sc = dryden_scales(3.3, 6.0)
    # WHEN 8 seeds fly 2000 s each (u's correlation time is 7.4 s: about 270 of them each)
    g = np.concatenate([_series(s, 40_000, 0.05, 3.3, 3.35) for s in range(8)])
    # THEN each component has the spec's standard deviation and no mean
    assert np.std(g[:, 0]) == pytest.approx(sc.sigma_u_mps, rel=0.06)
    assert np.std(g[:, 1]) == pytest.approx(sc.sigma_u_mps, rel=0.06)
    assert np.std(g[:, 2]) == pytest.approx(sc.sigma_w_mps, rel=0.04)
    assert abs(np.mean(g[:, 2])) < 0.03
    assert abs(np.mean(g[:, 0])) < 0.1


@pytest.mark.parametrize(("component", "tau_of"), [
    (0, lambda sc, v: sc.length_u_m / v),
    (1, lambda sc, v: sc.length_u_m / (2 * v)),
    (2, lambda sc, v: sc.length_w_m / (2 * v)),
])
def test_correlation_time_is_the_scale_length_over_the_airspeed(component, tau_of):
    # Yeager's first-order forms: L_u / V for u, L / (2 V) for v and w
    v, dt = 3.35, 0.01
    sc = dryden_scales(3.3, 6.0)
    tau = tau_of(sc, v)
    x = np.concatenate([_series(s, 60_000, dt, 3.3, v)[:, component] for s in range(4)])
    lag = round(tau / dt)
    r = np.corrcoef(x[:-lag], x[lag:])[0, 1]
    assert r == pytest.approx(math.exp(-1.0), abs=0.06)


def test_the_vertical_gust_does_not_hold_for_tens_of_seconds_near_the_ground():
    # JSBSim's own model took the altitude above sea level: a site at 488 m got a 440 m
    # vertical scale length, and 15 s means of 1-3 m/s at 3.3 m. The spec's L_w is the height.
    g = _series(29, 60 * 1000, 0.001, 3.3, 3.35)
    means_15s = g[:, 2].reshape(4, -1).mean(axis=1)
    assert np.all(np.abs(means_15s) < 0.25)


def test_the_gust_turns_with_the_mean_wind():
    # u lies along the wind's azimuth: a wind toward the east puts u on east, v on south
    a = DrydenTurbulence(DrydenParams(6.0), np.random.default_rng(3))
    b = DrydenTurbulence(DrydenParams(6.0), np.random.default_rng(3))
    for _ in range(200):
        ga = a.update(0.01, 3.3, 3.0, 0.0)
        gb = b.update(0.01, 3.3, 3.0, math.pi / 2)
    assert gb[1] == pytest.approx(ga[0])
    assert gb[0] == pytest.approx(-ga[1])
    assert gb[2] == pytest.approx(ga[2])


def test_one_seed_gives_one_field_and_another_seed_another():
    a, b, c = (_series(s, 500, 0.01, 3.3, 3.0) for s in (7, 7, 8))
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)


def test_no_wind_gives_no_turbulence():
    assert not np.any(_series(1, 300, 0.01, 3.3, 0.0, w20=0.0))


@given(w20=st.floats(0.0, 40.0), h=st.floats(0.0, 500.0), v=st.floats(0.0, 30.0),
       dt=st.floats(1e-4, 0.5))
@settings(max_examples=60, deadline=None)
def test_every_step_is_finite_and_bounded(w20, h, v, dt):
    t = DrydenTurbulence(DrydenParams(w20), np.random.default_rng(0))
    sc = dryden_scales(h, w20)
    for _ in range(20):
        g = t.update(dt, h, v)
        assert all(math.isfinite(x) for x in g)
        # six sigma of a Gaussian: a bound no sound step crosses in 20 draws
        assert abs(g[2]) <= 6 * sc.sigma_w_mps + 1e-12
        assert math.hypot(g[0], g[1]) <= 6 * math.sqrt(2) * sc.sigma_u_mps + 1e-12


@pytest.mark.parametrize(("kw", "field"), [
    ({"wind_at_6m_mps": -1.0}, "wind_at_6m_mps"),
    ({"wind_at_6m_mps": math.nan}, "wind_at_6m_mps"),
    ({"wind_at_6m_mps": 3.0, "min_airspeed_mps": 0.0}, "min_airspeed_mps"),
])
def test_bad_parameters_name_the_field(kw, field):
    with pytest.raises(ValueError, match=field):
        DrydenParams(**kw)


def test_the_plants_air_sees_the_gust_and_jsbsims_own_turbulence_is_off():
    # GIVEN the plant over a site 488 m above the sea with the scenario's turbulence set
    af = load_airframe("airframes/pelican.json")
    plant = JsbsimPlant(af, GeoOrigin(alt_m=488.0),
                        WindConfig((0.0, 0.0, 0.0), turbulence_wind_at_6m_mps=6.0,
                                   turbulence_severity=4), seed=29)
    try:
        assert plant.fdm["atmosphere/turb-type"] == 0
        hover = [af.mass_kg * 9.80665 / len(af.rotors)] * len(af.rotors)
        for _ in range(50):
            plant.step(hover, 0.0)
        still = plant.air_velocity_frd_mps()
        # WHEN a 2 m/s downward gust is set
        plant.set_gust_ned((0.0, 0.0, 2.0))
        plant.step(hover, 0.0)
        # THEN the body moves 2 m/s up through the air (FRD z: -2 m/s), nothing else
        air = plant.air_velocity_frd_mps()
        assert air[2] - still[2] == pytest.approx(-2.0, abs=0.02)
        assert abs(air[0] - still[0]) < 0.05 and abs(air[1] - still[1]) < 0.05
    finally:
        plant.close()


def _gusts(scenario: str, seed: int, steps: int = 300) -> list[tuple[float, float, float] | None]:
    sc = load_scenario(scenario)
    sim = Simulation(load_airframe(sc.airframe), sc, seed)
    try:
        out = []
        for _ in range(steps):
            sim.step([0.0] * 4, False)
            out.append(sim.turbulence.gust_ned_mps if sim.turbulence is not None else None)
        return out
    finally:
        sim.close()


def test_the_outdoor_scenario_flies_its_seeds_turbulence_and_the_indoor_one_none():
    a = _gusts("scenarios/hover_outdoor.json", 5)
    assert a == _gusts("scenarios/hover_outdoor.json", 5)
    assert a != _gusts("scenarios/hover_outdoor.json", 6)
    assert all(g is not None and any(g) for g in a)
    assert set(_gusts("scenarios/hover_indoor.json", 5, 10)) == {None}
