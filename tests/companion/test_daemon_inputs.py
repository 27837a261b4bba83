"""The companion daemon's reading of the autopilot's telemetry (no sockets needed)."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.daemon import CompanionDaemon, build_parser
from vision.camera import CameraModel, default_calibration_path

M = mavlink
NONE = 0xFFFF


@pytest.fixture
def daemon():
    args = build_parser().parse_args(["--bind", "127.0.0.1:0", "--autopilot", "127.0.0.1:9"])
    d = CompanionDaemon(args, CameraModel.load(default_calibration_path()))
    yield d
    d.close()


@pytest.mark.parametrize(("cells_mv", "pack_v"), [
    ([4050] * 4, 16.2),  # four cells reported: the pack is their sum
    ([12600], 12.6),  # cell voltages unknown: cell 0 holds the pack, as MAVLink says
    ([3700] * 6, 22.2),
])
def test_battery_status_gives_the_pack_voltage(daemon, cells_mv, pack_v):
    volts = cells_mv + [NONE] * (10 - len(cells_mv))
    daemon.handle(M.MAVLink_battery_status_message(
        0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 2500, volts, 1000, 100, -1, 87))
    assert daemon._state_cache["battery"] == (pytest.approx(pack_v), 87)
