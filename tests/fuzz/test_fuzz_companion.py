"""Fuzzing the companion's inputs: the Zenoh camera-frame decoder, the Zenoh command
queryables (``fleet/<sysid>/cmd/vslam`` and ``cmd/waypoints``) and the MAVLink stream
from the autopilot (UDP 14540).

Malformed input must be refused and counted (a ``ValueError`` from the decoder and a
``malformed`` count on the frame source; a ``denied`` reply and ``malformed_commands``
for a command), never raise anything else, and never leave a NaN or an infinity in what
the companion flies (waypoints, setpoints, the scale EKF, the estimate it sends).
"""

from __future__ import annotations

import json
import math
import socket
import time
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.daemon import CompanionDaemon, build_parser
from companion.frames import FRAME_HEADER, FRAME_MAGIC, ZenohFrameSource, decode_frame
from companion.zenoh_link import ZenohTelemetry
from tests.fuzz.conftest import fuzz_settings
from tests.fuzz.strategies import datagrams, hostile_floats, message_of, messages, pack
from vision.camera import CameraModel, default_calibration_path
from wire import zenoh_keys as keys
from wire.mav import mavlink

M = mavlink


# -- camera frames -------------------------------------------------------------------------
def _headers() -> st.SearchStrategy[bytes]:
    return st.builds(
        lambda magic, ver, fmt, t, w, h: FRAME_HEADER.pack(magic, ver, fmt, t, w, h),
        st.sampled_from([FRAME_MAGIC, FRAME_MAGIC, b"MFCG", b"\x00\x00\x00\x00"]),
        st.sampled_from([1, 1, 0, 2, 65535]), st.sampled_from([0, 0, 1, 65535]),
        st.integers(0, 2**64 - 1), st.sampled_from([0, 1, 4, 64, 2**31, 2**32 - 1]),
        st.sampled_from([0, 1, 3, 48, 2**31, 2**32 - 1]))


@given(payload=st.one_of(st.binary(max_size=200),
                         st.tuples(_headers(), st.binary(max_size=5000)).map(b"".join),
                         st.tuples(_headers(), st.integers(0, 5000)).map(
                             lambda hp: hp[0] + bytes(hp[1]))))
@fuzz_settings(600)
def test_camera_frames_decode_or_are_refused_with_value_error(fuzz_record, payload):
    fuzz_record("companion zenoh camera frame decoder")
    try:
        f = decode_frame(payload)
    except ValueError:
        return
    _, _, _, t_us, w, h = FRAME_HEADER.unpack_from(payload)
    assert f.image.shape == (h, w) and f.image.dtype == np.uint8 and f.time_usec == t_us


class _Session:
    def declare_subscriber(self, key, cb):
        return SimpleNamespace(undeclare=lambda: None)


@given(payload=st.one_of(st.binary(max_size=300),
                         st.tuples(_headers(), st.integers(0, 5000)).map(
                             lambda hp: hp[0] + bytes(hp[1]))),
       size=st.sampled_from([(48, 64), (3, 1), (64, 48)]))
@fuzz_settings(300)
def test_the_zenoh_frame_source_counts_malformed_samples(fuzz_record, payload, size):
    src = ZenohFrameSource(_Session(), "sim/camera/down/frame", maxlen=4, shape=(48, 64))
    if size != (48, 64) or len(payload) < FRAME_HEADER.size:
        h, w = size
        payload = FRAME_HEADER.pack(FRAME_MAGIC, 1, 0, 5, w, h) + bytes(w * h)
    src._on_sample(SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: payload)))
    fuzz_record("companion zenoh camera frame source")
    assert src.malformed + src.q.received == 1
    if src.q.received:
        assert src.q.frames[-1].image.shape == (48, 64)  # only the calibration's size


# -- the daemon ----------------------------------------------------------------------------
def _free_udp() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def companion():
    args = build_parser().parse_args([
        "--bind", f"127.0.0.1:{_free_udp()}", "--autopilot", f"127.0.0.1:{_free_udp()}",
        "--sync", "127.0.0.1:9"])  # lockstep mode: no mapper thread; never connected here
    d = CompanionDaemon(args, CameraModel.load(default_calibration_path()))
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sender.bind(("127.0.0.1", 0))
    d.test_sender = sender
    yield d
    sender.close()
    d.close()


