"""PX4 flight-mode names from HEARTBEAT custom_mode (main_mode << 16 | sub_mode << 24)."""

from __future__ import annotations

MAIN_MODES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
              7: "STABILIZED", 8: "RATTITUDE"}
AUTO_SUB_MODES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND",
                  8: "FOLLOW_TARGET", 9: "PRECLAND"}


def mode_name(custom_mode: int) -> str:
    """PX4 name of a custom_mode, e.g. ``AUTO.LOITER`` or ``POSCTL``."""
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    name = MAIN_MODES.get(main, f"MODE_{main}")
    if main == 4:
        return f"AUTO.{AUTO_SUB_MODES.get(sub, str(sub))}"
    return name


#: Extra names accepted by :func:`custom_mode_of` (QGroundControl's and MAVSDK's words).
ALIASES = {"POSITION": "POSCTL", "ALTITUDE": "ALTCTL", "HOLD": "AUTO.LOITER",
           "LOITER": "AUTO.LOITER", "RTL": "AUTO.RTL", "RETURN": "AUTO.RTL",
           "LAND": "AUTO.LAND", "TAKEOFF": "AUTO.TAKEOFF", "MISSION": "AUTO.MISSION"}


def mode_names() -> list[str]:
    """Every PX4 mode name :func:`custom_mode_of` knows, in MAIN_MODES order."""
    out: list[str] = []
    for main, name in MAIN_MODES.items():
        if main == 4:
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
        if main != 4 and key == mname:
            return main, 0
    if key.startswith("AUTO."):
        for sub, sname in AUTO_SUB_MODES.items():
            if key == f"AUTO.{sname}":
                return 4, sub
    raise ValueError(f"unknown PX4 mode {name!r}; known: {', '.join(mode_names())} "
                     f"(or {', '.join(ALIASES)})")
