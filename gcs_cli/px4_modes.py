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