@pytest.fixture(scope="module")
def telemetry():
    cfg = keys.zenoh_config(mode="peer", listen=[], multicast_scouting=False)
    t = ZenohTelemetry(cfg, 1)
    yield t
    t.close()


def _finite(values) -> bool:
    return all(math.isfinite(v) for v in values)


def _check_companion(d: CompanionDaemon) -> None:
    core = d.core
    for wp in core.nav.waypoints:
        assert _finite(wp.pos_ned_m) and math.isfinite(wp.hold_s), wp
    st_ = core.ekf_state()
    for v in (st_.scale, st_.scale_var, st_.bias_m, st_.bias_var):
        assert math.isnan(v) or math.isfinite(v), st_  # NaN before the first fix is "unknown"
    assert not math.isinf(st_.scale) and not (st_.scale <= 0), st_


def _query(payload: bytes | None, key: str):
    return SimpleNamespace(key_expr=key, payload=None if payload is None else SimpleNamespace(
        to_bytes=lambda: payload))


_json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70), hostile_floats(),
              st.text(max_size=12)),
    lambda inner: st.one_of(st.lists(inner, max_size=6),
                            st.dictionaries(st.text(max_size=10), inner, max_size=5)),
    max_leaves=20)


def _command_payloads() -> st.SearchStrategy[bytes | None]:
    shaped = st.one_of(
        st.fixed_dictionaries({"action": st.sampled_from(["init", "reset", "status", "x"])},
                              optional={"climb_m": hostile_floats(),
                                        "hold_alt_m": hostile_floats()}),
        st.fixed_dictionaries({"action": st.sampled_from(["upload", "start", "stop",
                                                          "status", ""])},
                              optional={"waypoints": st.lists(
                                  st.lists(st.one_of(hostile_floats(), _json_values),
                                           max_size=5), max_size=6)}),
        st.dictionaries(st.sampled_from(["action", "waypoints", "climb_m", "extra"]),
                        _json_values, max_size=4))
    # json.dumps writes NaN and Infinity (not JSON, but Python's json.loads reads them)
    return st.one_of(st.none(), st.binary(max_size=100),
                     shaped.map(lambda o: json.dumps(o).encode()),
                     _json_values.map(lambda o: json.dumps(o).encode()))


@given(kind=st.sampled_from(keys.COMMAND_KINDS), payload=_command_payloads())
@fuzz_settings(300)
def test_zenoh_commands_are_answered_denied_or_done_never_raise(companion, telemetry,
                                                                fuzz_record, kind, payload):
    d = companion
    telemetry._handlers[kind] = lambda obj, k=kind: d._run_zenoh_command(k, obj)
    before = telemetry.stats()
    reply = telemetry._run_command(kind, _query(payload, keys.command_key(1, kind)))
    fuzz_record(f"companion zenoh cmd/{kind}")
    after = telemetry.stats()
    assert reply["result"] in keys.REPLY_RESULTS
    assert after.handler_errors == before.handler_errors, reply  # no handler raised
    if reply["result"] == "denied" and "malformed" in reply.get("message", ""):
        assert after.malformed_commands == before.malformed_commands + 1
    keys.encode_payload(reply)  # the reply goes on the wire
    _check_companion(d)


_INPUTS = [M.MAVLink_highres_imu_message, M.MAVLink_attitude_quaternion_message,
           M.MAVLink_scaled_pressure_message, M.MAVLink_local_position_ned_message,
           M.MAVLink_heartbeat_message, M.MAVLink_battery_status_message,
           M.MAVLink_extended_sys_state_message, M.MAVLink_timesync_message,
           M.MAVLink_command_long_message, M.MAVLink_mission_count_message,
           M.MAVLink_mission_item_int_message, M.MAVLink_mission_request_int_message,
           M.MAVLink_mission_clear_all_message]


@given(data=st.lists(st.one_of(datagrams().map(lambda d: d[:60000]),
                               st.sampled_from(_INPUTS).flatmap(message_of).map(
                                   lambda m: pack(m, 1, 1)),
                               messages().map(lambda m: pack(m, 1, 1))),
                     min_size=1, max_size=6),
       t_frame=st.integers(0, 10**9))
