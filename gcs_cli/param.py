"""Parameters, MAVSDK's Param plugin: PX4's parameter protocol.

:class:`Param` reads one parameter (PARAM_REQUEST_READ, re-sent every second), sets one
(PARAM_SET, done when the vehicle echoes the new value; refused when it echoes the old
one) and lists all (PARAM_REQUEST_LIST, the missing ones re-read by index). Integers travel
bytewise in the float, as PX4 sends them (:func:`encode_param`, :func:`decode_param`).
A refusal or a timeout raises :class:`ParamError`.
"""

from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass
from typing import Any

from gcs_cli.connection import AUTOPILOT_COMPID, RESEND_S, Connection, Result, VehicleError

INT_PARAM_TYPES = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}


def decode_param(wire: float, param_type: int) -> float:
    """The value a PARAM_VALUE carries (integers bytewise in the float, as PX4)."""
    fmt = INT_PARAM_TYPES.get(param_type)
    if fmt is None:
        return float(wire)
    raw = struct.pack("<f", wire)
    return float(struct.unpack(fmt, raw[: struct.calcsize(fmt)])[0])


def encode_param(value: float, param_type: int) -> float:
    """The float a PARAM_SET carries for ``value`` (integers bytewise)."""
    fmt = INT_PARAM_TYPES.get(param_type)
    if fmt is None:
        return float(value)
    raw = struct.pack(fmt, int(round(value))).ljust(4, b"\x00")
    return float(struct.unpack("<f", raw)[0])


@dataclass(frozen=True)
class ParamValue:
    """One parameter: name, value, MAV_PARAM_TYPE, index and the vehicle's count."""

    name: str
    value: float
    param_type: int
    index: int
    count: int

    @property
    def is_int(self) -> bool:
        """True for integer parameters."""
        return self.param_type in INT_PARAM_TYPES


class ParamError(VehicleError):
    """The parameter protocol."""


class Param:
    """The parameter protocol with the autopilot (or another ``component``): get, set and
    list; each returns :class:`ParamValue` (a list of them) or raises :class:`ParamError`."""

    def __init__(self, conn: Connection, component: int = AUTOPILOT_COMPID) -> None:
        self.conn = conn
        self.component = component

    @staticmethod
    def _value(m: Any) -> ParamValue:
        ptype = int(m.param_type)
        return ParamValue(str(m.param_id), decode_param(float(m.param_value), ptype), ptype,
                          int(m.param_index), int(m.param_count))

    def _is_value(self, m: Any, name: str | None = None) -> bool:
        return (m.get_type() == "PARAM_VALUE" and m.get_srcComponent() == self.component
                and (name is None or str(m.param_id) == name))

    def get(self, name: str, timeout_s: float = 5.0) -> ParamValue:
        """Read ``name``."""
        c = self.conn
        if not 0 < len(name) <= 16:
            raise ParamError(Result.INVALID_ARGUMENT,
                             f"parameter name {name!r}: 1 to 16 characters")
        c.wait_vehicle(timeout_s)
        mark = c.text_mark()
        deadline = time.monotonic() + timeout_s
        while True:
            c.mav.param_request_read_send(c.sysid, self.component, name.encode(), -1)
            left = deadline - time.monotonic()
            try:
                return self._value(c.wait(lambda m: self._is_value(m, name),
                                          max(0.0, min(RESEND_S, left)), name, ParamError))
            except ParamError:
                reason = c.reason_since(mark)
                if reason or time.monotonic() >= deadline:
                    raise ParamError(Result.FAILED if reason else Result.TIMEOUT,
                                     f"cannot read parameter {name}", reason) from None

    def set(self, name: str, value: float, timeout_s: float = 5.0) -> ParamValue:
        """Set ``name`` to ``value``; done when the vehicle echoes the new value."""
        if not math.isfinite(value):
            raise ParamError(Result.INVALID_ARGUMENT, f"{name}: {value} is not a number")
        deadline = time.monotonic() + timeout_s
        cur = self.get(name, timeout_s)
        if cur.is_int and value != int(value):
            raise ParamError(Result.INVALID_ARGUMENT, f"{name} is an integer parameter, "
                             f"{value:g} is not an integer")
        want = float(int(value)) if cur.is_int else struct.unpack("<f", struct.pack(
            "<f", value))[0]
        c = self.conn
        mark = c.text_mark()
        wire = encode_param(value, cur.param_type)
        while True:
            c.mav.param_set_send(c.sysid, self.component, name.encode(), wire, cur.param_type)
            left = deadline - time.monotonic()
            try:
                got = self._value(c.wait(lambda m: self._is_value(m, name),
                                         max(0.0, min(RESEND_S, left)), name, ParamError))
                break
            except ParamError:
                if time.monotonic() >= deadline:
                    raise ParamError(Result.TIMEOUT, f"no answer to setting {name}",
                                     c.reason_since(mark)) from None
        if got.value != want:
            c.linger_for_reason(mark)
            raise ParamError(Result.DENIED, f"{name} = {value:g} refused, it stays "
                             f"{got.value:g}", c.reason_since(mark))
        return got

    def list(self, timeout_s: float = 30.0) -> list[ParamValue]:
        """Every parameter, by index (missing ones re-read by index)."""
        c = self.conn
        c.wait_vehicle(timeout_s)
        deadline = time.monotonic() + timeout_s
        got: dict[int, ParamValue] = {}
        count = -1
        c.mav.param_request_list_send(c.sysid, self.component)
        quiet_until = time.monotonic() + RESEND_S
        while count < 0 or len(got) < count:
            now = time.monotonic()
            if now >= deadline:
                raise ParamError(Result.TIMEOUT, f"parameter list incomplete: {len(got)} of "
                                 f"{count if count >= 0 else '?'} after {timeout_s:g} s")
            m = c.recv(min(0.2, deadline - now))
            if m is not None and self._is_value(m):
                v = self._value(m)
                got[v.index] = v
                count = v.count
                quiet_until = time.monotonic() + RESEND_S
            elif time.monotonic() >= quiet_until:
                if count < 0:
                    c.mav.param_request_list_send(c.sysid, self.component)
                else:
                    for i in [i for i in range(count) if i not in got][:20]:
                        c.mav.param_request_read_send(c.sysid, self.component, b"", i)
                quiet_until = time.monotonic() + RESEND_S
        return [got[i] for i in sorted(got)]
