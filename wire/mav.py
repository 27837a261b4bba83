"""pymavlink plumbing for the autopilot and the sim: encoder, parser, a struct-speed codec
for the 1 kHz simulator link, and the .tlog recorder."""

from __future__ import annotations

import operator
import os
import struct
from enum import IntEnum
from pathlib import Path
from typing import Any, BinaryIO

os.environ.setdefault("MAVLINK20", "1")

from fastcrc import crc16  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

# CRC_EXTRA of every message id of the dialect, as the byte appended to the CRC'd bytes
_CRC_EXTRA: dict[int, bytes] = {mid: bytes((cls.crc_extra,))
                                for mid, cls in mavlink.mavlink_map.items()}

__all__ = ["mavlink", "Encoder", "FastCodec", "Parser", "TlogWriter", "FAST_IDS", "MavResult",
           "codec_of", "hil_codec",
           "FORCE_DISARM_MAGIC"]


class MavResult(IntEnum):
    """MAVLink MAV_RESULT (a COMMAND_ACK's ``result``), pymavlink's numbers."""

    ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
    TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    DENIED = mavlink.MAV_RESULT_DENIED
    UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
    FAILED = mavlink.MAV_RESULT_FAILED
    IN_PROGRESS = mavlink.MAV_RESULT_IN_PROGRESS
    CANCELLED = 6  # MAV_RESULT_CANCELLED: newer than this pymavlink dialect


#: MAV_CMD_COMPONENT_ARM_DISARM ``param2`` that makes PX4 disarm even in flight.
FORCE_DISARM_MAGIC = 21196

_HEADER_V2 = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


class FastCodec:
    """Struct-level pack and unpack of one message type, byte for byte what pymavlink
    gives (MAVLink 2, unsigned): the 1 kHz simulator link spends most of its per-message
    time in pymavlink's generic code around the ``struct`` call (about 11 us to decode a
    HIL_SENSOR, 3 us here). Messages with char fields are not taken (pymavlink strips
    their NULs)."""

    def __init__(self, cls: type[mavlink.MAVLink_message]) -> None:
        if "c" in cls.unpacker.format or "s" in cls.unpacker.format:
            raise ValueError(f"{cls.msgname}: char fields are not supported")
        self.cls = cls
        self.fieldnames: tuple[str, ...] = tuple(cls.fieldnames)  # declaration order
        self.msgid = int(cls.id)
        self._id3 = bytes((self.msgid & 0xFF, (self.msgid >> 8) & 0xFF, self.msgid >> 16))
        self.crc_extra = bytes((cls.crc_extra,))
        self.struct = struct.Struct(cls.unpacker.format)  # the wire order
        self.size = self.struct.size
        lens = cls.lengths                         # per wire field
        offs = [sum(lens[:w]) for w in range(len(lens))]
        # per declared field (the constructor's order): its slice of the flat wire tuple
        self._slots = [(offs[w], lens[w]) for w in cls.orders]
        self._flat = all(n == 1 for n in lens)
        self._decl_of_wire = [cls.orders.index(w) for w in range(len(lens))]
        # per wire field: (declared index, scalar?), for payload's loop over arrays
        self._wire_plan = [(i, self._slots[i][1] == 1) for i in self._decl_of_wire]
        # per declared field: one itemgetter over the flat wire tuple (flat messages)
        self._decl_getter = operator.itemgetter(*[o for o, _ in self._slots])

    def payload(self, *fields: object) -> bytes:
        """The packed payload (full length) of the fields in declaration order (arrays as
        sequences)."""
        if self._flat:
            return self.struct.pack(*[fields[i] for i in self._decl_of_wire])
        flat: list[object] = []
        for i, scalar in self._wire_plan:
            if scalar:
                flat.append(fields[i])
            else:
                flat.extend(fields[i])  # type: ignore[call-overload]
        return self.struct.pack(*flat)

    def frame(self, seq: int, sysid: int, compid: int, payload: bytes) -> bytes:
        """A MAVLink 2 frame of ``payload`` (trailing zeros cut, as MAVLink 2 does)."""
        body = payload.rstrip(b"\x00") or payload[:1]
        mid = self.msgid
        head = _HEADER_V2.pack(0xFD, len(body), 0, 0, seq, sysid, compid, mid & 0xFFFF,
                               mid >> 16)
        crc = crc16.mcrf4xx(head[1:] + body + self.crc_extra)
        return head + body + _CRC.pack(crc)

    def values(self, frame: bytes) -> list[Any]:
        """The field values of a whole unsigned MAVLink 2 ``frame`` whose CRC has been
        checked, in declaration order (arrays as lists): what :meth:`decode`'s message
        holds, without building it."""
        plen = frame[1]
        body = frame[10:10 + plen]
        if plen < self.size:
            body += bytes(self.size - plen)
        t = self.struct.unpack(body[:self.size])
        if self._flat:
            return list(self._decl_getter(t)) if len(self._slots) > 1 else [t[0]]
        return [t[o] if n == 1 else list(t[o:o + n]) for o, n in self._slots]

    def whole_frame(self, data: bytes) -> int:
        """The length of the unsigned MAVLink 2 frame of this message that ``data`` starts
        with, if all of it is there and its CRC checks; else 0 (anything else: a partial
        frame, another message, a signed frame, a bad CRC)."""
        if len(data) < 12 or data[0] != 0xFD or data[2] != 0:
            return 0
        if data[7:10] != self._id3:
            return 0
        end = 10 + data[1]
        if len(data) < end + 2:
            return 0
        if crc16.mcrf4xx(data[1:end] + self.crc_extra) != data[end] | data[end + 1] << 8:
            return 0
        return end + 2

    def decode(self, frame: bytes) -> mavlink.MAVLink_message:
        """The message of a whole unsigned MAVLink 2 ``frame`` whose CRC has been checked."""
        plen = frame[1]
        m = self.cls(*self.values(frame))
        buf = bytearray(frame)
        m._msgbuf = buf
        m._payload = buf[6:-2]
        m._crc = frame[-2] | frame[-1] << 8
        m._header = mavlink.MAVLink_header(self.msgid, frame[2], frame[3], plen, frame[4],
                                           frame[5], frame[6])
        return m


