"""MAVLink throughput of the shim's parser under a flood of valid packets.

The flood: ``n`` valid MAVLink 2 packets in one byte stream, the mix an autopilot link
carries (HIL_SENSOR and HIL_ACTUATOR_CONTROLS as on the simulator link, HEARTBEAT,
ATTITUDE_QUATERNION, LOCAL_POSITION_NED, HIGHRES_IMU, VISION_POSITION_ESTIMATE,
SET_POSITION_TARGET_LOCAL_NED, TIMESYNC; 8 senders' sequence numbers), cut into chunks of
``chunk_bytes`` as socket reads deliver them (the cuts fall inside packets).

* subject: :class:`wire.mav.Parser` ``feed(chunk)`` (frames cut by header,
  pymavlink ``decode`` for CRC and unpacking);
* baseline: pymavlink's plain ``MAVLink.parse_buffer(chunk)`` on a fresh ``MAVLink(None)``.

Both must return every packet of the flood (checked: ``*_packets`` equal ``packets_sent``).
Figures: packets per second and megabytes per second of each, and the ratio
parser / pymavlink, for each chunk size; best of ``rounds`` interleaved rounds.

The worst datagram (moved here from tests/fuzz, where a test may not time anything): a
datagram of the autopilot's size cap (``MAX_DATAGRAM_IN``, 4 KB) that is nothing but
MAVLink 2 frame starts with a known message id, so the parser tries a frame (a CRC) at
every tenth byte and finds none. Subject: ``Parser.feed_datagram`` of it; baseline: the
same parser on a datagram of the same size full of valid packets (the flood above). Figures:
microseconds of each, their ratio, and the share of the 1 ms tick that one poll of both
links spends on it (each link reads at most ``MAX_BYTES_PER_POLL`` per tick).
"""

from __future__ import annotations

import time

from wire.mav import Encoder, Parser, mavlink

CHUNK_SIZES = (512, 65536)
#: A datagram of frame starts (MAVLink 2 magic, length 0, msgid 1 = SYS_STATUS... and no
#: valid CRC) at every 10th byte, cut to the autopilot's datagram size cap.
WORST_DATAGRAM = (b"\xfd\x00\x00\x00\x00\x01\x01\x00\x00\x00" * 410)[:4096]


def flood(n: int, seed: int = 0) -> tuple[bytes, int]:
    """``n`` valid packets of the mix above as one stream; returns (bytes, packet count)."""
    encs = [Encoder(1 + k % 2, (1, 51, 197, 190)[k % 4]) for k in range(8)]
    makers = [
        lambda i: mavlink.MAVLink_hil_sensor_message(
            i * 1000, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.0, 0.4, 955.0, 0.0, 488.0,
            12.0, 0x1FFF, 0),
        lambda i: mavlink.MAVLink_hil_actuator_controls_message(
            i * 1000, [0.5] * 16, 128, 0),
        lambda i: mavlink.MAVLink_heartbeat_message(2, 12, 157, 0x06 << 16, 4, 3),
        lambda i: mavlink.MAVLink_attitude_quaternion_message(
            i, 1.0, 0.0, 0.0, 0.0, 0.01, 0.02, 0.03, [0.0, 0.0, 0.0, 0.0]),
        lambda i: mavlink.MAVLink_local_position_ned_message(i, 0.1, 0.2, -1.4, 0.0, 0.0, 0.0),
        lambda i: mavlink.MAVLink_highres_imu_message(
            i * 1000, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.0, 0.4, 955.0, 0.0, 488.0, 12.0,
            0x1FFF, 0),
        lambda i: mavlink.MAVLink_vision_position_estimate_message(
            i * 1000, 0.1, 0.2, -1.4, 0.0, 0.0, 0.1, [0.0] * 21, i % 256),
        lambda i: mavlink.MAVLink_set_position_target_local_ned_message(
            i, 1, 1, 1, 0b0000111111111000, 0.0, 0.0, -1.4, 0, 0, 0, 0, 0, 0, 0.0, 0.0),
        lambda i: mavlink.MAVLink_timesync_message(0, i * 1000),
    ]
    order = [(seed * 7 + k * 5) % len(makers) for k in range(n)]
    parts = [encs[k % len(encs)].pack(makers[order[k]](k)) for k in range(n)]
    return b"".join(parts), n


