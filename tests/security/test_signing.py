"""MAVLink 2 signing: the pure Signer/Verifier, key loading, and the GCS link of the daemon.

The daemon tests drive the real ShimDaemon with the FakeSim rig: signed commands work,
unsigned and wrongly signed ones are refused and counted (no answer, no effect), a
replayed signed packet is refused, the autopilot signs what it sends on the GCS link and
the onboard link stays unsigned.
"""

import base64
import math
import threading
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot_shim import daemon as shim_daemon
from tests.security.rig import Rig
from wire.mav import Encoder, mavlink
from wire.signing import (
    KEY_ENV,
    NEW_STREAM_WINDOW,
    Auth,
    Signer,
    SigningKeyError,
    Verifier,
    load_key,
    parse_key,
    timestamp_of,
)

M = mavlink
KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))
T0 = 1.8e9  # a fixed Unix time [s] for the pure tests


def clock_at(t: float):
    box = [t]
    return box, (lambda: box[0])


def gcs_packet(key: bytes | None, msg, ts: int | None = None, link_id: int = 0,
               sysid: int = 255, compid: int = 190) -> bytes:
    """``msg`` packed by a ground station, signed with ``key`` (pymavlink's own signing,
    so the daemon is checked against an independent implementation)."""
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = timestamp_of(time.time()) if ts is None else ts
    return bytes(msg.pack(mav))


def heartbeat(sysid: int = 255):
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)


# -- pure ---------------------------------------------------------------------------------
def test_signer_output_is_accepted_by_pymavlink_and_by_the_verifier():
    _, clock = clock_at(T0)
    pkt = Encoder(1, 1).pack(M.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3))
    signed = Signer(KEY, link_id=7, clock=clock).sign(pkt)
    assert len(signed) == len(pkt) + 13 and signed[2] & 1
    mav = M.MAVLink(None)
    mav.signing.secret_key = KEY
    mav.signing.timestamp = timestamp_of(T0)
    m = mav.decode(bytearray(signed))
    assert m.get_type() == "HEARTBEAT" and mav.signing.goodsig_count == 1
    assert Verifier(KEY, clock=clock).check(signed) is Auth.OK
    assert Verifier(OTHER_KEY, clock=clock).check(signed) is Auth.BAD_SIGNATURE


def test_signer_timestamps_increase_strictly_even_with_a_stopped_clock():
    _, clock = clock_at(T0)
    s = Signer(KEY, clock=clock)
    stamps = [s.next_timestamp() for _ in range(5)]
    assert stamps == list(range(timestamp_of(T0), timestamp_of(T0) + 5))


