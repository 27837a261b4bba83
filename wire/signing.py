"""MAVLink 2 message signing for the GCS link (pure: no sockets, the clock is injected).

The MAVLink 2 signing protocol (https://mavlink.io/en/guide/message_signing.html): a signed
frame has bit 0 of ``incompat_flags`` set and 13 bytes after its CRC: ``link_id`` (1 byte),
a 48-bit ``timestamp`` (little endian, 10 us units since 2015-01-01 00:00 UTC) and the
first 6 bytes of ``SHA-256(secret_key + frame up to and including the timestamp)``.

:class:`Signer` signs what the autopilot sends on a link (re-signing packed frames, so one
packed message can go unsigned to one link and signed to another). :class:`Verifier`
decides whether a received frame is authentic, as the specification says:

- the signature must match (the CRC has already been checked by the parser);
- per stream ``(link_id, system id, component id)`` the timestamp must increase strictly:
  a replayed frame, or a frame older than the newest one accepted on its stream, is
  refused;
- a frame opening a new stream is refused if its timestamp is more than one minute behind
  the verifier's own timestamp (the wall clock, or the newest timestamp accepted if that is
  later).

Unlike pymavlink's own check, the stream's timestamp is updated only *after* the
signature has matched: a forged frame with a far-future timestamp must not lock the real
ground station out, and forged frames must not grow the stream table (it holds only
streams that have sent an authentic frame, and at most ``max_streams`` of them).

Keys are 32 bytes, given as 64 hex digits or as base64, in a file or in the environment
variable :data:`KEY_ENV`, never on a command line (:func:`load_key`).
"""

from __future__ import annotations

import base64
import binascii
import enum
import hashlib
import os
import struct
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping
from pathlib import Path

from fastcrc import crc16

from wire.config import read_text
from wire.mav import mavlink

KEY_ENV = "MONOFLIGHT_SIGNING_KEY"
KEY_LEN = 32
SIGNATURE_LEN = 13  # link id, 6-byte timestamp, 6-byte signature
EPOCH_2015_UNIX_S = 1_420_070_400
NEW_STREAM_WINDOW = 60 * 100_000  # a new stream may be this far behind us [10 us] (1 min)
IFLAG_SIGNED = 0x01
MAX_TIMESTAMP = (1 << 48) - 1


class SigningKeyError(ValueError):
    """A signing key that cannot be used; the message names the file or variable."""


_HEX_DIGITS = frozenset("0123456789abcdefABCDEF")


def parse_key(text: str, source: str) -> bytes:
    """A 32-byte key from ``text``: 64 hex digits, or base64 of 32 bytes (whitespace is
    ignored). ``source`` names where it came from.

    The one parser of signing keys in the project. Raises :class:`SigningKeyError`, whose
    message starts with ``source`` and says what is wrong: empty, the wrong number of hex
    digits, base64 of the wrong number of bytes, or neither hex nor base64."""
    s = "".join(text.split())
    expected = f"expected a {KEY_LEN}-byte key: {2 * KEY_LEN} hex digits or base64"
    if not s:
        raise SigningKeyError(f"{source}: empty ({expected})")
    if all(c in _HEX_DIGITS for c in s):
        # base64 of 32 bytes ends in "=", so hex digits alone can only be a hex key
        if len(s) != 2 * KEY_LEN:
            raise SigningKeyError(f"{source}: {len(s)} hex digits ({expected})")
        return bytes.fromhex(s)
    try:
        raw = base64.b64decode(s, validate=True)
    except (binascii.Error, ValueError):
        raise SigningKeyError(f"{source}: neither hex digits nor base64 ({expected})") from None
    if len(raw) != KEY_LEN:
        raise SigningKeyError(f"{source}: {len(s)} characters of base64 decode to "
                              f"{len(raw)} bytes ({expected})")
    return raw


def load_key(path: str | Path | None, env: Mapping[str, str] | None = None) -> bytes | None:
    """The signing key: from the file ``path`` if given, else from the environment variable
    :data:`KEY_ENV` (``env`` defaults to ``os.environ``); None when neither is set.
    Raises :class:`SigningKeyError` naming the file or variable when it is unusable."""
    if path is not None:
        p = Path(path)
        text = read_text(p, SigningKeyError, "ascii",
                         "not a text file (expected 64 hex digits or base64)")
        return parse_key(text, str(p))
    environ = os.environ if env is None else env
    value = environ.get(KEY_ENV)
    if value is None:
        return None
    return parse_key(value, f"environment variable {KEY_ENV}")


def timestamp_of(unix_s: float) -> int:
    """The MAVLink signing timestamp [10 us since 2015-01-01 UTC] of a Unix time [s]."""
    return max(0, int((unix_s - EPOCH_2015_UNIX_S) * 100_000))


def _crc(frame_wo_crc: bytes | bytearray, crc_extra: int) -> int:
    """X.25 (CRC-16/MCRF4XX) over the frame after the magic byte, plus CRC_EXTRA."""
    return int(crc16.mcrf4xx(bytes(frame_wo_crc[1:]) + bytes((crc_extra,))))


def _digest(key: bytes, signed_part: bytes | bytearray) -> bytes:
    return hashlib.sha256(key + bytes(signed_part)).digest()[:6]