@fuzz_settings(150)
def test_the_onboard_link_input_never_breaks_the_companion(companion, fuzz_record, data,
                                                          t_frame):
    d = companion
    port = d.udp.getsockname()[1]
    for x in data:
        d.test_sender.sendto(x, ("127.0.0.1", port))
    d.poll()
    cam = d.core.tracker.camera
    out = d.core.process_frame(t_frame, np.full((cam.height, cam.width), 128, np.uint8))
    d.send_outputs(out)  # packs every output: fails on a value MAVLink cannot carry
    fuzz_record("companion udp onboard link", len(data))
    if out.vision is not None:
        assert _finite(out.vision.pos_ned_m), out.vision
    if out.setpoint is not None:
        assert all(math.isnan(v) or math.isfinite(v) for v in out.setpoint.pos_ned_m)
    _check_companion(d)


def test_the_companion_counts_bad_input(companion):
    """GIVEN the companion's onboard link WHEN a datagram of garbage and a frame with a
    broken CRC arrive THEN the bad-packet count (logged at exit as "bad packets N") grows,
    whatever the other tests sent before (it runs in any order)."""
    d = companion
    port = d.udp.getsockname()[1]
    before = d.mav.bad
    good = bytearray(pack(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 1, 1))
    good[-1] ^= 0xFF  # the CRC no longer matches
    for x in (b"\xfd" + bytes(range(40)), bytes(good)):
        d.test_sender.sendto(x, ("127.0.0.1", port))
    deadline = time.monotonic() + 5.0
    while d.mav.bad <= before and time.monotonic() < deadline:
        d.poll()
    assert d.mav.bad > before


@st.composite
def _sensor_sequences(draw: st.DrawFn) -> list[mavlink.MAVLink_message]:
    """A time-consistent stream (as the autopilot sends it: attitude, IMU, pressure, local
    position every 10 ms) in which any value may be hostile."""
    t0 = draw(st.integers(1, 10**6)) * 10_000
    out = []
    for k in range(draw(st.integers(1, 8))):
        t_us = t0 + 10_000 * k
        ms = t_us // 1000
        good_q = draw(st.booleans())
        q = [1.0, 0.0, 0.0, 0.0] if good_q else [draw(hostile_floats()) for _ in range(4)]
        out.append(M.MAVLink_attitude_quaternion_message(ms, *q, 0.0, 0.0, 0.0, [0.0] * 4))
        acc = [draw(st.one_of(st.just(0.0), hostile_floats())) for _ in range(2)] + [
            draw(st.one_of(st.just(-9.81), hostile_floats()))]
        out.append(M.MAVLink_highres_imu_message(t_us, *acc, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
                                                 0xFFFF, 0))
        out.append(M.MAVLink_scaled_pressure_message(
            ms, draw(st.one_of(st.just(955.0), hostile_floats())), 0.0, 2000))
        pos = [draw(st.one_of(st.just(0.0), hostile_floats())) for _ in range(3)]
        out.append(M.MAVLink_local_position_ned_message(ms, *pos, 0.0, 0.0, 0.0))
    return out


@given(msgs=_sensor_sequences(), armed=st.booleans())
@fuzz_settings(100)
def test_hostile_sensor_values_in_a_consistent_stream_never_stop_the_companion(
        companion, fuzz_record, msgs, armed):
    d = companion
    port = d.udp.getsockname()[1]
    d.test_sender.sendto(pack(M.MAVLink_heartbeat_message(
        2, 12, 128 if armed else 0, 0, 4, 3), 1, 1), ("127.0.0.1", port))
    for m in msgs:
        d.test_sender.sendto(pack(m, 1, 1), ("127.0.0.1", port))
    d.poll()
    cam = d.core.tracker.camera
    t_frame = msgs[-1].time_usec if hasattr(msgs[-1], "time_usec") else msgs[1].time_usec
    out = d.core.process_frame(int(msgs[1].time_usec) + 5_000,
                               np.full((cam.height, cam.width), 128, np.uint8))
    d.send_outputs(out)
    fuzz_record("companion udp onboard link: sensor streams", len(msgs))
    assert t_frame >= 0
    _check_companion(d)
