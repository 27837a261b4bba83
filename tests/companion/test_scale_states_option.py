"""`python -m companion --scale-states 4|5|6 --accel-bias-prior fixed|since-rest`: which
scale EKF the core gets (the paper's 4 states, the default 5, or 6 with the accelerometer's
scale error and the MPU-6000's figures)."""

from __future__ import annotations

import pytest

from companion.core import CompanionParams
from companion.daemon import SIX_STATE_IMU_FIGURES, build_parser, companion_params

DEFAULT_EKF = CompanionParams().ekf


@pytest.mark.parametrize(("argv", "bias_std", "scale_std", "since_rest"), [
    ([], DEFAULT_EKF.accel_bias_std_mps2, 0.0, True),
    (["--scale-states", "5"], DEFAULT_EKF.accel_bias_std_mps2, 0.0, True),
    (["--scale-states", "4"], 0.0, 0.0, True),
    (["--scale-states", "6"], SIX_STATE_IMU_FIGURES["accel_bias_std_mps2"],
     SIX_STATE_IMU_FIGURES["accel_scale_std"], True),
    (["--scale-states", "6", "--accel-bias-prior", "fixed"],
     SIX_STATE_IMU_FIGURES["accel_bias_std_mps2"], SIX_STATE_IMU_FIGURES["accel_scale_std"],
     False),
    (["--accel-bias-prior", "fixed"], DEFAULT_EKF.accel_bias_std_mps2, 0.0, False),
])
def test_the_option_picks_the_filter(argv, bias_std, scale_std, since_rest):
    p = companion_params(build_parser().parse_args(argv))
    assert p.ekf.accel_bias_std_mps2 == bias_std
    assert p.ekf.accel_scale_std == scale_std
    assert p.accel_bias_prior_since_rest is since_rest


def test_the_default_bias_walk_is_the_flown_imus():
    # the realistic world's IMU bias drifts by RotorS's ADIS16448 random walk; the companion's
    # EKF is given the same figure, not the pure filter's 1e-3
    from companion.scale_ekf import ScaleEkfParams
    from sim.realism import load_realism

    world = load_realism("pelican_real").imu
    assert DEFAULT_EKF.accel_bias_random_walk_mps2_per_sqrts == pytest.approx(
        world.gauss_markov.accel_random_walk_mps3_per_sqrthz)
    assert DEFAULT_EKF.accel_bias_random_walk_mps2_per_sqrts > (
        ScaleEkfParams().accel_bias_random_walk_mps2_per_sqrts)


def test_the_six_state_figures_are_the_parts():
    # +-3 % sensitivity tolerance (MPU-6000 datasheet) as one sigma; a positive bias prior
    assert SIX_STATE_IMU_FIGURES["accel_scale_std"] == 0.03
    assert SIX_STATE_IMU_FIGURES["accel_bias_std_mps2"] > 0.0


@pytest.mark.parametrize("bad", [["--scale-states", "7"], ["--accel-bias-prior", "grown"]])
def test_an_unknown_choice_is_a_usage_error(bad, capsys):
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(bad)
    assert e.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


def test_the_ground_clearance_is_the_vehicles_own():
    # GIVEN a landing gear that holds the camera 0.17 m over the ground, measured to 5 mm
    p = companion_params(build_parser().parse_args(
        ["--ground-clearance-m", "0.17", "--ground-clearance-std-m", "0.005"]))
    assert p.ground_clearance_m == 0.17 and p.ground_clearance_std_m == 0.005
    # the defaults are the core's
    d = companion_params(build_parser().parse_args([]))
    assert d.ground_clearance_m == CompanionParams().ground_clearance_m
    assert d.ground_clearance_std_m == CompanionParams().ground_clearance_std_m


@pytest.mark.parametrize("value", ["-0.1", "nan", "inf", "tall"])
def test_a_ground_clearance_that_is_not_a_length_is_a_usage_error(value, capsys):
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(["--ground-clearance-m", value])
    assert exc.value.code == 2
    assert "--ground-clearance-m" in capsys.readouterr().err


def test_the_bias_states_figures_can_be_given_for_another_imu():
    p = companion_params(build_parser().parse_args(
        ["--accel-bias-walk", "0.006", "--accel-bias-std", "0.004"]))
    assert p.ekf.accel_bias_random_walk_mps2_per_sqrts == 0.006
    assert p.ekf.accel_bias_std_mps2 == 0.004
    # with six states the given figure wins over the sixth state's
    six = companion_params(build_parser().parse_args(
        ["--scale-states", "6", "--accel-bias-walk", "0.002"]))
    assert six.ekf.accel_bias_random_walk_mps2_per_sqrts == 0.002
    assert six.ekf.accel_scale_std == SIX_STATE_IMU_FIGURES["accel_scale_std"]


@pytest.mark.parametrize(("argv", "word"), [
    (["--scale-states", "4", "--accel-bias-walk", "0.006"], "bias state"),
    (["--accel-bias-std", "-1"], "accel_bias_std_mps2"),
    (["--accel-bias-walk", "nan"], "accel_bias_random_walk"),
])
def test_bias_figures_the_filter_cannot_take_are_refused_naming_them(argv, word):
    with pytest.raises(ValueError, match=word):
        companion_params(build_parser().parse_args(argv))
