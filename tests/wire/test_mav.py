"""The struct-speed codec of the simulator link gives pymavlink's bytes and messages.

Property tests: for any field values, ``Encoder.pack_fast`` is byte for byte
``Encoder.pack`` (MAVLink 2 trailing-zero truncation included, sequence numbers shared),
and the parser's fast decode of a frame equals pymavlink's own decode of it.
"""

import re
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wire.mav import FAST_IDS, Encoder, FastCodec, Parser, codec_of, mavlink

F32 = st.floats(width=32, allow_nan=False)  # NaN != NaN: compared below as bytes instead
U8 = st.integers(0, 255)
U32 = st.integers(0, 2**32 - 1)
U64 = st.integers(0, 2**64 - 1)
ZEROISH = st.one_of(st.just(0.0), F32)  # zeros at the end exercise the truncation

sensor_fields = st.tuples(U64, *[ZEROISH] * 13, U32, U8)
actuator_fields = st.tuples(U64, st.lists(ZEROISH, min_size=16, max_size=16), U8, U64)


def _same_message(a, b):
    assert a.get_type() == b.get_type()
    assert a.to_dict() == b.to_dict()
    assert bytes(a.get_msgbuf()) == bytes(b.get_msgbuf())
    assert vars(a.get_header()) == vars(b.get_header())
    assert a.get_srcSystem() == b.get_srcSystem() and a.get_seq() == b.get_seq()


@settings(max_examples=200, deadline=None)
@given(fields=sensor_fields, seq=U8)
def test_hil_sensor_packs_and_decodes_as_pymavlink_does(fields, seq):
    slow, fast = Encoder(1, 51), Encoder(1, 51)
    slow.mav.seq = fast.mav.seq = seq
    codec = FastCodec(mavlink.MAVLink_hil_sensor_message)
    want = slow.pack(mavlink.MAVLink_hil_sensor_message(*fields))
    got = fast.pack_fast(codec, *fields)
    assert got == want
    assert fast.mav.seq == slow.mav.seq  # the link's sequence goes on from either path
    (m,) = Parser().feed(got)
    _same_message(m, mavlink.MAVLink(None).decode(bytearray(want)))


@settings(max_examples=200, deadline=None)
@given(fields=actuator_fields)
def test_hil_actuator_controls_packs_and_decodes_as_pymavlink_does(fields):
    codec = FastCodec(mavlink.MAVLink_hil_actuator_controls_message)
    want = Encoder(1, 1).pack(mavlink.MAVLink_hil_actuator_controls_message(*fields))
    got = Encoder(1, 1).pack_fast(codec, *fields)
    assert got == want
    (m,) = Parser().feed(got)
    _same_message(m, mavlink.MAVLink(None).decode(bytearray(want)))


def test_the_fast_ids_are_the_hil_pair_and_a_bad_crc_is_still_dropped():
    assert set(FAST_IDS) == {mavlink.MAVLINK_MSG_ID_HIL_SENSOR,
                             mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS}
    codec = FastCodec(mavlink.MAVLink_hil_sensor_message)
    frame = bytearray(Encoder(1, 51).pack_fast(codec, 5, *[1.0] * 13, 0x1FFF, 0))
    frame[-1] ^= 0xFF
    p = Parser()
    assert p.feed(bytes(frame)) == [] and p.bad_packets == 1


def test_signed_links_take_the_signing_path():
    enc = Encoder(1, 1)
    enc.mav.signing.secret_key = bytes(range(32))
    enc.mav.signing.sign_outgoing = True
    codec = FastCodec(mavlink.MAVLink_hil_actuator_controls_message)
    out = enc.pack_fast(codec, 7, [0.5] * 16, 128, 0)
    assert out[2] & mavlink.MAVLINK_IFLAG_SIGNED  # signed by pymavlink, 13 bytes longer


def test_messages_with_char_fields_are_refused():
    with pytest.raises(ValueError, match="STATUSTEXT"):
        FastCodec(mavlink.MAVLink_statustext_message)


