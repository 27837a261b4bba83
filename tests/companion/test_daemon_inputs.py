"""The companion daemon's reading of the autopilot's telemetry (no sockets needed)."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.daemon import CompanionDaemon, _Mav, build_parser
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


class _Sink:
    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.frames.append(bytes(data))


def test_the_encoder_gives_pymavlinks_bytes_and_advances_the_sequence():
    """_Mav.pack (struct speed for messages without char fields) is byte for byte what
    pymavlink's ``MAVLink.send`` writes, sequence number included: it counts 0, 1, 2, ...
    and wraps after 255, so a ground station sees no gap (a gap is counted as loss)."""
    ours = _Mav(1)
    sink = _Sink()
    ref = mavlink.MAVLink(sink, srcSystem=1, srcComponent=197)
    msgs = [mavlink.MAVLink_vision_position_estimate_message(
                123_000, 0.1, -0.2, -1.4, 0.01, 0.02, 0.03, [0.5] * 21, 3),
            mavlink.MAVLink_timesync_message(0, 42_000),
            mavlink.MAVLink_statustext_message(6, b"hello", 0, 0),
            mavlink.MAVLink_named_value_float_message(7, b"scale", 1.25)]
    n = 0
    for m in msgs * 70:  # 280 frames: past the wrap at 256
        frame = ours.pack(m)
        ref.send(m)
        assert frame == sink.frames[-1]
        assert frame[4] == n % 256  # MAVLink 2: the sequence byte follows len/flags
        n += 1
    assert ours.mav.seq == ref.seq == 280 % 256