def _chunks(data: bytes, size: int) -> list[bytes]:
    return [data[i:i + size] for i in range(0, len(data), size)]


def _shim(chunks: list[bytes]) -> tuple[int, float]:
    parser = Parser()
    t0 = time.perf_counter()
    got = 0
    for c in chunks:
        got += len(parser.feed(c))
    return got, time.perf_counter() - t0


def _pymavlink(chunks: list[bytes]) -> tuple[int, float]:
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    t0 = time.perf_counter()
    got = 0
    for c in chunks:
        msgs = mav.parse_buffer(c)
        if msgs:
            got += len(msgs)
    return got, time.perf_counter() - t0


def _datagram_us(datagram: bytes, repeat: int) -> tuple[int, float]:
    """Messages found in ``datagram`` and the best time [us] of one ``feed_datagram``."""
    parser = Parser()
    best = float("inf")
    got = 0
    for _ in range(repeat):
        t0 = time.perf_counter()
        got = len(parser.feed_datagram(datagram))
        best = min(best, time.perf_counter() - t0)
    return got, best * 1e6


def worst_datagram(repeat: int = 50) -> dict[str, float]:
    """The worst-datagram figures (see the module docstring)."""
    from autopilot_shim.daemon import MAX_BYTES_PER_POLL

    worst = WORST_DATAGRAM
    lo, hi = 1, len(worst) // 8  # the most whole packets of the mix that fit in its size
    while lo < hi:
        mid = (lo + hi + 1) // 2
        lo, hi = (mid, hi) if len(flood(mid)[0]) <= len(worst) else (lo, mid - 1)
    valid = flood(lo)[0]
    got_w, worst_us = _datagram_us(worst, repeat)
    got_v, valid_us = _datagram_us(valid, repeat)
    per_tick = 2 * worst_us * MAX_BYTES_PER_POLL / len(worst)  # both links, a full budget
    return {"worst_datagram_bytes": float(len(worst)), "worst_datagram_messages": float(got_w),
            "worst_datagram_us": worst_us, "valid_datagram_messages": float(got_v),
            "valid_datagram_us": valid_us, "worst_over_valid": worst_us / valid_us,
            "worst_tick_budget_fraction": per_tick / 1000.0}


def run(n: int = 30000, rounds: int = 3,
        chunk_sizes: tuple[int, ...] = CHUNK_SIZES, worst_repeat: int = 50) -> dict[str, float]:
    """Measure and return the figures (see the module docstring)."""
    data, sent = flood(n)
    out: dict[str, float] = {"packets_sent": float(sent), "flood_bytes": float(len(data))}
    for size in chunk_sizes:
        chunks = _chunks(data, size)
        best_s, best_p = float("inf"), float("inf")
        got_s = got_p = 0
        for _ in range(rounds):
            got_s, dt = _shim(chunks)
            best_s = min(best_s, dt)
            got_p, dt = _pymavlink(chunks)
            best_p = min(best_p, dt)
        tag = f"{size}B"
        out[f"parser_packets_{tag}"] = float(got_s)
        out[f"pymavlink_packets_{tag}"] = float(got_p)
        out[f"parser_pkts_per_s_{tag}"] = got_s / best_s
        out[f"pymavlink_pkts_per_s_{tag}"] = got_p / best_p
        out[f"parser_MB_per_s_{tag}"] = len(data) / best_s / 1e6
        out[f"parser_over_pymavlink_{tag}"] = (got_s / best_s) / (got_p / best_p)
    out.update(worst_datagram(worst_repeat))
    return out


def main() -> int:
    """Print the figures."""
    for k, v in run().items():
        print(f"{k:32s} {v:14.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