@settings(max_examples=100, deadline=None)
@given(fields=sensor_fields, act=actuator_fields)
def test_whole_frame_and_values_give_what_the_parser_decodes(fields, act):
    """The 1 kHz fast path (FastCodec.whole_frame + values) reads a frame's fields as the
    parser's message holds them, and only a whole, valid frame of its own id."""
    for cls, f in ((mavlink.MAVLink_hil_sensor_message, fields),
                   (mavlink.MAVLink_hil_actuator_controls_message, act)):
        codec = FastCodec(cls)
        frame = Encoder(1, 51).pack(cls(*f))
        assert codec.whole_frame(frame + b"\xfd\x01") == len(frame)  # more bytes after it
        (m,) = Parser().feed(frame)
        assert codec.values(frame) == [getattr(m, n) for n in cls.fieldnames]


def test_whole_frame_refuses_partial_foreign_and_corrupt_frames():
    codec = FastCodec(mavlink.MAVLink_hil_sensor_message)
    frame = Encoder(1, 51).pack_fast(codec, 5, *[1.0] * 13, 0x1FFF, 0)
    assert codec.whole_frame(frame) == len(frame)
    assert codec.whole_frame(frame[:-1]) == 0  # cut short
    bad = bytearray(frame)
    bad[12] ^= 0x01
    assert codec.whole_frame(bytes(bad)) == 0  # CRC
    act = FastCodec(mavlink.MAVLink_hil_actuator_controls_message)
    assert act.whole_frame(frame) == 0  # another message id
    hb = Encoder(1, 1).pack(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))
    assert codec.whole_frame(hb) == 0


def _random_fields(cls, rng):
    """Random values for every field of ``cls`` (by its struct codes; some zeros so that
    MAVLink 2's trailing-zero cut is exercised)."""
    codes = {"B": (0, 255), "b": (-128, 127), "H": (0, 2**16 - 1), "h": (-2**15, 2**15 - 1),
             "I": (0, 2**32 - 1), "i": (-2**31, 2**31 - 1), "Q": (0, 2**62), "q": (-2**62, 2**62)}
    fmt = cls.unpacker.format
    fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
    wire = []
    for count, code in re.findall(r"(\d*)([a-zA-Z])", fmt[1:]):
        k = int(count) if count else 1
        vals = []
        for _ in range(k):
            if rng.random() < 0.3:
                vals.append(0.0 if code in "fd" else 0)
            elif code in "fd":
                v = float(rng.normal(0, 100))
                vals.append(struct.unpack("<f", struct.pack("<f", v))[0] if code == "f" else v)
            else:
                lo, hi = codes[code]
                vals.append(int(rng.integers(lo, hi, endpoint=True)))
        wire.append(vals[0] if k == 1 else vals)
    return [wire[w] for w in cls.orders]


def _struct_speed_classes() -> list[type]:
    """Every dialect message class the struct-speed codec takes (``codec_of``: no char
    fields)."""
    return [cls for cls in mavlink.mavlink_map.values() if codec_of(cls) is not None]


def test_pack_of_every_message_without_char_fields_is_pymavlinks_bytes():
    """Encoder.pack's struct-speed path (every message it can take) gives pymavlink's
    frame byte for byte, sequence numbers running on as pymavlink's."""
    rng = np.random.default_rng(17)
    taken = 0
    for cls in _struct_speed_classes():
        taken += 1
        fast = Encoder(3, 7)
        for k in range(5):
            msg = cls(*_random_fields(cls, rng))
            ref = mavlink.MAVLink(None, srcSystem=3, srcComponent=7)
            ref.seq = fast.mav.seq
            want = bytes(msg.pack(ref))
            assert fast.pack(msg) == want, (cls.msgname, k)
            assert fast.mav.seq == (ref.seq + 1) % 256
    assert taken > 100


def test_parser_decodes_every_message_as_pymavlink_does():
    """The parser's struct-speed decode (every message without char fields, unsigned
    MAVLink 2) gives pymavlink's message: fields, header, buffer; char messages and MAVLink
    1 frames still go through pymavlink."""
    rng = np.random.default_rng(23)
    fast = 0
    for cls in _struct_speed_classes():
        fast += 1
        for _ in range(3):
            frame = Encoder(3, 7).pack(cls(*_random_fields(cls, rng)))
            (m,) = Parser().feed(frame)
            want = mavlink.MAVLink(None).decode(bytearray(frame))
            _same_message(m, want)
            assert m._signed is False and m.get_payload() == want.get_payload(), cls.msgname
    assert fast > 100
    text = Encoder(1, 1).pack(mavlink.MAVLink_statustext_message(6, b"hello", 0, 0))
    (m,) = Parser().feed(text)
    assert m.text == "hello"
