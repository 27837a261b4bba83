"""Tolerant reader of MAVLink telemetry logs (``.tlog``).

A tlog is a sequence of records, each an 8-byte big-endian ``uint64`` time [us] (the
logger's clock, usually the Unix epoch; our autopilot writes a fixed base plus sim time)
followed by one raw MAVLink 1 (magic 0xFE) or MAVLink 2 (magic 0xFD) packet.

Logs in the field are cut off mid-packet, have flipped bytes, or hold messages of
dialects we do not know. :func:`parse_tlog` never raises on such input: it keeps every
record whose CRC checks, and after a bad one it resynchronises on the next byte offset
where a record with a valid CRC starts. :class:`ReadStats` says how many packets and
bytes were skipped and why:

- ``bad_crc``: a record that frames as a packet but whose CRC (or length) is wrong;
  the skipped span runs to the next valid record;
- ``garbage``: bytes where no record starts (no MAVLink magic after a timestamp);
- ``unknown_msgid``: well-framed packets of message ids outside pymavlink's ``all``
  dialect (their CRC cannot be checked; they are skipped, the framing is kept when the
  next record follows on);
- ``truncated``: the last record of the file, cut off before its end.

The parser works on an in-memory buffer (no I/O); :func:`read_tlog` is the thin shell
that maps the file.
"""

from __future__ import annotations

import mmap
import os
import struct
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import all as mavlink  # noqa: E402
from pymavlink.generator.mavcrc import x25crc  # noqa: E402

__all__ = ["TlogRecord", "ReadStats", "TlogData", "TlogError", "parse_tlog", "read_tlog",
           "mavlink"]

MAGIC_V2 = 0xFD
MAGIC_V1 = 0xFE
TS_LEN = 8
MIN_V1 = 8  # magic, len, seq, sys, comp, msgid, crc(2)
MIN_V2 = 12  # magic, len, incompat, compat, seq, sys, comp, msgid(3), crc(2)
SIG_LEN = 13
RESYNC_TS_WINDOW_US = 86_400 * 10**6  # a resync candidate's time is within a day of the last
SKIP_REASONS = ("bad_crc", "garbage", "unknown_msgid", "truncated")

_TS = struct.Struct(">Q")
_CRC = struct.Struct("<H")


class TlogError(RuntimeError):
    """The log cannot be read at all (missing, a directory, unreadable)."""


@dataclass(frozen=True)
class TlogRecord:
    """One decoded packet: logger time [us] and the pymavlink message."""

    time_usec: int
    msg: Any  # pymavlink MAVLink_message


@dataclass
class ReadStats:
    """What the reader kept and what it skipped (packets and bytes per reason)."""

    bytes_total: int = 0
    packets_ok: int = 0
    packets_decoded: int = 0
    msg_counts: dict[int, int] = field(default_factory=dict)  # valid packets by message id
    skipped_packets: dict[str, int] = field(
        default_factory=lambda: {r: 0 for r in SKIP_REASONS})
    skipped_bytes: dict[str, int] = field(
        default_factory=lambda: {r: 0 for r in SKIP_REASONS})

    @property
    def packets_skipped(self) -> int:
        """Skipped packets (or runs of garbage), all reasons."""
        return sum(self.skipped_packets.values())

    @property
    def bytes_skipped(self) -> int:
        """Skipped bytes, all reasons."""
        return sum(self.skipped_bytes.values())

    def skip(self, reason: str, nbytes: int) -> None:
        """Count one skipped packet (or garbage run) of ``nbytes`` bytes."""
        self.skipped_packets[reason] += 1
        self.skipped_bytes[reason] += nbytes

    def as_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {
            "bytes_total": self.bytes_total,
            "packets_ok": self.packets_ok,
            "packets_skipped": self.packets_skipped,
            "bytes_skipped": self.bytes_skipped,
            "messages": self.message_names(),
            "skipped": {r: {"packets": self.skipped_packets[r], "bytes": self.skipped_bytes[r]}
                        for r in SKIP_REASONS},
        }

    def message_names(self) -> dict[str, int]:
        """Valid packets by message name (unknown ids as ``MSG_<id>``)."""
        out: dict[str, int] = {}
        for mid, k in sorted(self.msg_counts.items()):
            cls = mavlink.mavlink_map.get(mid)
            out[cls.msgname if cls is not None else f"MSG_{mid}"] = k
        return out

    def summary(self) -> str:
        """One line: what was skipped and why."""
        if not self.packets_skipped:
            return f"{self.packets_ok} packets, nothing skipped"
        parts = [f"{self.skipped_packets[r]} {r.replace('_', ' ')} "
                 f"({self.skipped_bytes[r]} bytes)" for r in SKIP_REASONS
                 if self.skipped_packets[r]]
        return (f"{self.packets_ok} packets; skipped {self.packets_skipped} "
                f"({self.bytes_skipped} bytes): " + ", ".join(parts))