_CODECS: dict[type, FastCodec | None] = {}


def codec_of(cls: type) -> FastCodec | None:
    """The one (cached) :class:`FastCodec` of a message class, shared by every user in the
    process; None for a class it does not take (char fields) or that is not a dialect
    message class."""
    try:
        return _CODECS[cls]
    except KeyError:
        pass
    codec: FastCodec | None = None
    if mavlink.mavlink_map.get(getattr(cls, "id", None)) is cls:
        try:
            codec = FastCodec(cls)
        except ValueError:
            codec = None
    _CODECS[cls] = codec
    return codec


def hil_codec(cls: type) -> FastCodec:
    """:func:`codec_of` for a message class it must take (the simulator link's pair);
    ValueError naming the class otherwise."""
    codec = codec_of(cls)
    if codec is None:
        raise ValueError(f"{getattr(cls, 'msgname', cls)}: no struct-speed codec for it")
    return codec


#: the simulator link's messages, decoded by :class:`FastCodec` (a 1 kHz pair each way)
FAST_IDS = (mavlink.MAVLINK_MSG_ID_HIL_SENSOR, mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS)
_FAST: dict[int, FastCodec] = {
    mid: c for mid in FAST_IDS if (c := codec_of(mavlink.mavlink_map[mid])) is not None}


class _FastDecoders(dict[int, "FastCodec | None"]):
    """The parser's struct-speed decoder of a message id (None: pymavlink decodes it, a
    message with char fields), made on first use."""

    def __missing__(self, msgid: int) -> FastCodec | None:
        cls = mavlink.mavlink_map.get(msgid)
        codec = codec_of(cls) if cls is not None else None
        self[msgid] = codec
        return codec


