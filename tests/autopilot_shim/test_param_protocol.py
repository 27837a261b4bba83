"""Parameter protocol: bytewise integers, list/read/set, refusals echo the old value."""

import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from autopilot_shim.param_protocol import (
    MAV_PARAM_TYPE_INT32,
    MAV_PARAM_TYPE_REAL32,
    NAMES,
    ParamServer,
    decode,
    encode,
)
from autopilot_shim.params import PARAMS, ParamStore


# Integers whose bytes read as a float NaN cannot cross a Python float losslessly
# (pymavlink packs param_value from one); parameter integers are small and positive.
@given(st.integers(min_value=0, max_value=2**23))
def test_int32_bytewise_encoding_round_trips(v):
    wire = struct.unpack("<f", struct.pack("<i", v))[0]
    assert decode(wire, MAV_PARAM_TYPE_INT32) == v


def test_integer_parameters_go_bytewise_and_reals_as_floats():
    wire, ptype = encode("CA_ROTOR_COUNT", 4)
    assert ptype == MAV_PARAM_TYPE_INT32
    assert decode(wire, ptype) == 4.0
    assert not math.isclose(wire, 4.0)  # the bytes of int 4, not the float 4.0
    wire, ptype = encode("MPC_XY_P", 6.5)
    assert (wire, ptype) == (6.5, MAV_PARAM_TYPE_REAL32)


def test_list_gives_every_parameter_once_with_index_and_count():
    vals = ParamServer(ParamStore()).request_list()
    assert [v.param_id for v in vals] == list(NAMES)
    assert {v.count for v in vals} == {len(PARAMS)}
    assert [v.index for v in vals] == list(range(len(PARAMS)))
    assert all(len(v.param_id) <= 16 for v in vals)


def test_read_by_id_and_by_index():
    srv = ParamServer(ParamStore())
    by_id = srv.request_read("MPC_REF_W0\x00\x00", -1)
    assert by_id is not None and by_id.value == pytest.approx(2.5)
    assert srv.request_read("", by_id.index) == by_id
    assert srv.request_read("NOPE", -1) is None
    assert srv.request_read("", 10_000) is None


@pytest.mark.parametrize("name, value, accepted", [
    ("MPC_XY_P", 7.5, True),
    ("MPC_XY_P", -1.0, False),
    ("MPC_XY_P", float("nan"), False),
    ("MPC_REF_ZETA", 0.7, False),  # below 1: the reference model would overshoot
    ("OBS_XY_P1", 2.0, False),  # an unstable pole
])
def test_set_applies_or_refuses_echoing_the_old_value(name, value, accepted):
    store = ParamStore()
    old = store[name]
    srv = ParamServer(store)
    echo, why = srv.set(name, value, MAV_PARAM_TYPE_REAL32)
    assert echo is not None and echo.param_id == name
    if accepted:
        assert why == "" and store[name] == value and echo.value == value
    else:
        assert name in why and store[name] == old and echo.value == old
        assert srv.refused == 1


def test_unknown_parameter_is_refused_without_an_echo():
    srv = ParamServer(ParamStore())
    echo, why = srv.set("FOO_BAR", 1.0, MAV_PARAM_TYPE_REAL32)
    assert echo is None and "unknown" in why
