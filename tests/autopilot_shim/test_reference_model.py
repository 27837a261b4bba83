"""Tests of the limited, overshoot-free reference model (paper eq. 15)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot_shim.reference_model import ReferenceModel, ReferenceModelParams, RefState

EPS = 1e-9


def step_response(rm: ReferenceModel, cmd, dt: float, seconds: float, settle=None):
    """Rows of (pos, vel, acc); stops early once within ``settle`` of the command at rest."""
    n = int(math.ceil(seconds / dt))
    rows = []
    upd = rm.update
    for k in range(n):
        s = upd(dt, cmd)
        rows.append(s.pos_ned_m + s.vel_ned_mps + s.acc_ned_mps2)
        if settle is not None and k % 100 == 0:
            p, v = s.pos_ned_m, s.vel_ned_mps
            if max(abs(p[i] - cmd[i]) for i in range(3)) < settle and max(map(abs, v)) < settle:
                break
    return np.array(rows)


def rm_share(p: ReferenceModelParams) -> float:
    """Share of the xy limits an x-only step gets (the y floor takes the rest)."""
    return 1.0 / math.sqrt(1.0 + p.xy_share_min ** 2)


def settle_time(step: float, acc: float, vel: float, p: ReferenceModelParams) -> float:
    slow = p.omega0_rad_s * (p.zeta - math.sqrt(p.zeta ** 2 - 1.0))
    return abs(step) / vel + 2.0 * vel / acc + 15.0 / slow


signs = st.sampled_from([-1.0, 1.0])


@settings(max_examples=40, deadline=None)
@given(
    step=st.tuples(signs, st.floats(-3.0, 2.0)).map(lambda t: t[0] * 10.0 ** t[1]),
    acc=st.floats(0.5, 10.0),
    vel=st.floats(1.0, 8.0),
    omega0=st.floats(1.5, 6.0),
    zeta=st.floats(1.0, 1.5),
    dt=st.sampled_from([0.001, 0.002, 0.005]),
)
def test_vertical_step_never_overshoots_never_exceeds_limits_and_converges(
        step, acc, vel, omega0, zeta, dt):
    p = ReferenceModelParams(omega0_rad_s=omega0, zeta=zeta, acc_max_z_mps2=acc,
                             vel_max_z_mps=vel)
    rm = ReferenceModel(p)
    tol = 1e-4 * max(1.0, abs(step))
    out = step_response(rm, (0.0, 0.0, step), dt, settle_time(step, acc, vel, p), settle=tol)
    pz, vz, az = out[:, 2], out[:, 5], out[:, 8]
    assert np.all(np.sign(step) * (pz - step) <= EPS * max(1.0, abs(step)))  # no overshoot
    assert np.all(np.sign(step) * pz >= -EPS)  # never moves backwards past the start
    assert np.abs(az).max() <= acc * (1 + EPS)
    assert np.abs(vz).max() <= vel * (1 + EPS)
    assert abs(pz[-1] - step) < tol  # converged
    assert abs(vz[-1]) < tol
    assert np.all(out[:, 0:2] == 0.0)


@settings(max_examples=40, deadline=None)
@given(
    dist=st.floats(-3.0, 2.0).map(lambda e: 10.0 ** e),
    heading=st.floats(-math.pi, math.pi),
    acc=st.floats(0.5, 10.0),
    vel=st.floats(1.0, 8.0),
)
def test_horizontal_step_bounds_the_xy_norms_goes_straight_and_never_overshoots(
        dist, heading, acc, vel):
    p = ReferenceModelParams(acc_max_xy_mps2=acc, vel_max_xy_mps=vel)
    rm = ReferenceModel(p)
    cmd = (dist * math.cos(heading), dist * math.sin(heading), 0.0)
    tol = 1e-4 * max(1.0, dist)
    out = step_response(rm, cmd, 0.001, settle_time(dist, acc, vel, p), settle=tol)
    a_xy = np.hypot(out[:, 6], out[:, 7])
    v_xy = np.hypot(out[:, 3], out[:, 4])
    assert a_xy.max() <= acc * (1 + EPS)
    assert v_xy.max() <= vel * (1 + EPS)
    for i in (0, 1):
        assert np.all(np.sign(cmd[i]) * (out[:, i] - cmd[i]) <= EPS * max(1.0, dist))
    # straight line when both axes get their geometric share (not floored)
    u = np.array(cmd[:2]) / dist
    if np.abs(u).min() > p.xy_share_min:
        cross = out[:, 0] * u[1] - out[:, 1] * u[0]
        assert np.abs(cross).max() < 1e-9 * max(1.0, dist)
    assert np.hypot(out[-1, 0] - cmd[0], out[-1, 1] - cmd[1]) < 2 * tol  # converged


@pytest.mark.parametrize("zeta, step", [(1.0, 0.01), (1.0, 0.2), (1.0, -0.5), (1.0, 0.63),
                                        (1.3, 0.01), (1.3, -0.1), (1.3, 0.14)])
def test_small_step_is_exactly_the_linear_eq15_response(zeta, step):
    p = ReferenceModelParams(zeta=zeta)
    w0 = p.omega0_rad_s
    k = w0 * (zeta + math.sqrt(zeta ** 2 - 1))
    assert abs(step) <= rm_share(p) * p.acc_max_xy_mps2 / k ** 2  # unsaturated range
    rm = ReferenceModel(p)
    dt = 0.001
    out = step_response(rm, (step, 0.0, 0.0), dt, 6.0)
    t = dt * np.arange(1, len(out) + 1)
    if zeta == 1.0:
        pos = step * (1 - (1 + w0 * t) * np.exp(-w0 * t))
        vel = step * w0 * w0 * t * np.exp(-w0 * t)
    else:
        s = math.sqrt(zeta ** 2 - 1)
        r1, r2 = -w0 * (zeta - s), -w0 * (zeta + s)
        pos = step * (1 - (r2 * np.exp(r1 * t) - r1 * np.exp(r2 * t)) / (r2 - r1))
        vel = step * (-r1 * r2) * (np.exp(r1 * t) - np.exp(r2 * t)) / (r2 - r1)
    assert np.abs(out[:, 0] - pos).max() < 1e-5 * abs(step)
    assert np.abs(out[:, 3] - vel).max() < 1e-5 * abs(step)
    # the acceleration is eq. 15 evaluated along the trajectory (mid-step)
    tm = t - dt / 2
    pm = np.interp(tm, t, out[:, 0], left=0.0)
    vm = np.interp(tm, t, out[:, 3], left=0.0)
    acc_eq15 = w0 ** 2 * (step - pm) - 2 * zeta * w0 * vm
    assert np.abs(out[1:, 6] - acc_eq15[1:]).max() < 1e-3 * abs(step) * w0 ** 2


def test_large_step_accelerates_and_brakes_at_the_limit_like_fig6():
    p = ReferenceModelParams(vel_max_xy_mps=8.0)
    rm = ReferenceModel(p)
    out = step_response(rm, (0.0, 40.0, 0.0), 0.001, 20.0)
    ay, vy = out[:, 7], out[:, 4]
    a_lim, v_lim = rm.xy_limits[1], rm.xy_limits[3]
    assert ay[0] == pytest.approx(a_lim)  # starts at the limit
    assert vy.max() == pytest.approx(v_lim, rel=1e-6)  # cruises at the limit
    # the braking envelope takes over: decelerates with exactly the limit ...
    braking = np.flatnonzero(ay < -a_lim * (1 - 1e-9))
    assert braking.size > 1000
    # ... then arrives on the linear piece, with a continuous acceleration
    assert np.all(np.abs(np.diff(ay[braking[0]:])) < 0.01)
    assert out[-1, 1] == pytest.approx(40.0, abs=1e-4)


def test_moderate_step_brakes_softer_than_the_limit_through_eq15():
    rm = ReferenceModel()
    out = step_response(rm, (0.0, 20.0, 0.0), 0.001, 15.0)
    ay, vy = out[:, 7], out[:, 4]
    # at 3 m/s, eq. 15 starts braking (at 2.4 m) before the envelope (at 1.45 m) would
    assert -rm.xy_limits[1] < ay.min() < -2.0
    # the acceleration only jumps where the velocity limit is entered (4 -> 0 m/s^2);
    # leaving the cruise and the whole braking are continuous
    cruise_end = int(np.flatnonzero(vy >= rm.xy_limits[3] * (1 - 1e-12))[-1])
    assert np.abs(np.diff(ay[cruise_end:])).max() < 0.025  # eq. 15 jerk w0^2 v = 19 m/s^3


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.floats(-20, 20), st.floats(-20, 20), st.floats(-10, 10),
                          st.integers(1, 3000)), min_size=1, max_size=8))
def test_any_command_sequence_respects_acc_norm_and_vertical_limits(commands):
    p = ReferenceModelParams()
    rm = ReferenceModel(p)
    for x, y, z, n in commands:
        for _ in range(n):
            s = rm.update(0.001, (x, y, z))
            ax, ay, az = s.acc_ned_mps2
            assert math.hypot(ax, ay) <= p.acc_max_xy_mps2 * (1 + EPS)
            assert abs(az) <= p.acc_max_z_mps2 * (1 + EPS)
            assert abs(s.vel_ned_mps[2]) <= p.vel_max_z_mps * (1 + EPS)


def test_nan_axis_holds_the_previous_command():
    rm = ReferenceModel()
    rm.reset((1.0, 2.0, -3.0))
    step_response(rm, (5.0, math.nan, math.nan), 0.001, 10.0)
    s = rm.state
    assert s.pos_ned_m == pytest.approx((5.0, 2.0, -3.0), abs=1e-6)
    step_response(rm, (math.nan, math.nan, -6.0), 0.001, 10.0)
    assert rm.state.pos_ned_m == pytest.approx((5.0, 2.0, -6.0), abs=1e-6)
    assert rm.command_ned_m == (5.0, 2.0, -6.0)


def test_reset_sets_state_and_command():
    rm = ReferenceModel()
    rm.reset((1.0, -1.0, -2.0), (0.5, 0.0, 0.0))
    assert rm.state == RefState((1.0, -1.0, -2.0), (0.5, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert rm.command_ned_m == (1.0, -1.0, -2.0)
    # moving past its own command after a reset: comes back, with bounded acceleration
    out = step_response(rm, (math.nan, math.nan, math.nan), 0.001, 10.0)
    assert np.abs(out[:, 6]).max() <= 4.0 * (1 + EPS)
    assert out[-1, 0] == pytest.approx(1.0, abs=1e-4)


def test_reset_with_velocity_toward_a_close_command_brakes_at_the_limit():
    p = ReferenceModelParams()
    rm = ReferenceModel(p)
    rm.reset((0.0, 0.0, 0.0), (0.0, 0.0, 1.5))
    out = step_response(rm, (0.0, 0.0, 0.1), 0.001, 8.0)
    # the overshoot cannot be avoided (stopping distance 0.375 m): full braking until the
    # command is passed, then back with eq. 15 inside the limits
    passed = int(np.flatnonzero(out[:, 2] > 0.1)[0])
    assert np.all(out[:passed, 8] == pytest.approx(-p.acc_max_z_mps2))
    assert np.abs(out[:, 8]).max() <= p.acc_max_z_mps2 * (1 + EPS)
    assert np.abs(out[:, 5]).max() <= p.vel_max_z_mps * (1 + EPS)
    assert out[-1, 2] == pytest.approx(0.1, abs=1e-4)


def test_zero_dt_returns_the_last_state():
    rm = ReferenceModel()
    s = rm.update(0.001, (1.0, 0.0, 0.0))
    assert rm.update(0.0, (5.0, 5.0, 5.0)) is s


@pytest.mark.parametrize("kw", [{"zeta": 0.7}, {"omega0_rad_s": 0.0}, {"acc_max_xy_mps2": -1.0},
                                {"vel_max_z_mps": 0.0}, {"xy_share_min": 0.0}])
def test_invalid_params_are_rejected(kw):
    with pytest.raises(ValueError):
        ReferenceModelParams(**kw)
