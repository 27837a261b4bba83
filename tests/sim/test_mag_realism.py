"""The magnetometer realism (issue 14): the calibration's residual hard and soft iron, and
interference linear in the motors' current.

GIVEN the shipped profile's ``mag`` section (or synthetic figures where a rule is checked)
WHEN a seed's errors are drawn and applied to readings at several loads
THEN each error stays within its tolerance and reaches most of it over many seeds; the
     soft iron is symmetric; the interference is zero without current, grows linearly with
     it, and is at most interference_at_reference x |B| at the reference current; switching
     one effect off leaves the others' draws; in a simulation the reading is the ideal one
     through the drawn errors, and a profile without the section keeps today's readings.
"""

from __future__ import annotations

import copy
import json
from dataclasses import replace

import numpy as np
import pytest

from sim.airframe import load_airframe
from sim.mag_realism import (
    MAG_EFFECTS,
    RealisticMag,
    field_magnitude_gauss,
    realise_mag,
    reference_shaft_power_w,
)
from sim.realism import load_realism, profile_path, realism_from_dict
from sim.scenario import load_scenario
from sim.simulation import Simulation
from wire.config import ConfigError

B_NED = (0.21, 0.0, 0.43)
B = field_magnitude_gauss(B_NED)


def shipped():
    mag = load_realism("pelican_real").mag
    assert mag is not None
    return mag


def test_the_shipped_figures_and_their_units():
    m = shipped()
    assert m.hard_iron_enabled and m.soft_iron_enabled and m.interference_enabled
    assert m.hard_iron_tolerance_gauss == pytest.approx(0.016)  # 16 mGauss
    assert m.interference_at_reference == pytest.approx(0.30)
    assert 0.5 <= m.reference_throttle <= 0.75


def test_draws_stay_within_their_tolerances_and_reach_them():
    m = shipped()
    hs, ss, ks = [], [], []
    for seed in range(300):
        d = realise_mag(m, B, np.random.default_rng(seed))
        hs.append(d.hard_iron_frd_gauss)
        s = np.array(d.soft_iron)
        assert np.array_equal(s, s.T)  # soft iron is symmetric
        ss.append(s)
        ks.append(np.linalg.norm(d.interference_frd_gauss))
    hs, ss, ks = np.abs(np.array(hs)), np.abs(np.array(ss)), np.array(ks)
    assert hs.max() <= m.hard_iron_tolerance_gauss and hs.max() > 0.9 * m.hard_iron_tolerance_gauss
    assert ss.max() <= m.soft_iron_tolerance and ss.max() > 0.9 * m.soft_iron_tolerance
    top = m.interference_at_reference * B
    assert ks.max() <= top + 1e-12 and ks.max() > 0.9 * top
    assert np.median(ks) == pytest.approx(0.5 * top, rel=0.2)  # uniform size


def test_interference_is_linear_in_the_current():
    m = replace(shipped(), hard_iron_enabled=False, soft_iron_enabled=False)
    mag = RealisticMag(m, B, np.random.default_rng(3), reference_power_w=100.0,
                       reference_current_a=10.0)
    x = (0.2, 0.05, 0.4)
    assert mag.apply(x, 0.0, 0.0) == pytest.approx(x, abs=0)
    at_ref = np.subtract(mag.apply(x, 50.0, 10.0), x)  # the current rules, not the power
    twice = np.subtract(mag.apply(x, 50.0, 20.0), x)
    assert np.linalg.norm(at_ref) <= m.interference_at_reference * B
    assert np.linalg.norm(at_ref) > 0
    np.testing.assert_allclose(twice, 2 * at_ref, rtol=1e-12)
    # without a current (no battery model) the shaft power stands for it
    nobat = RealisticMag(m, B, np.random.default_rng(3), reference_power_w=100.0)
    np.testing.assert_allclose(np.subtract(nobat.apply(x, 50.0), x), 0.5 * at_ref, rtol=1e-12)


def test_hard_and_soft_iron_act_as_stated():
    m = replace(shipped(), interference_enabled=False)
    mag = RealisticMag(m, B, np.random.default_rng(11), reference_power_w=1.0)
    s, h = np.array(mag.draw.soft_iron), np.array(mag.draw.hard_iron_frd_gauss)
    for x in [(0.0, 0.0, 0.0), (0.21, 0.0, 0.43), (-0.1, 0.3, 0.2)]:
        np.testing.assert_allclose(mag.apply(x, 123.0), (np.eye(3) + s) @ x + h, atol=1e-15)


