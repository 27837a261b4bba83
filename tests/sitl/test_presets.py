"""sitl/presets.py: the paper preset as its sources give it, and bad presets named.

GIVEN the shipped ``paper`` preset
THEN it is eq. 16 without integral, the firmware's observer (poles -20, -3, -0.05 from
     L = 23.05, 61.15, 3) and the 4-state scale EKF, and the companion given its options
     builds an EKF whose accelerometer-bias state is off.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from companion.daemon import build_parser, companion_params
from sitl.presets import load_preset, shipped
from wire.config import ConfigError


def test_paper_is_shipped_and_is_eq16_without_integral():
    assert "paper" in shipped()
    p = load_preset("paper")
    assert p.params["MPC_XY_I"] == 0.0 and p.params["MPC_Z_I"] == 0.0
    assert (p.params["MPC_XY_P"], p.params["MPC_XY_VEL_P"]) == (4.0, 8.0)
    assert p.params["MPC_REF_W0"] == 2.5 and p.params["MPC_REF_ZETA"] == 1.0


def test_the_observer_poles_are_the_roots_of_the_firmwares_gains():
    p = load_preset("paper")
    poles = sorted(p.params[f"OBS_XY_P{i}"] for i in (1, 2, 3))
    # eq. 10: det(sI - (A - L H)) = s^3 + L1 s^2 + L2 s + L3 for the firmware's L
    roots = sorted(np.roots([1.0, 23.05, 61.15, 3.0]).real)
    assert poles == pytest.approx(roots, abs=1e-9)


def test_the_companion_takes_the_papers_four_state_filter():
    p = load_preset("paper")
    assert p.companion_args == ("--scale-states", "4", "--time-offset-est", "off")
    four = companion_params(build_parser().parse_args(list(p.companion_args)))
    assert four.ekf.accel_bias_std_mps2 == 0.0
    assert four.ekf.accel_bias_random_walk_mps2_per_sqrts == 0.0
    # the paper fuses each pose at its frame's stamp
    assert four.time_offset_est is False
    five = companion_params(build_parser().parse_args([]))
    assert five.ekf.accel_bias_std_mps2 > 0.0
    assert five.time_offset_est is True


@pytest.mark.parametrize(("doc", "names"), [
    ({"autopilot": {"MPC_NOPE": {"value": 1.0, "source": "x"}}}, "autopilot.MPC_NOPE"),
    ({"autopilot": {"MPC_XY_P": {"value": 1e6, "source": "x"}}}, "MPC_XY_P"),
    ({"autopilot": {"MPC_XY_P": {"value": 4.0}}}, "source"),
    ({"companion": {"scale-states": {"value": 4, "source": ""}}}, "companion"),
])
def test_a_bad_preset_is_refused_naming_its_field(tmp_path, doc, names):
    full = {"name": "bad", "description": "", "autopilot": {}, "companion": {}, **doc}
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(full))
    with pytest.raises(ConfigError, match=names):
        load_preset(str(f))


def test_an_unknown_name_lists_the_shipped_ones():
    with pytest.raises(ConfigError, match="shipped: .*paper"):
        load_preset("nope")
