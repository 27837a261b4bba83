"""TIMESYNC: the offset from the companion's clock to the autopilot's (pure core).

MAVLink's TIMESYNC: we send ``tc1 = 0, ts1 = our time [ns]``; the autopilot answers with
``tc1 = its time [ns]`` and our ``ts1``. With the round trip ``rtt = now - ts1`` the
autopilot's time at the midpoint is ``tc1``, so ``offset = tc1 - (ts1 + now) / 2``. The
estimate keeps the offset of the fastest round trip among the recent ones (the least
queueing), which is what PX4's Timesync does in spirit.
"""

from __future__ import annotations

from collections import deque


class TimeSync:
    """Offset estimate [ns] from TIMESYNC round trips."""

    def __init__(self, window: int = 16) -> None:
        self._samples: deque[tuple[int, int]] = deque(maxlen=window)  # (rtt, offset)

    def add(self, ts1_ns: int, tc1_ns: int, now_ns: int) -> bool:
        """One answer; False (ignored) when the round trip is negative."""
        rtt = now_ns - ts1_ns
        if rtt < 0 or tc1_ns <= 0:
            return False
        self._samples.append((rtt, tc1_ns - (ts1_ns + now_ns) // 2))
        return True

    @property
    def valid(self) -> bool:
        """True once one round trip was measured."""
        return bool(self._samples)

    @property
    def offset_ns(self) -> int:
        """Autopilot clock minus ours [ns] (0 before the first round trip)."""
        if not self._samples:
            return 0
        return min(self._samples)[1]

    @property
    def rtt_ns(self) -> int:
        """The fastest recent round trip [ns] (-1 before the first)."""
        return min(self._samples)[0] if self._samples else -1

    def to_autopilot_usec(self, local_ns: int) -> int:
        """Our time [ns] on the autopilot's clock [us]."""
        return (local_ns + self.offset_ns) // 1000