@pytest.mark.parametrize("off", MAG_EFFECTS)
def test_one_effect_off_leaves_the_other_draws(off):
    m = shipped()
    full = realise_mag(m, B, np.random.default_rng(5))
    part = realise_mag(load_realism("pelican_real").without(f"mag.{off}").mag, B,
                       np.random.default_rng(5))
    pairs = {"hard_iron": ("hard_iron_frd_gauss", (0.0, 0.0, 0.0)),
             "soft_iron": ("soft_iron", ((0.0,) * 3,) * 3),
             "motor_interference": ("interference_frd_gauss", (0.0, 0.0, 0.0))}
    for name, (field, zero) in pairs.items():
        want = zero if name == off else getattr(full, field)
        assert getattr(part, field) == want


def test_all_off_is_the_reading_itself():
    m = load_realism("pelican_real").without("mag").mag
    assert m is not None and not m.any_enabled
    mag = RealisticMag(m, B, np.random.default_rng(0), reference_power_w=1.0)
    assert mag.apply((0.1, -0.2, 0.3), 40.0, 7.0) == (0.1, -0.2, 0.3)


def mag_stream(realism, seed=1, steps=300, armed=True):
    af = load_airframe("airframes/pelican.json")
    sim = Simulation(af, load_scenario("scenarios/hover_indoor.json"), seed, realism=realism)
    out = []
    try:
        for _ in range(steps):
            s = sim.sensors()
            out.append(s.mag_frd_gauss)
            sim.step([af.hover_command] * 4, armed)
    finally:
        sim.close()
    return np.array(out), sim


def test_in_a_simulation_the_reading_is_the_ideal_one_through_the_drawn_errors():
    real = load_realism("pelican_real")
    no_mag = real.without("mag")
    with_mag, sim = mag_stream(real, armed=False)  # disarmed: no current, no interference
    plain, _ = mag_stream(no_mag, armed=False)
    assert sim.real_mag is not None
    d = sim.real_mag.draw
    want = plain @ (np.eye(3) + np.array(d.soft_iron)).T + np.array(d.hard_iron_frd_gauss)
    np.testing.assert_allclose(with_mag, want, atol=1e-12)
    # armed, the motors' current adds a field along the drawn direction
    flying, sim2 = mag_stream(real, armed=True)
    plain_flying, _ = mag_stream(no_mag, armed=True)
    extra = flying[-1] - ((np.eye(3) + np.array(d.soft_iron)) @ plain_flying[-1]
                          + np.array(d.hard_iron_frd_gauss))
    k = np.array(sim2.real_mag.draw.interference_frd_gauss)
    assert np.linalg.norm(extra) > 0
    np.testing.assert_allclose(np.cross(extra, k), 0.0, atol=1e-12)  # along k
    assert np.dot(extra, k) > 0


def test_a_profile_without_the_section_keeps_the_other_streams():
    # the mag draws come after every other realism draw: IMU and baro are the same
    real = load_realism("pelican_real")
    data = json.loads(profile_path("pelican_real").read_text())
    del data["mag"]
    without = realism_from_dict(data)
    assert without.mag is None and "mag.hard_iron" not in without.effects()
    for r in (real, without):
        af = load_airframe("airframes/pelican.json")
        sim = Simulation(af, load_scenario("scenarios/hover_indoor.json"), 2, realism=r)
        try:
            rows = []
            for _ in range(50):
                s = sim.sensors()
                rows.append((*s.accel_frd_mps2, *s.gyro_frd_rad_s, s.abs_pressure_hpa))
                sim.step([af.hover_command] * 4, True)
        finally:
            sim.close()
        if r is real:
            first = np.array(rows)
    np.testing.assert_array_equal(first, np.array(rows))


@pytest.mark.parametrize("path, bad, word", [
    (("hard_iron", "residual_tolerance", "unit"), "T", "unit"),
    (("soft_iron", "residual_tolerance", "value"), 0.9, "value"),
    (("motor_interference", "reference_throttle", "value"), 0.0, "value"),
    (("motor_interference", "interference_at_reference", "source"), "", "source"),
])
def test_an_invalid_mag_section_is_refused_naming_its_field(path, bad, word):
    data = copy.deepcopy(json.loads(profile_path("pelican_real").read_text()))
    node = data["mag"]
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = bad
    with pytest.raises(ConfigError) as e:
        realism_from_dict(data, "x.json")
    assert "mag" in str(e.value) and path[0] in str(e.value), str(e.value)


def test_the_reference_power_is_the_rotors_at_the_reference_throttle():
    assert reference_shaft_power_w([1e-6] * 4, 1000.0, 0.5) == pytest.approx(4 * 1e-6 * 500.0 ** 3)
    with pytest.raises(ValueError, match="reference_power_w"):
        RealisticMag(shipped(), B, np.random.default_rng(0), reference_power_w=0.0)