_FAST_DECODE = _FastDecoders(_FAST)


class Encoder:
    """Packs messages with a running sequence number; ``pack(msg) -> bytes``."""

    def __init__(self, sysid: int, compid: int) -> None:
        self._out: list[bytes] = []
        self.mav = mavlink.MAVLink(self, srcSystem=sysid, srcComponent=compid)

    def write(self, data: bytes) -> None:  # called by pymavlink's send()
        self._out.append(data)

    def pack(self, msg: mavlink.MAVLink_message) -> bytes:
        """Serialise ``msg`` (advancing the sequence number) and return the bytes: at
        struct speed (:class:`FastCodec`, byte for byte pymavlink's) for a message without
        char fields on an unsigned link, else by pymavlink."""
        mav = self.mav
        codec = codec_of(type(msg))
        if codec is None or mav.signing.sign_outgoing:
            mav.send(msg)
            return self._out.pop()
        out = codec.frame(mav.seq, mav.srcSystem, mav.srcComponent,
                          codec.payload(*[getattr(msg, f) for f in codec.fieldnames]))
        mav.seq = (mav.seq + 1) % 256
        return out

    def pack_fast(self, codec: FastCodec, *fields: object) -> bytes:
        """What ``pack(codec.cls(*fields))`` gives, at struct speed (unsigned links only:
        with signing on, the slow path signs)."""
        mav = self.mav
        if mav.signing.sign_outgoing:
            return self.pack(codec.cls(*fields))
        out = codec.frame(mav.seq, mav.srcSystem, mav.srcComponent, codec.payload(*fields))
        mav.seq = (mav.seq + 1) % 256
        return out