@dataclass(frozen=True)
class TlogData:
    """The decoded records (in file order) and the reader's statistics."""

    records: list[TlogRecord]
    stats: ReadStats


def _msg_ids(names: Collection[str] | None) -> set[int] | None:
    if names is None:
        return None
    wanted = {n.upper() for n in names}
    return {mid for mid, cls in mavlink.mavlink_map.items()
            if cls.msgname in wanted}


class _Parser:
    """Record-by-record parser over one buffer (see the module docstring)."""

    def __init__(self, buf: bytes | mmap.mmap, wanted_ids: set[int] | None) -> None:
        self.buf = buf
        self.n = len(buf)
        self.wanted = wanted_ids
        self.mav = mavlink.MAVLink(None)
        self.mav.robust_parsing = True
        self.last_ts: int | None = None

    def frame_len(self, i: int) -> int:
        """Length of the packet whose magic is at ``i`` (0: not a magic; -1: cut off)."""
        buf, n = self.buf, self.n
        b = buf[i] if i < n else -1
        if b == MAGIC_V2:
            if i + 3 > n:
                return -1
            return MIN_V2 + buf[i + 1] + (SIG_LEN if buf[i + 2] & 1 else 0)
        if b == MAGIC_V1:
            if i + 2 > n:
                return -1
            return MIN_V1 + buf[i + 1]
        return 0

    def check(self, i: int, length: int) -> str:
        """``ok``, ``unknown`` (id not in the dialect) or ``bad`` for the packet at ``i``."""
        buf = self.buf
        if buf[i] == MAGIC_V2:
            msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
            plen = buf[i + 1]
            end = i + 10 + plen
        else:
            msgid = buf[i + 5]
            plen = buf[i + 1]
            end = i + 6 + plen
        cls = mavlink.mavlink_map.get(msgid)
        if cls is None:
            return "unknown"
        crc = x25crc(bytes(buf[i + 1:end]))
        crc.accumulate(bytes((cls.crc_extra,)))
        return "ok" if crc.crc == _CRC.unpack_from(buf, end)[0] else "bad"

    def msgid(self, i: int) -> int:
        buf = self.buf
        if buf[i] == MAGIC_V2:
            return int(buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16))
        return int(buf[i + 5])

    def valid_record_at(self, r: int) -> bool:
        """A record with a known message id and a valid CRC starts at ``r``."""
        if r + TS_LEN >= self.n:
            return False
        length = self.frame_len(r + TS_LEN)
        if length <= 0 or r + TS_LEN + length > self.n:
            return False
        if self.last_ts is not None:
            ts = _TS.unpack_from(self.buf, r)[0]
            if abs(ts - self.last_ts) > RESYNC_TS_WINDOW_US:
                return False
        return self.check(r + TS_LEN, length) == "ok"

    def next_record_plausible(self, r: int) -> bool:
        """End of file, or a MAVLink magic where the next record's packet would start."""
        return r == self.n or (r + TS_LEN < self.n and self.frame_len(r + TS_LEN) != 0)

    def resync(self, start: int) -> int:
        """The first offset >= ``start`` where a valid record starts (or the end)."""
        buf, n = self.buf, self.n
        j = start + TS_LEN
        while j < n:
            k2 = buf.find(b"\xfd", j)
            k1 = buf.find(b"\xfe", j)
            cands = [k for k in (k1, k2) if k >= 0]
            if not cands:
                return n
            k = min(cands)
            if self.valid_record_at(k - TS_LEN):
                return k - TS_LEN
            j = k + 1
        return n

    def run(self, stats: ReadStats, progress: Callable[[int], None] | None
            ) -> Iterator[TlogRecord]:
        buf, n = self.buf, self.n
        wanted = self.wanted
        decode = self.mav.decode
        counts = stats.msg_counts
        pos = 0
        next_report = 0
        while pos < n:
            if progress is not None and pos >= next_report:
                progress(pos)
                next_report = pos + (1 << 20)
            if pos + TS_LEN + 1 > n:
                stats.skip("truncated", n - pos)
                break
            p = pos + TS_LEN
            length = self.frame_len(p)
            if length == 0:  # out of sync: no magic after the timestamp
                nxt = self.resync(pos + 1)
                stats.skip("garbage", nxt - pos)
                pos = nxt
                continue
            if length < 0 or p + length > n:
                nxt = self.resync(pos + 1)
                if nxt == n:  # nothing valid follows: the file was cut here
                    stats.skip("truncated", n - pos)
                    break
                stats.skip("bad_crc", nxt - pos)
                pos = nxt
                continue
            verdict = self.check(p, length)
            if verdict == "unknown" and self.next_record_plausible(p + length):
                stats.skip("unknown_msgid", TS_LEN + length)
                pos = p + length
                continue
            if verdict != "ok":
                nxt = self.resync(pos + 1)
                stats.skip("bad_crc" if verdict == "bad" else "garbage", nxt - pos)
                pos = nxt
                continue
            ts = _TS.unpack_from(buf, pos)[0]
            self.last_ts = ts
            stats.packets_ok += 1
            mid = self.msgid(p)
            counts[mid] = counts.get(mid, 0) + 1
            if wanted is None or mid in wanted:
                try:
                    msg = decode(bytearray(buf[p:p + length]))
                except (mavlink.MAVError, struct.error, IndexError, ValueError):
                    # CRC checked but unpacking failed (e.g. a signature we cannot verify)
                    stats.packets_ok -= 1
                    counts[mid] -= 1
                    stats.skip("bad_crc", TS_LEN + length)
                    pos = p + length
                    continue
                msg._timestamp = ts * 1e-6
                stats.packets_decoded += 1
                yield TlogRecord(int(ts), msg)
            pos = p + length
        if progress is not None:
            progress(n)


