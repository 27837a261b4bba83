"""Recording the link to a ``.tlog`` (what QGroundControl and MAVProxy write).

:class:`Recorder` hooks into a :class:`~gcs_cli.connection.Connection` and writes every
message received, each packet prefixed by its arrival time (big-endian uint64 microseconds
since the epoch); :meth:`Recorder.stop` gives a :class:`RecordSummary`.
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from gcs_cli.connection import Connection, Result, VehicleError


@dataclass(frozen=True)
class RecordSummary:
    """A finished recording: file, messages and bytes written, wall time [s], messages
    from the vehicle, and the count of each message type."""

    path: str
    messages: int
    bytes_written: int
    duration_s: float
    from_vehicle: int
    types: tuple[tuple[str, int], ...]


@dataclass
class Recorder:
    """Writes every message received on the link to a ``.tlog`` (each packet prefixed by
    its arrival time, big-endian uint64 microseconds since the epoch, as QGroundControl
    and MAVProxy write it)."""

    conn: Connection
    path: Path
    messages: int = 0
    bytes_written: int = 0
    from_vehicle: int = 0
    types: dict[str, int] = field(default_factory=dict)
    _f: IO[bytes] | None = None
    _t0: float = 0.0

    def start(self) -> None:
        """Open the file and hook into the connection."""
        try:
            self._f = open(self.path, "wb")  # noqa: SIM115 - closed in stop()
        except OSError as exc:
            raise VehicleError(Result.INVALID_ARGUMENT,
                               f"{self.path}: cannot write: {exc.strerror or exc}") from None
        self._t0 = time.monotonic()
        self.conn.on_message = self._write

    def _write(self, m: Any) -> None:
        assert self._f is not None
        buf = bytes(m.get_msgbuf())
        self._f.write(struct.pack(">Q", int(time.time() * 1e6)) + buf)
        self.messages += 1
        self.bytes_written += 8 + len(buf)
        if m.get_srcSystem() == self.conn.sysid:
            self.from_vehicle += 1
        t = m.get_type()
        self.types[t] = self.types.get(t, 0) + 1

    def pump(self, timeout_s: float) -> None:
        """Read the link for up to ``timeout_s`` [s] (one message)."""
        self.conn.recv(timeout_s)

    def stop(self) -> RecordSummary:
        """Unhook and close; what was written."""
        self.conn.on_message = None
        if self._f is not None:
            self._f.close()
            self._f = None
        return RecordSummary(str(self.path), self.messages, self.bytes_written,
                             round(time.monotonic() - self._t0, 3), self.from_vehicle,
                             tuple(sorted(self.types.items(), key=lambda kv: -kv[1])))
