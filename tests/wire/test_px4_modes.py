"""PX4 custom_mode decoding."""

import pytest

from wire.px4_modes import mode_name


@pytest.mark.parametrize("main, sub, name", [
    (3, 0, "POSCTL"), (6, 0, "OFFBOARD"), (4, 2, "AUTO.TAKEOFF"), (4, 3, "AUTO.LOITER"),
    (4, 4, "AUTO.MISSION"), (4, 5, "AUTO.RTL"), (4, 6, "AUTO.LAND"), (2, 0, "ALTCTL"),
])
def test_mode_names_follow_px4(main, sub, name):
    assert mode_name(main << 16 | sub << 24) == name