@pytest.mark.parametrize("case, expected", [
    ("unsigned", Auth.UNSIGNED),
    ("mavlink1", Auth.UNSIGNED),
    ("wrong key", Auth.BAD_SIGNATURE),
    ("payload altered", Auth.BAD_SIGNATURE),
    ("signature cut", Auth.MALFORMED),
    ("replayed", Auth.REPLAY),
    ("older on its stream", Auth.REPLAY),
    ("new stream 2 min old", Auth.STALE),
    ("new stream 30 s old", Auth.OK),
])
def test_verifier_refuses_what_is_not_authentic(case, expected):
    _, clock = clock_at(T0)
    v = Verifier(KEY, clock=clock)
    ts = timestamp_of(T0)
    cmd = M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    good = gcs_packet(KEY, cmd, ts)
    if case == "unsigned":
        frame = gcs_packet(None, cmd)
    elif case == "mavlink1":
        mav = M.MAVLink(None, 255, 190)
        frame = bytes(cmd.pack(mav, force_mavlink1=True))
    elif case == "wrong key":
        frame = gcs_packet(OTHER_KEY, cmd, ts)
    elif case == "payload altered":
        b = bytearray(good)
        b[12] ^= 0x01  # the signature covers the payload (the CRC is not re-checked here)
        frame = bytes(b)
    elif case == "signature cut":
        frame = good[:-3]
    elif case == "replayed":
        assert v.check(good) is Auth.OK
        frame = good
    elif case == "older on its stream":
        assert v.check(gcs_packet(KEY, cmd, ts + 100)) is Auth.OK
        frame = good
    elif case == "new stream 2 min old":
        frame = gcs_packet(KEY, cmd, ts - 2 * NEW_STREAM_WINDOW)
    else:
        frame = gcs_packet(KEY, cmd, ts - NEW_STREAM_WINDOW // 2)
    assert v.check(frame) is expected
    assert v.counts[expected] >= 1


def test_a_forged_future_timestamp_does_not_lock_the_real_ground_station_out():
    """pymavlink updates a stream's timestamp before it checks the signature; here a forged
    frame with the ground station's stream id and a far-future timestamp changes nothing."""
    _, clock = clock_at(T0)
    v = Verifier(KEY, clock=clock)
    cmd = M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    ts = timestamp_of(T0)
    assert v.check(gcs_packet(OTHER_KEY, cmd, ts + 10**12)) is Auth.BAD_SIGNATURE
    assert v.check(gcs_packet(KEY, cmd, ts)) is Auth.OK
    assert v.newest == ts


def test_the_stream_table_holds_only_authentic_streams_and_is_bounded():
    _, clock = clock_at(T0)
    v = Verifier(KEY, clock=clock, max_streams=4)
    ts = timestamp_of(T0)
    for comp in range(1, 200):  # forged streams: none is remembered
        v.check(gcs_packet(OTHER_KEY, heartbeat(), ts, compid=comp))
    assert not v.streams
    for comp in range(1, 10):
        assert v.check(gcs_packet(KEY, heartbeat(), ts + comp, compid=comp)) is Auth.OK
    assert len(v.streams) == 4


@given(key=st.binary(min_size=32, max_size=32), form=st.sampled_from(["hex", "HEX", "b64"]),
       pad=st.sampled_from(["", "\n", "  \n"]))
@settings(max_examples=100, deadline=None)
def test_keys_parse_from_hex_or_base64(key, form, pad):
    text = {"hex": key.hex(), "HEX": key.hex().upper(),
            "b64": base64.b64encode(key).decode()}[form]
    assert parse_key(text + pad, "k") == key


@pytest.mark.parametrize("text", ["", "00" * 31, "00" * 33, "zz" * 32,
                                  base64.b64encode(b"x" * 31).decode(), "not a key at all"])
def test_bad_keys_are_refused_naming_the_source(text):
    with pytest.raises(SigningKeyError, match="^mykey.txt: "):
        parse_key(text, "mykey.txt")


@pytest.mark.parametrize("text, what", [
    ("", "empty"),
    (" \n\t", "empty"),
    ("00" * 31, "62 hex digits"),
    ("00" * 33, "66 hex digits"),
    ("0" * 63, "63 hex digits"),
    (base64.b64encode(b"x" * 31).decode(), "decode to 31 bytes"),
    (base64.b64encode(b"x" * 33).decode(), "decode to 33 bytes"),
    ("zz" * 32, "decode to 48 bytes"),
    ("not-a-key!", "neither hex digits nor base64"),
    (base64.b64encode(b"x" * 32).decode().rstrip("="), "neither hex digits nor base64"),
])
def test_a_bad_key_is_refused_saying_what_is_wrong(text, what):
    with pytest.raises(SigningKeyError) as err:
        parse_key(text, "mykey.txt")
    msg = str(err.value)
    assert msg.startswith("mykey.txt: ") and what in msg
    assert "expected a 32-byte key: 64 hex digits or base64" in msg


def test_the_ground_station_reads_keys_with_the_same_parser(tmp_path, monkeypatch):
    """One parser: the gcs command line loads its key through wire.signing (the stricter
    rules, the same messages), never a copy of its own."""
    from gcs_cli import cli

    assert cli.load_key is load_key and cli.KEY_ENV == KEY_ENV
    bad = tmp_path / "gcs.key"
    bad.write_text("00" * 31)
    monkeypatch.delenv(KEY_ENV, raising=False)
    with pytest.raises(SigningKeyError, match=r"gcs.key: 62 hex digits"):
        cli.load_key(str(bad))


def test_load_key_reads_the_file_first_then_the_environment(tmp_path):
    f = tmp_path / "key.hex"
    f.write_text(KEY.hex() + "\n")
    assert load_key(f, {KEY_ENV: OTHER_KEY.hex()}) == KEY
    assert load_key(None, {KEY_ENV: base64.b64encode(OTHER_KEY).decode()}) == OTHER_KEY
    assert load_key(None, {}) is None
    with pytest.raises(SigningKeyError, match="missing.hex: cannot read"):
        load_key(tmp_path / "missing.hex", {})
    with pytest.raises(SigningKeyError, match=f"environment variable {KEY_ENV}"):
        load_key(None, {KEY_ENV: "abc"})


def test_the_autopilot_takes_no_key_on_its_command_line():
    opts = {o for a in shim_daemon.build_parser()._actions for o in a.option_strings}
    assert "--signing-key-file" in opts
    assert not any(o in opts for o in ("--signing-key", "--key", "--secret"))


# -- the daemon's GCS link -----------------------------------------------------------------
@pytest.fixture
def signed_rig():
    r = Rig(signing_key=KEY)
    yield r
    r.close()


def _param_set(name: bytes, value: float):
    return M.MAVLink_param_set_message(1, 1, name, value, M.MAV_PARAM_TYPE_REAL32)


def test_signed_commands_work_and_unsigned_or_wrong_key_are_refused_and_counted(signed_rig):
    r = signed_rig
    gcs = r.gcs
    ver = r.d.links[1].verifier
    # unsigned and wrongly signed: no effect, no answer (an attacker learns nothing)
    gcs.send_raw(gcs_packet(None, _param_set(b"MPC_XY_P", 7.0)))
    gcs.send_raw(gcs_packet(OTHER_KEY, _param_set(b"MPC_XY_P", 8.0)))
    gcs.send_raw(gcs_packet(None, M.MAVLink_command_long_message(
        1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0,
        0)))
    r.step(20)
    assert r.d.core.params["MPC_XY_P"] == pytest.approx(6.0)
    assert ver.counts[Auth.UNSIGNED] == 2 and ver.counts[Auth.BAD_SIGNATURE] == 1
    assert gcs.raw == []  # the autopilot did not learn this address from refused frames
    # signed: works, and every answer is signed with the key
    gcs.send_raw(gcs_packet(KEY, _param_set(b"MPC_XY_P", 7.5)))
    v = r.wait_for(gcs, "PARAM_VALUE", lambda m: m.param_id == "MPC_XY_P")
    assert v is not None and v.param_value == pytest.approx(7.5)
    assert r.d.core.params["MPC_XY_P"] == pytest.approx(7.5)
    gcs.send_raw(gcs_packet(KEY, M.MAVLink_command_long_message(
        1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0,
        0)))
    ack = r.wait_for(gcs, "COMMAND_ACK")
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    frames = [m.get_msgbuf() for m in gcs.got] + [v.get_msgbuf(), ack.get_msgbuf()]
    assert len(frames) > 2 and all(Verifier(KEY).check(f) is Auth.OK for f in frames)
    # the count is reported to the (authentic) ground station, rate-limited
    text = r.wait_for(gcs, "STATUSTEXT", lambda m: "Signing" in m.text, steps=400)
    assert text is not None and "3 unsigned/bad msgs refused" in text.text
    assert r.d.links[1].refused == 3


def test_a_replayed_signed_packet_is_refused(signed_rig):
    r = signed_rig
    first = gcs_packet(KEY, _param_set(b"MPC_XY_P", 7.0))
    r.gcs.send_raw(first)
    assert r.wait_for(r.gcs, "PARAM_VALUE", lambda m: m.param_id == "MPC_XY_P") is not None
    r.gcs.send_raw(gcs_packet(KEY, _param_set(b"MPC_XY_P", 8.0)))
    assert r.wait_for(r.gcs, "PARAM_VALUE", lambda m: m.param_id == "MPC_XY_P") is not None
    r.gcs.send_raw(first)  # captured and sent again: refused, the value stays
    r.step(20)
    assert r.d.core.params["MPC_XY_P"] == pytest.approx(8.0)
    assert r.d.links[1].verifier.counts[Auth.REPLAY] == 1
    assert r.gcs.take("PARAM_VALUE") == []


def test_the_onboard_link_stays_unsigned(signed_rig):
    r = signed_rig
    r.vision()  # unsigned, from the companion: accepted
    r.step(5)
    assert r.d.vision_accepted == 1
    hb = r.wait_for(r.companion, "HEARTBEAT", lambda m: m.get_srcComponent() == 1, steps=1500)
    assert hb is not None and not (hb.get_msgbuf()[2] & 1)


def test_gcs_library_and_cli_sign_with_the_key_file(signed_rig, tmp_path, capsys, monkeypatch):
    from gcs_cli import cli
    from gcs_cli.vehicle import Connection, Param, Result, VehicleError

    r = signed_rig
    stop = threading.Event()

    def pump():
        while not stop.is_set():
            r.step()
            time.sleep(0.0005)

    th = threading.Thread(target=pump, daemon=True)
    th.start()
    try:
        url = f"udpout://127.0.0.1:{r.gcs_port}"
        with Connection(url, signing_key=KEY) as conn:
            assert Param(conn).set("MPC_XY_P", 7.25, 5.0).value == pytest.approx(7.25)
        with Connection(url) as conn, pytest.raises(VehicleError) as err:
            Param(conn).set("MPC_XY_P", 9.0, 1.5)  # unsigned: the vehicle never answers
        assert err.value.result is Result.NO_VEHICLE
        assert r.d.core.params["MPC_XY_P"] == pytest.approx(7.25)
        key_file = tmp_path / "gcs.key"
        key_file.write_text(KEY.hex())
        monkeypatch.delenv(KEY_ENV, raising=False)
        code = cli.main(["param", "set", "MPC_XY_P", "6.5", "--connect", url,
                         "--signing-key-file", str(key_file), "--timeout", "5"])
        assert code == 0, capsys.readouterr()
        assert r.d.core.params["MPC_XY_P"] == pytest.approx(6.5)
        monkeypatch.setenv(KEY_ENV, base64.b64encode(KEY).decode())
        code = cli.main(["param", "set", "MPC_XY_P", "6.0", "--connect", url, "--timeout", "5"])
        assert code == 0, capsys.readouterr()
        assert r.d.core.params["MPC_XY_P"] == pytest.approx(6.0)
        monkeypatch.setenv(KEY_ENV, "not-a-key")
        code = cli.main(["param", "get", "MPC_XY_P", "--connect", url])
        err = capsys.readouterr().err
        assert code == 2 and KEY_ENV in err and "Traceback" not in err
    finally:
        stop.set()
        th.join(5)
    assert not math.isnan(r.d.core.params["MPC_XY_P"])
    assert r.alive()
