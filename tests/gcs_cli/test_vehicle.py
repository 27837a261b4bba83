"""gcs_cli.vehicle and the gcs command line without a vehicle: URLs, parameter encoding,
mode names, mission item fields, VSLAM status decoding, and user errors (one line, no
traceback, the documented exit status)."""

import json
import math
import os
import socket
import subprocess
import sys
import time

import pytest
from hypothesis import given
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from gcs_cli import plan, vehicle  # noqa: E402
from gcs_cli.cli import EXIT_TIMEOUT, EXIT_USAGE, jsonable, main  # noqa: E402
from wire import vio as protocol  # noqa: E402
from wire.px4_modes import ALIASES, custom_mode_of, mode_name, mode_names  # noqa: E402

M = mavutil.mavlink


@pytest.mark.parametrize("url, expected", [
    ("udpin://0.0.0.0:14550", "udpin:0.0.0.0:14550"),
    ("udp://:14550", "udpin:0.0.0.0:14550"),
    ("udp://127.0.0.1:14551", "udpin:127.0.0.1:14551"),
    ("udpout://10.0.0.2:18570", "udpout:10.0.0.2:18570"),
    ("tcp://127.0.0.1:5760", "tcp:127.0.0.1:5760"),
    ("serial:///dev/ttyACM0:57600", "/dev/ttyACM0,57600"),
    ("udpin:0.0.0.0:14550", "udpin:0.0.0.0:14550"),
])
def test_connection_urls_in_mavsdk_form_become_pymavlink_addresses(url, expected):
    assert vehicle.normalize_url(url) == expected


@pytest.mark.parametrize("url", ["http://x:1", "udpin://host", "udpout://:14550", "14550", ""])
def test_a_bad_connection_url_is_a_value_error(url):
    with pytest.raises(ValueError):
        vehicle.normalize_url(url)


@given(st.integers(-2**31, 2**31 - 1))
def test_int32_parameters_round_trip_bytewise(v):
    wire = vehicle.encode_param(v, 6)
    assert vehicle.decode_param(wire, 6) == v or math.isnan(wire)


@given(st.integers(0, 255), st.sampled_from([1, 2, 3, 4, 5]))
def test_small_integer_parameters_round_trip_bytewise(v, ptype):
    if ptype in (2, 4):
        v -= 128
    assert vehicle.decode_param(vehicle.encode_param(v, ptype), ptype) == v


def test_real_parameters_travel_as_they_are():
    assert vehicle.encode_param(2.5, 9) == 2.5 and vehicle.decode_param(2.5, 9) == 2.5


@pytest.mark.parametrize("name", mode_names())
def test_every_px4_mode_name_maps_to_the_custom_mode_that_decodes_to_it(name):
    main_mode, sub = custom_mode_of(name)
    assert mode_name(main_mode << 16 | sub << 24) == name
    assert custom_mode_of(name.lower()) == (main_mode, sub)


@pytest.mark.parametrize("alias, name", ALIASES.items())
def test_mode_aliases(alias, name):
    assert custom_mode_of(alias) == custom_mode_of(name)


def test_an_unknown_mode_names_the_known_ones():
    with pytest.raises(ValueError, match="unknown PX4 mode 'HOVER'; known: MANUAL, ALTCTL"):
        custom_mode_of("HOVER")


@pytest.mark.parametrize("item", [
    plan.Item(16, plan.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 1.0, 0.2, 0.0, math.nan,
              47.3977421, 8.5455939, 2.0),
    plan.Item(22, plan.MAV_FRAME_GLOBAL, 0.0, 0.0, 0.0, math.nan, -33.8688197, 151.2092955,
              500.0),
    plan.waypoint_ned(12.3456, -7.8912, -1.5, 2.0),
    plan.Item(20, plan.MAV_FRAME_MISSION),
])
def test_mission_items_survive_a_mission_item_int(item):
    x, y, z = vehicle.item_to_int_fields(item)
    msg = M.MAVLink_mission_item_int_message(1, 1, 0, item.frame, item.command, 0,
                                             int(item.autocontinue), item.param1, item.param2,
                                             item.param3, item.param4, x, y, z, 0)
    buf = msg.pack(M.MAVLink(None, srcSystem=1, srcComponent=1))
    back = vehicle.item_of_msg(M.MAVLink(None).decode(bytearray(buf)))
    assert back.command == item.command and back.frame == item.frame
    assert back.x == pytest.approx(item.x, abs=1e-7) and back.y == pytest.approx(item.y,
                                                                               abs=1e-7)
    assert back.z == pytest.approx(item.z) and back.param1 == pytest.approx(item.param1)
    assert math.isnan(back.param4) == math.isnan(item.param4)


