"""Tests of the multirotor mixer: geometry signs, exact mixing, saturation priorities."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot_shim.mixer import Mixer, Rotor, effectiveness_matrix, hexa_x, quad_plus, quad_x

KM = 0.016
CT = 8.0
ARM = 0.21

AIRFRAMES = {
    "quad_x": quad_x(ARM, KM, CT),
    "quad_plus": quad_plus(ARM, KM, CT),
    "hexa_x": hexa_x(ARM, KM, CT),
    # an asymmetric quad: longer rear arms, stronger rear rotors
    "quad_asym": [Rotor(0.15, 0.2, KM, 7.0), Rotor(-0.25, -0.2, KM, 9.0),
                  Rotor(0.15, -0.2, -KM, 7.0), Rotor(-0.25, 0.2, -KM, 9.0)],
}
FACS = [0.0, 0.5, 1.0]


@pytest.mark.parametrize(
    "rotor, expected",
    [
        (Rotor(0.2, 0.0, 0.0, 1.0), (1.0, 0.0, 0.2, 0.0)),  # front: nose up (+pitch)
        (Rotor(-0.2, 0.0, 0.0, 1.0), (1.0, 0.0, -0.2, 0.0)),  # rear: nose down
        (Rotor(0.0, 0.2, 0.0, 1.0), (1.0, -0.2, 0.0, 0.0)),  # right: rolls left (-roll)
        (Rotor(0.0, -0.2, 0.0, 1.0), (1.0, 0.2, 0.0, 0.0)),  # left: rolls right
        (Rotor(0.0, 0.0, 0.05, 1.0), (1.0, 0.0, 0.0, 0.05)),  # CCW (km > 0): +yaw (nose right)
        (Rotor(0.0, 0.0, -0.05, 1.0), (1.0, 0.0, 0.0, -0.05)),  # CW: -yaw
    ],
)
def test_effectiveness_signs_are_r_cross_f_in_frd(rotor, expected):
    b = effectiveness_matrix([rotor])[:, 0]
    assert np.allclose(b, expected)
    # r x F with F = (0, 0, -f) along body -z
    f = 1.0
    r_cross_f = np.cross([rotor.px_m, rotor.py_m, 0.0], [0.0, 0.0, -f])
    assert np.allclose(b[1:3], r_cross_f[:2])


def test_single_rotor_allocation_signs():
    mixer = Mixer(quad_x(ARM, KM, CT), thr_mdl_fac=0.0)
    # only the front-right CCW rotor: up, nose up, roll left, yaw right
    thrust, (tx, ty, tz) = mixer.allocate([1.0, 0.0, 0.0, 0.0])
    assert thrust == pytest.approx(CT)
    assert tx < 0 and ty > 0 and tz > 0


@pytest.mark.parametrize("name", list(AIRFRAMES))
@pytest.mark.parametrize("fac", FACS)
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_mix_then_allocate_returns_the_command_when_not_saturated(name, fac, data):
    rotors = AIRFRAMES[name]
    mixer = Mixer(rotors, thr_mdl_fac=fac)
    u = data.draw(st.lists(st.floats(0.25, 0.75), min_size=len(rotors), max_size=len(rotors)))
    thrust, torque = mixer.allocate(u)
    out = mixer.mix(thrust, torque)
    if mixer.saturated:  # min-norm solution of a hexa may leave [0, 1]; rare in this range
        assert len(rotors) > 4
        return
    thrust2, torque2 = mixer.allocate(out)
    assert thrust2 == pytest.approx(thrust, abs=1e-9)
    assert np.allclose(torque2, torque, atol=1e-9)
    if len(rotors) == 4:  # unique solution: the commands themselves
        assert np.allclose(out, u, atol=1e-9)


@pytest.mark.parametrize("name", list(AIRFRAMES))
@settings(max_examples=60, deadline=None)
@given(thrust=st.floats(-10.0, 80.0), tx=st.floats(-5, 5), ty=st.floats(-5, 5),
       tz=st.floats(-2, 2))
def test_saturated_commands_stay_in_unit_range(name, thrust, tx, ty, tz):
    mixer = Mixer(AIRFRAMES[name], thr_mdl_fac=1.0)
    out = mixer.mix(thrust, (tx, ty, tz))
    assert all(0.0 <= v <= 1.0 for v in out)


@pytest.mark.parametrize("name", list(AIRFRAMES))
@settings(max_examples=60, deadline=None)
@given(frac=st.floats(0.0, 0.9), heading=st.floats(-math.pi, math.pi),
       tz=st.floats(-3.0, 3.0).filter(lambda v: abs(v) > 1e-3),
       thrust_frac=st.floats(0.05, 0.95))
def test_yaw_gives_way_and_roll_pitch_torque_is_kept_exactly(name, frac, heading, tz,
                                                             thrust_frac):
    rotors = AIRFRAMES[name]
    mixer = Mixer(rotors, thr_mdl_fac=1.0)
    # a roll/pitch torque that fits: a fraction of the largest along this heading
    tmax = sum(r.ct_n for r in rotors)
    lim = max_rp_torque(mixer, heading)
    tx, ty = frac * lim * math.cos(heading), frac * lim * math.sin(heading)
    out = mixer.mix(thrust_frac * tmax, (tx, ty, tz))
    thrust, (ax, ay, az) = mixer.allocate(out)
    assert (ax, ay) == pytest.approx((tx, ty), abs=1e-9)  # roll/pitch kept exactly
    assert abs(az) <= abs(tz) + 1e-9 and az * tz >= -1e-12  # yaw reduced, same sign
    assert all(0.0 <= v <= 1.0 for v in out)


def max_rp_torque(mixer, heading, tol=1e-9):
    """Largest roll/pitch torque along ``heading`` that fits at some collective (bisection)."""
    lo, hi = 0.0, 50.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        out = mixer.mix(0.0, (mid * math.cos(heading), mid * math.sin(heading), 0.0))
        _, (ax, ay, _) = mixer.allocate(out)
        if math.hypot(ax, ay) >= mid * (1 - tol):
            lo = mid
        else:
            hi = mid
    return lo


@pytest.mark.parametrize("name", list(AIRFRAMES))
@settings(max_examples=40, deadline=None)
@given(heading=st.floats(-math.pi, math.pi), scale=st.floats(1.2, 20.0),
       tz=st.floats(-1.0, 1.0))
def test_infeasible_roll_pitch_is_scaled_keeping_its_ratio(name, heading, scale, tz):
    mixer = Mixer(AIRFRAMES[name], thr_mdl_fac=1.0)
    lim = max_rp_torque(mixer, heading)
    tx, ty = scale * lim * math.cos(heading), scale * lim * math.sin(heading)
    out = mixer.mix(10.0, (tx, ty, tz))
    assert mixer.saturated
    _, (ax, ay, az) = mixer.allocate(out)
    # same direction (ratio), magnitude at the limit, no yaw left
    assert ax * ty - ay * tx == pytest.approx(0.0, abs=1e-9 * scale * lim * lim + 1e-12)
    assert ax * tx + ay * ty > 0
    assert math.hypot(ax, ay) == pytest.approx(lim, rel=1e-6)
    assert az == pytest.approx(0.0, abs=1e-9)


def test_yaw_scaled_to_the_largest_value_that_fits_without_moving_the_collective():
    mixer = Mixer(quad_x(ARM, KM, CT), thr_mdl_fac=0.0)
    # hover thrust, small roll, huge yaw: yaw is cut to what fits at the same collective
    out = mixer.mix(12.7, (0.1, 0.0, 5.0))
    thrust, (tx, ty, tz) = mixer.allocate(out)
    assert thrust == pytest.approx(12.7)
    assert (tx, ty) == pytest.approx((0.1, 0.0))
    assert 0.0 < tz < 5.0
    # one more bit of yaw would not fit: a rotor sits at a bound
    assert min(out) == pytest.approx(0.0, abs=1e-9) or max(out) == pytest.approx(1.0)


def test_collective_gives_way_to_roll_and_pitch_and_yaw_gives_way_to_the_collective():
    mixer = Mixer(quad_x(ARM, KM, CT), thr_mdl_fac=0.0)
    torque = (0.3, -0.2, 0.05)
    # far too much thrust: roll and pitch kept, thrust reduced to what fits
    out = mixer.mix(100.0, torque)
    thrust, tq = mixer.allocate(out)
    assert mixer.saturated
    assert np.allclose(tq[:2], torque[:2])
    assert thrust < 4 * CT and max(out) == pytest.approx(1.0)
    # zero thrust: the collective is raised for roll and pitch only, never for yaw
    out = mixer.mix(0.0, torque)
    thrust, tq = mixer.allocate(out)
    assert np.allclose(tq[:2], torque[:2])
    assert 0.0 <= tq[2] <= torque[2] + 1e-12
    assert min(out) == pytest.approx(0.0)
    rp_only = mixer.allocate(mixer.mix(0.0, (0.3, -0.2, 0.0)))[0]
    assert thrust == pytest.approx(rp_only)
    # a pure yaw demand at low thrust adds no thrust at all
    out = mixer.mix(2.5, (0.0, 0.0, 0.3))
    assert mixer.allocate(out)[0] == pytest.approx(2.5)


def test_thrust_model_factor_inverts_exactly():
    for fac in FACS:
        mixer = Mixer(quad_x(ARM, KM, CT), thr_mdl_fac=fac)
        out = mixer.mix(16.0, (0.0, 0.0, 0.0))
        # equal commands, each giving a quarter of the thrust
        t = 16.0 / 4 / CT
        assert np.allclose(out, out[0])
        assert (1 - fac) * out[0] + fac * out[0] ** 2 == pytest.approx(t)
        assert not mixer.saturated


@pytest.mark.parametrize("rotors, fac", [
    ([Rotor(0.1, 0.1, KM, CT)] * 4, 1.0),  # all at one point: no torque authority
    (quad_x(ARM, KM, CT)[:3], 1.0),  # too few rotors
    (quad_x(ARM, KM, CT), 1.5),  # bad thrust model factor
    ([Rotor(0.1, 0.1, KM, 0.0)] + quad_x(ARM, KM, CT)[1:], 1.0),  # no thrust coefficient
])
def test_invalid_configurations_are_rejected(rotors, fac):
    with pytest.raises(ValueError):
        Mixer(rotors, thr_mdl_fac=fac)
