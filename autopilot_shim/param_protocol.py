"""MAVLink parameter protocol over a :class:`~autopilot_shim.params.ParamStore` (no I/O).

PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET are answered with PARAM_VALUE, as PX4
does: integers use the bytewise encoding (the int32's bytes carried in the float field,
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); a refused PARAM_SET (unknown name,
out of range, NaN) is answered with the unchanged value and a reason.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from autopilot_shim.params import PARAMS, ParamError, ParamStore

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9

NAMES: tuple[str, ...] = tuple(sorted(PARAMS))
INDEX: dict[str, int] = {n: i for i, n in enumerate(NAMES)}


@dataclass(frozen=True)
class ParamValue:
    """One PARAM_VALUE: id (<= 16 chars), wire value, MAV_PARAM_TYPE, index, count."""

    param_id: str
    value: float
    param_type: int
    index: int
    count: int


def encode(name: str, value: float) -> tuple[float, int]:
    """Wire value and type of a parameter (bytewise for integers)."""
    if PARAMS[name].is_int:
        as_float: float = struct.unpack("<f", struct.pack("<i", int(round(value))))[0]
        return as_float, MAV_PARAM_TYPE_INT32
    return float(value), MAV_PARAM_TYPE_REAL32


def decode(wire: float, param_type: int) -> float:
    """Value carried by a PARAM_SET (bytewise for integer types)."""
    if param_type in (1, 2, 3, 4, 5, 6):  # MAV_PARAM_TYPE_UINT8 .. INT32
        fmt = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}[param_type]
        raw = struct.pack("<f", wire)
        size = struct.calcsize(fmt)
        return float(struct.unpack(fmt, raw[:size])[0])
    return float(wire)


def clean_id(raw: str | bytes) -> str:
    """A param_id from the wire: up to 16 characters, NUL-terminated if shorter."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0].strip()


class ParamServer:
    """Answers the parameter protocol for one store."""

    def __init__(self, store: ParamStore) -> None:
        self.store = store
        self.refused = 0

    def value(self, name: str) -> ParamValue:
        """PARAM_VALUE of ``name``."""
        wire, ptype = encode(name, self.store[name])
        return ParamValue(name, wire, ptype, INDEX[name], len(NAMES))

    def request_list(self) -> list[ParamValue]:
        """Every parameter, in index order."""
        return [self.value(n) for n in NAMES]

    def request_read(self, param_id: str, index: int) -> ParamValue | None:
        """By index when ``index >= 0``, else by id; None when there is no such parameter."""
        if index >= 0:
            return self.value(NAMES[index]) if index < len(NAMES) else None
        name = clean_id(param_id)
        return self.value(name) if name in PARAMS else None

    def set(self, param_id: str, wire: float, param_type: int
            ) -> tuple[ParamValue | None, str]:
        """Apply a PARAM_SET; returns the PARAM_VALUE to echo and, if refused, why."""
        name = clean_id(param_id)
        if name not in PARAMS:
            self.refused += 1
            return None, f"Parameter {name} unknown"
        value = decode(wire, param_type)
        try:
            if math.isnan(value):
                raise ParamError(f"{name}: NaN refused")
            self.store.set(name, value)
        except ParamError as exc:
            self.refused += 1
            return self.value(name), f"Param refused: {exc}"[:50]
        return self.value(name), ""