def test_vslam_status_decodes_the_companions_named_values():
    nv = vehicle.NamedValue
    st_ = vehicle.VslamStatus.of({
        "VS_STATE": nv(protocol.VS_STATE_CODES["tracking"], 10),
        "VS_QUAL": nv(protocol.VS_QUAL_CODES["poor"], 10), "VS_FEAT": nv(120, 10),
        "EKF_SCALE": nv(1.02, 10), "EKF_CONV": nv(1.0, 10)})
    assert (st_.state, st_.quality, st_.features, st_.scale, st_.converged) == (
        "tracking", "poor", 120, 1.02, True)
    assert math.isnan(st_.keyframes)  # not sent: NaN
    blank = vehicle.VslamStatus.of({"VS_QUAL": nv(-1, 0)})
    assert (blank.state, blank.quality, blank.converged) == ("unknown", "not initialised", None)


def test_json_output_has_no_nan_and_lists_for_tuples():
    out = jsonable({"a": (1.0, math.nan), "b": vehicle.Battery(16.0, math.nan, 90.0)})
    assert json.loads(json.dumps(out, allow_nan=False)) == {
        "a": [1.0, None], "b": {"voltage_v": 16.0, "current_a": None, "remaining_pct": 90.0}}


def free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_gcs(*args, timeout=30):
    return subprocess.run([sys.executable, "-m", "gcs_cli", *args], capture_output=True,
                          text=True, timeout=timeout)


def test_no_vehicle_is_exit_3_with_one_line_and_no_traceback():
    port = free_udp_port()
    t0 = time.monotonic()
    r = run_gcs("--connect", f"udpin://127.0.0.1:{port}", "--timeout", "0.5", "arm")
    assert r.returncode == EXIT_TIMEOUT
    assert r.stderr.strip().splitlines() == [
        f"gcs: arm: no heartbeat from system 1 on udpin://127.0.0.1:{port} within 0.5 s"]
    assert "Traceback" not in r.stderr and time.monotonic() - t0 < 10
    r = run_gcs("status", "--json", "--timeout", "0.3", "--connect",
                f"udpin://127.0.0.1:{port}")  # options after the subcommand work too
    assert r.returncode == EXIT_TIMEOUT
    assert json.loads(r.stdout)["result"] == "no_vehicle"


def test_a_bad_mission_file_is_exit_2_naming_the_file_and_field(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("N,E,D\n1,x,2\n")
    r = run_gcs("--connect", f"udpin://127.0.0.1:{free_udp_port()}", "--timeout", "5",
                "waypoints", "upload", str(bad))
    assert r.returncode == EXIT_USAGE
    assert r.stderr.strip() == f"gcs: waypoints upload: {bad}:2: column E: 'x' is not a number"
    r = run_gcs("waypoints", "upload", str(tmp_path / "missing.plan"))
    assert r.returncode == EXIT_USAGE and "missing.plan: cannot read" in r.stderr
    assert "Traceback" not in r.stderr


def test_bad_urls_busy_ports_and_bad_values_are_usage_errors(capsys):
    assert main(["--connect", "http://x:1", "status"]) == EXIT_USAGE
    assert "unknown scheme 'http'" in capsys.readouterr().err
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        rc = main(["--connect", f"udpin://127.0.0.1:{port}", "status"])
    err = capsys.readouterr().err
    assert rc in (EXIT_USAGE, EXIT_TIMEOUT) and "gcs: status:" in err
    assert main(["--timeout", "0", "status"]) == EXIT_USAGE
    assert main(["record", "x.tlog", "--duration", "-1"]) == EXIT_USAGE
    with pytest.raises(SystemExit) as exc:
        main(["goto", "1", "x", "2"])  # argparse: one line and exit 2
    assert exc.value.code == 2
