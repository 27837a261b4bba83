"""A seeded flood of valid MAVLink 2 messages of every common-dialect type, each field drawn
from hostile values (NaN, infinities, extremes, anything), for flooding a running SITL.

Hypothesis (``tests/fuzz/strategies.py``) draws one example at a time inside a test; a flood
of 20 000 messages at wire speed needs them made beforehand and the same every run, so this
draws from the same value pools with a ``random.Random(seed)``.

``targets="any"``: target fields as the fuzz strategies draw them (this vehicle, broadcast,
another system, the companion, 255). ``targets="elsewhere"``: never this autopilot (another
system, or another component of system 1; a message that names only a system names another
one): everything is routed, nothing is obeyed, so a
vehicle that holds its position through the flood shows that the flood itself did nothing to
it. With ``"elsewhere"`` the messages a vehicle takes from any sender (VISION_POSITION_ESTIMATE:
a position measurement, as PX4 takes it from any link) are left out for the same reason.
"""

from __future__ import annotations

import random
import struct

from tests.fuzz.strategies import ALL, COMMANDS, INT_RANGES, PARAM_NAMES, SPECIAL_FLOATS
from wire.mav import Encoder, mavlink

M = mavlink

#: Taken from any sender by design (signing is the defence): not in an "elsewhere" flood.
OBEYED_FROM_ANYONE = frozenset({M.MAVLINK_MSG_ID_VISION_POSITION_ESTIMATE})


class Flood:
    """``Flood(seed).frames(n)``: ``n`` packed frames of random types and hostile fields."""

    def __init__(self, seed: int, targets: str = "any", sysid: int = 255,
                 compid: int = 190) -> None:
        if targets not in ("any", "elsewhere"):
            raise ValueError(f"targets: 'any' or 'elsewhere', not {targets!r}")
        self.rng = random.Random(seed)
        self.targets = targets
        self.enc = Encoder(sysid, compid)
        self.classes = [c for c in ALL
                        if targets == "any" or c.id not in OBEYED_FROM_ANYONE]
        self.by_type: dict[str, int] = {}
        self.unpackable = 0  # drawn, but pymavlink would not pack them (skipped)

    def _float(self) -> float:
        r = self.rng.random()
        if r < 0.35:
            return self.rng.choice(SPECIAL_FLOATS)
        if r < 0.7:  # any float32 bit pattern: NaNs with payloads, denormals, huge
            return float(struct.unpack("<f", self.rng.randbytes(4))[0])
        return self.rng.uniform(-20.0, 20.0)

    def _int(self, name: str, typ: str, pair: tuple[int, int]) -> int:
        lo, hi = INT_RANGES[typ]
        if name in ("target_system", "target"):
            return pair[0]
        if name == "target_component":
            return pair[1]
        if name == "command" and self.rng.random() < 0.5:
            return self.rng.choice(COMMANDS)
        if self.rng.random() < 0.4:
            return self.rng.choice((lo, hi, 0, 1))
        return self.rng.randint(lo, hi)

    def _target(self, component: bool) -> tuple[int, int]:
        rng = self.rng
        if self.targets == "any":
            return rng.choice((1, 1, 1, 0, 2, 255)), rng.choice((1, 1, 0, 197, 255))
        if not component or rng.random() < 0.5:  # another system, any component
            return rng.choice((2, 3, 42, 255)), rng.choice((0, 1, 197, 255))
        return 1, rng.choice((197, 197, 2, 100, 255))  # another component of this system

    def message(self) -> mavlink.MAVLink_message:
        """One message of a random type of the dialect."""
        cls = self.rng.choice(self.classes)
        pair = self._target("target_component" in cls.fieldnames)
        values: list[object] = []
        for name, typ in zip(cls.fieldnames, cls.fieldtypes, strict=True):
            n = cls.array_lengths[cls.ordered_fieldnames.index(name)]
            if typ == "char":
                if name == "param_id" and self.rng.random() < 0.5:
                    values.append(self.rng.choice(PARAM_NAMES))
                else:
                    values.append(self.rng.randbytes(self.rng.randint(0, max(1, n))))
                continue
            if typ in ("float", "double"):
                draw = self._float
            else:
                def draw(name: str = name, typ: str = typ) -> int:
                    return self._int(name, typ, pair)
            values.append([draw() for _ in range(n)] if n else draw())
        return cls(*values)

    def frames(self, n: int) -> list[bytes]:
        """``n`` packed MAVLink 2 frames (the unpackable draws are replaced by new ones)."""
        out: list[bytes] = []
        while len(out) < n:
            msg = self.message()
            try:
                out.append(self.enc.pack(msg))
            except (struct.error, OverflowError, TypeError, ValueError):
                self.unpackable += 1
                continue
            self.by_type[msg.get_type()] = self.by_type.get(msg.get_type(), 0) + 1
        return out
