"""pymavlink plumbing for the sim: one encoder and one parser per link, MAVLink 2."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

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
    """Incremental parser; bad CRCs and garbage are dropped and counted."""

    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None)
        self.mav.robust_parsing = True
        self.bad_packets = 0

    def feed(self, data: bytes) -> list[mavlink.MAVLink_message]:
        """Parse ``data``; returns the complete, valid messages in it."""
        msgs = self.mav.parse_buffer(data) or []
        good = []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.bad_packets += 1
            else:
                good.append(m)
        return good
