"""gcs_cli.vslam against the in-memory vehicle: VSLAM init and reset to the companion
(component 197) and its status.

GIVEN a scripted autopilot with (or without) a companion sending VS_STATE
WHEN Vslam inits, resets or reads the status
THEN it sends the project's VSLAM command to component 197, waits for VS_STATE to follow,
     and raises VslamError DENIED / TIMEOUT ("is it running?") / INVALID_ARGUMENT.
"""

import math

import pytest

from gcs_cli.connection import MAV_COMP_ID_VIO, M, Result
from gcs_cli.vslam import Vslam, VslamError, VslamReport
from tests.gcs_cli.fake_link import FakeVehicle, connect
from wire.vio import MAV_CMD_VSLAM_INIT, MAV_CMD_VSLAM_RESET, VS_STATE_CODES


def test_init_goes_to_the_companion_and_waits_for_initialising():
    v = FakeVehicle(companion=True)
    conn, link = connect(v)
    rep = Vslam(conn).init(0.4, timeout_s=3.0)
    assert isinstance(rep, VslamReport)
    assert (rep.summary, rep.status.state) == ("VSLAM init accepted; VSLAM initialising",
                                               "initialising")
    (cmd,) = link.sent_of("COMMAND_LONG")
    assert (cmd.target_component, cmd.command, cmd.param1) == (MAV_COMP_ID_VIO,
                                                               MAV_CMD_VSLAM_INIT,
                                                               pytest.approx(0.4))
    Vslam(conn).init(None, timeout_s=3.0)
    assert math.isnan(link.sent_of("COMMAND_LONG")[-1].param1)  # the companion's default


def test_reset_waits_for_not_initialised():
    v = FakeVehicle(companion=True)
    v.vs_state = VS_STATE_CODES["tracking"]
    conn, link = connect(v)
    rep = Vslam(conn).reset(timeout_s=3.0)
    assert rep.status.state == "not_initialised"
    assert [m.command for m in link.sent_of("COMMAND_LONG")] == [MAV_CMD_VSLAM_RESET]


def test_init_denied():
    v = FakeVehicle(companion=True)
    v.answers[MAV_CMD_VSLAM_INIT] = M.MAV_RESULT_DENIED
    conn, _ = connect(v)
    with pytest.raises(VslamError) as err:
        Vslam(conn).init(timeout_s=3.0)
    assert (err.value.result, err.value.message) == (Result.DENIED,
                                                     "VSLAM init refused (DENIED)")


def test_no_companion_times_out_asking_whether_it_runs():
    conn, link = connect(FakeVehicle(companion=False))
    with pytest.raises(VslamError) as err:
        Vslam(conn).reset(timeout_s=1.5)
    assert err.value.result is Result.TIMEOUT
    assert err.value.message == (f"VSLAM reset: no answer from the companion (component "
                                 f"{MAV_COMP_ID_VIO}): is it running?")
    assert len(link.sent_of("COMMAND_LONG")) >= 1
    with pytest.raises(VslamError) as err:
        Vslam(conn).status(timeout_s=0.3)
    assert err.value.result is Result.TIMEOUT


def test_init_rejects_a_bad_climb():
    conn, link = connect(FakeVehicle(companion=True))
    with pytest.raises(VslamError) as err:
        Vslam(conn).init(0.0)
    assert err.value.result is Result.INVALID_ARGUMENT and link.sent == []


def test_status_reads_the_companions_values():
    v = FakeVehicle(companion=True)
    v.vs_state = VS_STATE_CODES["tracking"]
    conn, _ = connect(v)
    st = Vslam(conn).status(timeout_s=1.0)
    assert st.state == "tracking" and math.isnan(st.scale)
