"""The autopilot's 1 kHz tick (estimator, observer, reference model, NDI, attitude, mixer).

Figures: microseconds per tick, the fraction of the 1 ms budget it uses, and its ratio to
a baseline measured in the same run: the link's decode of one HIL_SENSOR (the per-tick cost
of the link), which is itself timed against pymavlink's own decode of the same frame.
"""

from __future__ import annotations

import statistics
import time

from autopilot_shim.flight import FlightCore, SensorInput
from autopilot_shim.params import ParamStore
from wire.mav import Encoder, Parser, mavlink


def _flying_core() -> FlightCore:
    core = FlightCore(ParamStore())
    t = 0
    for _ in range(3000):  # converge attitude, get a position fix
        t += 1000
        core.tick(SensorInput(t, (0.0, 0.0, -9.80665), (0.0, 0.0, 0.0), (0.21, 0.0, 0.43),
                              True, 0.0, True))
        if t % 100_000 == 0:
            core.position_input(t, (0.0, 0.0, -0.1), 0)
    assert core.commander.arm(core.status()).ok, "bench: core refused to arm"
    assert core.commander.takeoff(core.status()).ok
    core.time_usec = t
    return core


def run(n: int = 20000) -> dict[str, float]:
    """Measure and return the figures."""
    core = _flying_core()
    t = core.time_usec
    samples = []
    for i in range(n):
        t += 1000
        s = SensorInput(t, (0.01, -0.02, -9.8), (0.001, 0.002, -0.001), (0.21, 0.0, 0.43),
                        i % 10 == 0, 0.0, i % 20 == 0)
        if i % 100 == 0:
            core.position_input(t - 50_000, (0.0, 0.0, -1.4), 0)
        t0 = time.perf_counter_ns()
        core.tick(s)
        samples.append(time.perf_counter_ns() - t0)
    tick_us = statistics.median(samples) / 1000
    p99_us = sorted(samples)[int(0.99 * n)] / 1000
    enc = Encoder(1, 51)
    pkt = enc.pack(mavlink.MAVLink_hil_sensor_message(
        1, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.0, 0.4, 955.0, 0.0, 488.0, 12.0, 0x1FFF, 0))
    parser = Parser()
    base = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        parser.feed(pkt)
        base.append(time.perf_counter_ns() - t0)
    parse_us = statistics.median(base) / 1000
    mav = mavlink.MAVLink(None)
    slow = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        mav.decode(bytearray(pkt))
        slow.append(time.perf_counter_ns() - t0)
    pymavlink_us = statistics.median(slow) / 1000
    return {
        "tick_median_us": tick_us,
        "tick_p99_us": p99_us,
        "tick_budget_fraction": tick_us / 1000.0,
        "tick_p99_budget_fraction": p99_us / 1000.0,
        "hil_sensor_parse_us": parse_us,
        "tick_over_parse": tick_us / parse_us,
        "pymavlink_decode_us": pymavlink_us,
        "parse_over_pymavlink": parse_us / pymavlink_us,
    }


if __name__ == "__main__":
    for k, v in run().items():
        print(f"{k:24s} {v:10.3f}")
