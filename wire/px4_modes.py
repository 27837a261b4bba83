"""PX4 flight modes: the one table of main and AUTO sub modes, and HEARTBEAT custom_mode.

PX4 puts its mode in HEARTBEAT ``custom_mode`` as ``main_mode << 16 | sub_mode << 24``
(bits 16..23 the main mode, bits 24..31 the AUTO sub mode; the low 16 bits are zero).
:class:`MainMode` and :class:`AutoSubMode` are the numbers; :data:`MAIN_MODES` and
:data:`AUTO_SUB_MODES` their names, made from them.
"""

from __future__ import annotations

from enum import IntEnum


class MainMode(IntEnum):
    """PX4 main modes (custom_mode bits 16..23)."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class AutoSubMode(IntEnum):
    """PX4 AUTO sub modes (custom_mode bits 24..31)."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8
    PRECLAND = 9


#: main mode number -> name, in number order.
MAIN_MODES: dict[int, str] = {int(m): m.name for m in MainMode}
#: AUTO sub mode number -> name, in number order.
AUTO_SUB_MODES: dict[int, str] = {int(s): s.name for s in AutoSubMode}


def custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT ``custom_mode`` of a PX4 (main mode, sub mode): ``main << 16 | sub << 24``."""
    return (int(main) << 16) | (int(sub) << 24)


def split_custom_mode(custom: int) -> tuple[int, int]:
    """(main mode, sub mode) of a HEARTBEAT ``custom_mode`` (bits 16..23, bits 24..31)."""
    return (custom >> 16) & 0xFF, (custom >> 24) & 0xFF


def mode_name(custom: int) -> str:
    """PX4 name of a custom_mode, e.g. ``AUTO.LOITER`` or ``POSCTL`` (``MODE_<n>`` for a
    main mode this table does not know, ``AUTO.<n>`` for an unknown AUTO sub mode)."""
    main, sub = split_custom_mode(custom)
    if main == MainMode.AUTO:
        return f"AUTO.{AUTO_SUB_MODES.get(sub, str(sub))}"
    return MAIN_MODES.get(main, f"MODE_{main}")


#: Extra names accepted by :func:`custom_mode_of` (QGroundControl's and MAVSDK's words).
ALIASES = {"POSITION": "POSCTL", "ALTITUDE": "ALTCTL", "HOLD": "AUTO.LOITER",
           "LOITER": "AUTO.LOITER", "RTL": "AUTO.RTL", "RETURN": "AUTO.RTL",
           "LAND": "AUTO.LAND", "TAKEOFF": "AUTO.TAKEOFF", "MISSION": "AUTO.MISSION"}


def mode_names() -> list[str]:
    """Every PX4 mode name :func:`custom_mode_of` knows, in MAIN_MODES order."""
    out: list[str] = []
    for main, name in MAIN_MODES.items():
        if main == MainMode.AUTO:
            out.extend(f"AUTO.{s}" for s in AUTO_SUB_MODES.values())
        else:
            out.append(name)
    return out


def custom_mode_of(name: str) -> tuple[int, int]:
    """PX4 (main_mode, sub_mode) of a mode name such as ``POSCTL`` or ``AUTO.LOITER``
    (case-insensitive; the aliases in :data:`ALIASES` too). ValueError names the known
    modes."""
    key = ALIASES.get(name.strip().upper(), name.strip().upper())
    for main, mname in MAIN_MODES.items():
        if main != MainMode.AUTO and key == mname:
            return main, 0
    if key.startswith("AUTO."):
        for sub, sname in AUTO_SUB_MODES.items():
            if key == f"AUTO.{sname}":
                return MainMode.AUTO.value, sub
    raise ValueError(f"unknown PX4 mode {name!r}; known: {', '.join(mode_names())} "
                     f"(or {', '.join(ALIASES)})")