def parse_tlog(buf: bytes | mmap.mmap, types: Collection[str] | None = None,
               progress: Callable[[int], None] | None = None) -> TlogData:
    """Decode a tlog held in ``buf``.

    ``types``: message names to decode (others are CRC-checked and counted only; None:
    all). ``progress`` is called with the byte offset reached, about every MiB.
    """
    stats = ReadStats(bytes_total=len(buf))
    records = list(_Parser(buf, _msg_ids(types)).run(stats, progress))
    return TlogData(records, stats)


def read_tlog(path: str | Path, types: Collection[str] | None = None,
              progress: Callable[[int, int], None] | None = None) -> TlogData:
    """Read and decode the tlog at ``path``; raises :class:`TlogError` if unreadable.

    ``progress(done_bytes, total_bytes)`` is called as the file is parsed.
    """
    p = Path(path)
    if not p.exists():
        raise TlogError(f"{p}: no such file")
    if p.is_dir():
        raise TlogError(f"{p}: is a directory, not a tlog")
    try:
        with open(p, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size == 0:
                return TlogData([], ReadStats())
            with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
                cb = (lambda done: progress(done, size)) if progress else None
                return parse_tlog(mm, types, cb)
    except OSError as exc:
        raise TlogError(f"{p}: {exc.strerror or exc}") from None
