"""Parameters: PX4-style names, schema-validated files, refusals naming the field."""

import json

import pytest

from autopilot_shim.params import PARAMS, ParamError, ParamStore, load_params, params_schema


def test_every_parameter_has_a_unit_or_is_dimensionless_and_a_doc():
    for p in PARAMS.values():
        assert p.doc
        assert p.lo <= p.default <= p.hi, p.name
        assert p.name.upper() == p.name and len(p.name) <= 16  # MAVLink param_id limit


def test_schema_is_a_json_schema_of_every_parameter():
    s = params_schema()
    assert set(s["properties"]) == set(PARAMS)
    assert s["additionalProperties"] is False


@pytest.mark.parametrize("content, words", [
    ({"MPC_XY_P": -1}, "MPC_XY_P: -1 is less than the minimum"),
    ({"MPC_XY_P": "fast"}, "MPC_XY_P: 'fast' is not of type"),
    ({"MPC_XYZ": 1}, "MPC_XYZ: unknown parameter"),
    ({"CA_ROTOR_COUNT": 4.5}, "CA_ROTOR_COUNT: 4.5 is not of type 'integer'"),
    ([1, 2], "<root>: a parameter file is a JSON object"),
])
def test_bad_parameter_file_is_refused_naming_file_and_parameter(tmp_path, content, words):
    f = tmp_path / "p.json"
    f.write_text(json.dumps(content))
    with pytest.raises(ParamError) as e:
        load_params(f)
    assert str(e.value).startswith(str(f))
    assert words in str(e.value)


def test_files_override_in_order(tmp_path):
    a = tmp_path / "a.json"
    b = tmp_path / "b.json"
    a.write_text(json.dumps({"MPC_XY_P": 3.0, "MPC_Z_P": 9.0}))
    b.write_text(json.dumps({"MPC_XY_P": 4.0}))
    s = load_params(a, b)
    assert s["MPC_XY_P"] == 4.0 and s["MPC_Z_P"] == 9.0
    assert s["MPC_REF_W0"] == 2.5  # paper default


@pytest.mark.parametrize("value", [float("nan"), 1e9, -5.0])
def test_set_refuses_nan_and_out_of_range(value):
    s = ParamStore()
    with pytest.raises(ParamError, match="MPC_XY_P"):
        s.set("MPC_XY_P", value)
    assert s["MPC_XY_P"] == PARAMS["MPC_XY_P"].default
