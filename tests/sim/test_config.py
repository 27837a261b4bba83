"""Bad airframe and scenario files are refused with file, field and rule in the message."""

import json
import re

import pytest

from sim.airframe import load_airframe
from sim.scenario import load_scenario
from wire.config import ConfigError

GOOD_AIRFRAME = json.load(open("airframes/pelican.json"))
GOOD_SCENARIO = json.load(open("scenarios/hover_indoor.json"))


def _write(tmp_path, name, data):
    p = tmp_path / name
    p.write_text(json.dumps(data) if not isinstance(data, str) else data)
    return p


@pytest.mark.parametrize(
    "mutate, field, rule",
    [
        (lambda d: d.update(mass_kg=-1), "mass_kg", "minimum"),
        (lambda d: d["rotors"][2].update(spin="left"), "rotors[2].spin", "is not one of"),
        (lambda d: d["rotor"].pop("time_constant_s"), "rotor", "time_constant_s"),
        (lambda d: d["inertia_kgm2"].update(ixx="big"), "inertia_kgm2.ixx", "not of type"),
        (lambda d: d.update(colour="red"), "<root>", "colour"),
        (lambda d: d["sensors"]["baro"].update(noise_pa=-2), "sensors.baro.noise_pa", "minimum"),
    ],
)
def test_bad_airframe_is_refused_naming_file_field_and_rule(tmp_path, mutate, field, rule):
    data = json.loads(json.dumps(GOOD_AIRFRAME))
    mutate(data)
    p = _write(tmp_path, "bad.json", data)
    with pytest.raises(ConfigError) as e:
        load_airframe(p)
    msg = str(e.value)
    assert msg.startswith(f"{p}: {field}:")
    assert rule in msg


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda d: d.update(takeoff_alt_m=0), "takeoff_alt_m"),
        (lambda d: d.update(timeline=[{"t_s": 1, "type": "impulse", "axis": "y"}]), "timeline[0]"),
        (lambda d: d.update(timeline=[{"t_s": 1, "type": "kick"}]), "timeline[0].type"),
        (lambda d: d.update(wind={"turbulence": {"wind_at_6m_mps": 3, "severity": 9}}),
         "wind.turbulence.severity"),
    ],
)
def test_bad_scenario_is_refused_naming_the_field(tmp_path, mutate, field):
    data = json.loads(json.dumps(GOOD_SCENARIO))
    mutate(data)
    p = _write(tmp_path, "s.json", data)
    with pytest.raises(ConfigError, match="^" + re.escape(f"{p}: {field}")):
        load_scenario(p)


def test_syntax_error_names_file_and_line(tmp_path):
    p = _write(tmp_path, "broken.json", '{"name": "x",\n "mass_kg": }')
    with pytest.raises(ConfigError, match=r"broken.json: line 2 column"):
        load_airframe(p)


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_airframe(tmp_path / "nope.json")


@pytest.mark.parametrize("name", ["hover_indoor", "hover_outdoor", "push_y", "pull_hold", "push_z"])
def test_shipped_scenarios_load(name):
    sc = load_scenario(f"scenarios/{name}.json")
    assert sc.name == name
    assert sc.hover_start_s < sc.land_at_s < sc.max_sim_time_s
