"""pymavlink plumbing for the sim: one encoder and one parser per link, MAVLink 2."""

from __future__ import annotations

import os
import struct

os.environ.setdefault("MAVLINK20", "1")

from fastcrc import crc16  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

# CRC_EXTRA of every message id of the dialect, as the byte appended to the CRC'd bytes
_CRC_EXTRA: dict[int, bytes] = {mid: bytes((cls.crc_extra,))
                                for mid, cls in mavlink.mavlink_map.items()}

__all__ = ["mavlink", "Encoder", "Parser"]


class Encoder:
    """Packs messages with a running sequence number; ``pack(msg) -> bytes``."""

    def __init__(self, sysid: int, compid: int) -> None:
        self._out: list[bytes] = []
        self.mav = mavlink.MAVLink(self, srcSystem=sysid, srcComponent=compid)

    def write(self, data: bytes) -> None:  # called by pymavlink's send()
        self._out.append(data)

    def pack(self, msg: mavlink.MAVLink_message) -> bytes:
        """Serialise ``msg`` (advancing the sequence number) and return the bytes."""
        self.mav.send(msg)
        return self._out.pop()


class Parser:
    """Incremental parser for one link; garbage and bad packets are dropped and counted.

    Frames are cut from the stream by their MAVLink 1/2 header and handed to pymavlink's
    ``decode`` (CRC, signature, unpacking). At 1 kHz on the simulator link this costs
    about half of pymavlink's byte-by-byte ``parse_buffer``. A frame that fails to
    decode (bad CRC, unknown id, wrong length) is counted and the parser resynchronises
    one byte further on, so one bad packet never costs the good ones after it.

    A frame with a message id this dialect does not know is dropped and counted in
    ``unknown_ids``: pymavlink would hand it on unchecked (its CRC cannot be checked
    without the id's CRC_EXTRA), and its claimed length would swallow the autopilot's
    answer behind it (found by fuzzing TCP 4560). The CRC is checked (fastcrc) before
    pymavlink's decode is tried.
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
        """True when no partial frame is buffered."""
        return not self._buf

    def flush_partial(self) -> list[mavlink.MAVLink_message]:
        """No more bytes will complete the buffered partial frame: it is bad (counted);
        returns the frames found after its start."""
        out: list[mavlink.MAVLink_message] = []
        while self._buf:
            rest, self._buf = self._buf, b""
            self.bad_packets += 1
            out += self.feed(rest[1:])
        return out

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
                out.append(decode(bytearray(buf[i:i + total])))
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
