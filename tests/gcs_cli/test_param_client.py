"""gcs_cli.param against the in-memory vehicle: get, set and list with their messages and
typed outcomes (accepted, refused by an echo of the old value, unanswered, bad names).

GIVEN a scripted autopilot with a parameter table behind an in-memory link
WHEN Param reads, sets or lists parameters
THEN it sends PARAM_REQUEST_READ / PARAM_SET / PARAM_REQUEST_LIST, decodes PX4's bytewise
     integers, and raises ParamError DENIED (with the vehicle's warning), TIMEOUT or
     INVALID_ARGUMENT otherwise.
"""

import pytest

from gcs_cli.connection import M, Result
from gcs_cli.param import Param, ParamError, ParamValue
from tests.gcs_cli.fake_link import FakeVehicle, connect


def test_get_reads_one_parameter_by_name():
    conn, link = connect(FakeVehicle())
    v = Param(conn).get("MPC_XY_P", timeout_s=3.0)
    assert v.name == "MPC_XY_P" and v.value == pytest.approx(0.95) and not v.is_int
    (req,) = link.sent_of("PARAM_REQUEST_READ")
    assert (req.target_system, req.target_component, req.param_id, req.param_index) == (
        1, 1, "MPC_XY_P", -1)


def test_set_float_and_bytewise_integer_parameters():
    fv = FakeVehicle()
    fv.params["COM_RC_IN_MODE"] = (1.0, M.MAV_PARAM_TYPE_INT32)
    conn, link = connect(fv)
    got = Param(conn).set("MPC_XY_P", 1.25, timeout_s=3.0)
    assert isinstance(got, ParamValue) and got.value == 1.25
    got = Param(conn).set("COM_RC_IN_MODE", 4, timeout_s=3.0)
    assert (got.value, got.is_int, fv.params["COM_RC_IN_MODE"][0]) == (4.0, True, 4.0)
    assert link.sent_types() == ["PARAM_REQUEST_READ", "PARAM_SET", "PARAM_REQUEST_READ",
                                 "PARAM_SET"]
    with pytest.raises(ParamError) as err:
        Param(conn).set("COM_RC_IN_MODE", 2.5, timeout_s=3.0)
    assert err.value.result is Result.INVALID_ARGUMENT


def test_a_refused_set_is_denied_with_the_old_value_and_the_reason():
    fv = FakeVehicle()
    fv.readonly.add("MPC_XY_P")
    conn, _ = connect(fv)
    with pytest.raises(ParamError) as err:
        Param(conn).set("MPC_XY_P", 50.0, timeout_s=3.0)
    e = err.value
    assert (e.result, e.message, e.reason) == (
        Result.DENIED, "MPC_XY_P = 50 refused, it stays 0.95", "MPC_XY_P: value out of range")


def test_an_unknown_parameter_times_out_after_re_reading():
    conn, link = connect(FakeVehicle())
    with pytest.raises(ParamError) as err:
        Param(conn).get("NO_SUCH", timeout_s=2.2)
    assert (err.value.result, err.value.message) == (Result.TIMEOUT,
                                                     "cannot read parameter NO_SUCH")
    assert len(link.sent_of("PARAM_REQUEST_READ")) >= 2


@pytest.mark.parametrize("name", ["", "A" * 17])
def test_bad_names_are_invalid_arguments_before_sending(name):
    conn, link = connect(FakeVehicle())
    with pytest.raises(ParamError) as err:
        Param(conn).get(name)
    assert err.value.result is Result.INVALID_ARGUMENT and link.sent == []


def test_list_returns_every_parameter_by_index():
    fv = FakeVehicle()
    conn, link = connect(fv)
    vals = Param(conn).list(timeout_s=5.0)
    assert [v.name for v in vals] == list(fv.params)
    assert [v.index for v in vals] == [0, 1, 2] and {v.count for v in vals} == {3}
    assert link.sent_types()[0] == "PARAM_REQUEST_LIST"


def test_list_of_a_silent_vehicle_times_out():
    fv = FakeVehicle()
    fv.silent = True
    conn, _ = connect(fv)
    with pytest.raises(ParamError) as err:
        Param(conn).list(timeout_s=1.2)
    assert err.value.result is Result.TIMEOUT
    assert err.value.message == "parameter list incomplete: 0 of ? after 1.2 s"