class Signer:
    """Signs MAVLink 2 frames with one key; ``link_id`` identifies this link.

    ``clock`` gives the Unix time [s]; the timestamp is the clock's, or one more than the
    last one sent if that is later (strictly increasing, as the specification requires).
    """

    def __init__(self, key: bytes, link_id: int = 0,
                 clock: Callable[[], float] = time.time) -> None:
        if len(key) != KEY_LEN:
            raise SigningKeyError(f"signing key: {len(key)} bytes, expected {KEY_LEN}")
        if not 0 <= link_id <= 255:
            raise ValueError(f"link_id {link_id}: must be 0..255")
        self.key = bytes(key)
        self.link_id = link_id
        self.clock = clock
        self.timestamp = 0  # the last timestamp used [10 us]
        self.signed = 0

    def next_timestamp(self) -> int:
        """The timestamp for the next frame (and remember it)."""
        self.timestamp = min(MAX_TIMESTAMP, max(self.timestamp + 1, timestamp_of(self.clock())))
        return self.timestamp

    def sign(self, frame: bytes | bytearray) -> bytes:
        """``frame`` (one whole MAVLink 2 frame, signed or not) signed with this key.

        The signed flag is set, the CRC recomputed (it covers the flags) and the signature
        block appended. ``ValueError`` for MAVLink 1 frames (they cannot be signed) and for
        message ids this dialect does not know (their CRC_EXTRA is unknown)."""
        if len(frame) < 12 or frame[0] != mavlink.PROTOCOL_MARKER_V2:
            raise ValueError("only MAVLink 2 frames can be signed")
        plen = frame[1]
        body = bytearray(frame[:10 + plen])  # header and payload
        if len(body) != 10 + plen:
            raise ValueError("truncated MAVLink 2 frame")
        msgid = body[7] | (body[8] << 8) | (body[9] << 16)
        entry = mavlink.mavlink_map.get(msgid)
        if entry is None:
            raise ValueError(f"message id {msgid} unknown: cannot sign")
        body[2] |= IFLAG_SIGNED
        body += struct.pack("<H", _crc(body, entry.crc_extra))
        ts = self.next_timestamp()
        body += struct.pack("<B", self.link_id) + struct.pack("<Q", ts)[:6]
        body += _digest(self.key, body)
        self.signed += 1
        return bytes(body)


class Auth(enum.Enum):
    """What :meth:`Verifier.check` decided about one frame."""

    OK = "ok"
    UNSIGNED = "unsigned"  # no signature (or a MAVLink 1 frame)
    BAD_SIGNATURE = "bad_signature"  # signed with another key, or altered
    REPLAY = "replay"  # timestamp not newer than the stream's last accepted one
    STALE = "stale"  # a new stream more than a minute behind our clock
    MALFORMED = "malformed"  # too short to hold its signature


class Verifier:
    """Checks signed frames against one key (see the module docstring); counts by
    :class:`Auth` outcome in ``counts``. ``clock`` gives the Unix time [s]."""

    def __init__(self, key: bytes, clock: Callable[[], float] = time.time,
                 max_streams: int = 64) -> None:
        if len(key) != KEY_LEN:
            raise SigningKeyError(f"signing key: {len(key)} bytes, expected {KEY_LEN}")
        self.key = bytes(key)
        self.clock = clock
        self.max_streams = max_streams
        self.newest = 0  # the newest timestamp accepted on any stream [10 us]
        self.streams: OrderedDict[tuple[int, int, int], int] = OrderedDict()
        self.counts: dict[Auth, int] = {a: 0 for a in Auth}

    @property
    def refused(self) -> int:
        """Frames refused so far, for any reason."""
        return sum(n for a, n in self.counts.items() if a is not Auth.OK)

    def local_timestamp(self) -> int:
        """Our timestamp: the clock's, or the newest accepted if that is later [10 us]."""
        return max(timestamp_of(self.clock()), self.newest)

    def check(self, frame: bytes | bytearray) -> Auth:
        """Is ``frame`` (one whole frame whose CRC is good) authentic? Counts the outcome."""
        result = self._check(frame)
        self.counts[result] += 1
        return result

    def _check(self, frame: bytes | bytearray) -> Auth:
        if len(frame) < 3 or frame[0] != mavlink.PROTOCOL_MARKER_V2 or not (
                frame[2] & IFLAG_SIGNED):
            return Auth.UNSIGNED
        if len(frame) != 12 + frame[1] + SIGNATURE_LEN:
            return Auth.MALFORMED
        sig_block = frame[-SIGNATURE_LEN:]
        link_id = sig_block[0]
        ts = int.from_bytes(bytes(sig_block[1:7]), "little")
        if _digest(self.key, frame[:-6]) != bytes(sig_block[7:]):
            return Auth.BAD_SIGNATURE
        stream = (link_id, frame[5], frame[6])
        last = self.streams.get(stream)
        if last is not None:
            if ts <= last:
                return Auth.REPLAY
        elif ts + NEW_STREAM_WINDOW < self.local_timestamp():
            return Auth.STALE
        self.streams[stream] = ts
        self.streams.move_to_end(stream)
        while len(self.streams) > self.max_streams:
            self.streams.popitem(last=False)
        self.newest = max(self.newest, ts)
        return Auth.OK