class Parser:
    """Incremental parser for one link; garbage and bad packets are dropped and counted.

    Frames are cut from the stream by their MAVLink 1/2 header and handed to pymavlink's
    ``decode`` (CRC, signature, unpacking). At 1 kHz on the simulator link this costs
    about half of pymavlink's byte-by-byte ``parse_buffer``. A frame that fails to
    decode (bad CRC, unknown id, wrong length) is counted and the parser resynchronises
    one byte further on, so one bad packet never costs the good ones after it.

    A frame with a message id this dialect does not know is dropped and counted in
    ``unknown_ids`` (pymavlink would hand it on as an unchecked ``MAVLink_unknown``: its CRC
    cannot be checked without the id's CRC_EXTRA, so random bytes pass as such frames, and
    on a stream its claimed length would swallow the frames behind it: found by fuzzing
    TCP 4560). Unsigned MAVLink 2 frames of every message without char fields are decoded
    by :class:`FastCodec` (the message pymavlink's decode gives, at struct speed).
    :meth:`feed_datagram` is for links whose datagrams hold whole frames (UDP): a frame cut
    short at the end of a datagram is bad, not the start of the next datagram. The CRC is
    checked (fastcrc) before pymavlink's decode is tried, so garbage costs about a
    microsecond per frame start rather than a failed decode.
    """

    MAX_BUFFER = 1 << 20

    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None)
        self.mav.robust_parsing = True
        self.bad_packets = 0
        self.garbage_bytes = 0
        self.unknown_ids = 0
        self._buf = b""

    @property
    def at_frame_start(self) -> bool:
        """True when no partial frame is buffered (the next byte fed starts a frame)."""
        return not self._buf

    def feed(self, data: bytes) -> list[mavlink.MAVLink_message]:
        """Parse ``data``; returns the complete, valid messages in it."""
        buf = self._buf + data if self._buf else data
        out: list[mavlink.MAVLink_message] = []
        i, n = 0, len(buf)
        in_garbage = False
        decode = self.mav.decode
        extras = _CRC_EXTRA
        crc = crc16.mcrf4xx
        while i < n:
            b = buf[i]
            if b == 0xFD:
                if n - i < 10:
                    break
                total = 12 + buf[i + 1] + (13 if buf[i + 2] & 1 else 0)
                extra = extras.get(buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16)
                end = i + 10 + buf[i + 1]
            elif b == 0xFE:
                if n - i < 6:
                    break
                total = 8 + buf[i + 1]
                extra = extras.get(buf[i + 5])
                end = i + 6 + buf[i + 1]
            else:
                if not in_garbage:
                    self.bad_packets += 1
                    in_garbage = True
                j = buf.find(b"\xfd", i + 1)  # skip to the next frame start at C speed
                k = buf.find(b"\xfe", i + 1, j if j >= 0 else n)
                j = k if k >= 0 else (j if j >= 0 else n)
                self.garbage_bytes += j - i
                i = j
                continue
            if extra is None:
                self.unknown_ids += 1
                if not in_garbage:
                    self.bad_packets += 1
                    in_garbage = True
                i += 1
                continue
            if n - i < total:
                break
            if crc(buf[i + 1:end] + extra) != buf[end] | buf[end + 1] << 8:
                if not in_garbage:
                    self.bad_packets += 1
                    in_garbage = True
                i += 1
                continue
            try:
                fast = _FAST_DECODE[buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16] \
                    if b == 0xFD and not buf[i + 2] & 1 else None
                out.append(fast.decode(buf[i:i + total]) if fast is not None
                           else decode(bytearray(buf[i:i + total])))
                i += total
                in_garbage = False
            except (mavlink.MAVError, struct.error, IndexError, ValueError):
                if not in_garbage:
                    self.bad_packets += 1
                    in_garbage = True
                i += 1
        rest = buf[i:]
        if len(rest) > self.MAX_BUFFER:  # a peer that never completes a frame
            self.bad_packets += 1
            rest = b""
        self._buf = rest
        return out

    def flush_partial(self) -> list[mavlink.MAVLink_message]:
        """No more bytes will complete the buffered partial frame (a stream link gone
        quiet): it is bad (counted); returns the frames found after its start."""
        out: list[mavlink.MAVLink_message] = []
        while self._buf:
            rest, self._buf = self._buf, b""
            self.bad_packets += 1
            out += self.feed(rest[1:])
        return out

    def feed_datagram(self, data: bytes) -> list[mavlink.MAVLink_message]:
        """Parse one whole datagram: what is left of a frame cut short at its end is bad
        (counted) and the frames after its start are still found."""
        out = self.feed(data)
        while self._buf:
            rest, self._buf = self._buf, b""
            self.bad_packets += 1
            self.garbage_bytes += 1
            out += self.feed(rest[1:])
        return out


_TLOG_TIME = struct.Struct(">Q").pack


class TlogWriter:
    """pymavlink's .tlog format: each packet preceded by a big-endian uint64 time [us].

    Times are ``base_usec`` plus sim time, so a log of a run is the same every time
    for a fixed ``base_usec``; tools that show wall-clock dates see the base date.
    """

    FLUSH_BYTES = 1 << 16

    def __init__(self, path: str | Path, base_usec: int) -> None:
        self._f: BinaryIO = open(path, "wb")  # noqa: SIM115 - closed in close()
        self._base = base_usec
        self._buf: list[bytes] = []
        self._n = 0
        self.packets = 0

    def write(self, time_usec: int, packet: bytes) -> None:
        """Record one raw MAVLink packet seen at sim time ``time_usec``."""
        buf = self._buf
        buf.append(_TLOG_TIME(self._base + time_usec))
        buf.append(packet)
        self._n += 8 + len(packet)
        self.packets += 1
        if self._n >= self.FLUSH_BYTES:
            self.flush()

    def flush(self) -> None:
        """Write buffered records to the file."""
        if self._buf:
            self._f.write(b"".join(self._buf))
            self._buf.clear()
            self._n = 0
        self._f.flush()

    def close(self) -> None:
        """Flush and close."""
        self.flush()
        self._f.close()
