"""Zenoh fan-out: one vehicle's telemetry to 1, 10 and 50 subscribers.

The publisher is the companion's own :class:`companion.zenoh_link.ZenohTelemetry` (vehicle
1, peer mode, listening on a free loopback TCP port, multicast scouting off) in this
process, fed valid payloads of every topic (``fleet/1/pose``, ``attitude``, ``status``,
``battery``, ``vslam``, ``ekf``), each put at its due time at the rates given (default:
:data:`wire.zenoh_keys.DEFAULT_RATES_HZ`, 31 messages/s in all; the stress case multiplies
every rate). The subscribers are separate Zenoh sessions (client mode, connected to the
publisher over loopback TCP, scouting off), all in one child process so that their
callbacks do not compete with the publisher for this interpreter; each subscribes to
``fleet/1/*``.

Before the measured window every subscriber must have received a probe (a forced
``status`` put), so no subscription is still on its way. In the window each payload's
``time_usec`` is unique; a subscriber counts the distinct ones it got, per topic.

Figures per subscriber count N and rate: messages lost (sum over subscribers of published -
received, and as a fraction of published x N), median and p99 latency [ms] from the
``publish()`` call (the payload's ``stamp_unix_s``, the wall clock shared by both
processes) to the subscriber's callback, and the ratios of the median and p99 to the
1-subscriber baseline at the same rates.
"""

from __future__ import annotations

import multiprocessing as mp
import socket
import threading
import time
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

SUBSCRIBER_COUNTS = (1, 10, 50)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _payload(topic: str, time_usec: int) -> dict[str, Any]:
    t_s = time_usec * 1e-6
    payloads: dict[str, dict[str, Any]] = {
        "pose": {"time_usec": time_usec, "pos_ned_m": [0.1 * t_s, -0.2, -1.4],
                 "vel_ned_mps": [0.1, 0.0, 0.0], "frame": "local_ned"},
        "attitude": {"time_usec": time_usec, "q_wxyz": [1.0, 0.0, 0.0, 0.0], "roll_rad": 0.0,
                     "pitch_rad": 0.0, "yaw_rad": 0.0},
        "status": {"time_usec": time_usec, "mode": "OFFBOARD", "armed": True,
                   "landed_state": "in_air"},
        "battery": {"time_usec": time_usec, "voltage_v": 12.1, "remaining_pct": 80.0},
        "vslam": {"time_usec": time_usec, "state": "tracking", "quality": "good",
                  "features": 180, "keyframes": 9, "map_points": 700, "rate_hz": 10.0,
                  "resets": 0},
        "ekf": {"time_usec": time_usec, "scale": 0.65, "scale_var": 1e-5, "bias_m": 0.1,
                "bias_var": 1e-3, "height_m": 1.4, "converged": True},
    }
    return payloads[topic]


def _subscribers(port: int, n: int, conn: Connection) -> None:
    """Child process: ``n`` client sessions on ``fleet/1/*``; reports through ``conn``."""
    import zenoh

    from wire import zenoh_keys as keys

    lock = threading.Lock()
    probed = [False] * n
    seen: list[set[tuple[str, int]]] = [set() for _ in range(n)]
    lat_s: list[list[float]] = [[] for _ in range(n)]

    def callback(k: int) -> Any:
        def on_sample(sample: Any) -> None:
            now = time.time()
            obj = keys.decode_payload(sample.payload.to_bytes())
            tu = int(obj["time_usec"])
            topic = str(sample.key_expr).rsplit("/", 1)[-1]
            with lock:
                if tu == 0:
                    probed[k] = True
                elif (topic, tu) not in seen[k]:
                    seen[k].add((topic, tu))
                    lat_s[k].append(now - float(obj["stamp_unix_s"]))
        return on_sample

    cfg = keys.zenoh_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"])
    sessions = [zenoh.open(cfg) for _ in range(n)]
    subs = [s.declare_subscriber("fleet/1/*", callback(k)) for k, s in enumerate(sessions)]
    try:
        conn.send("declared")
        deadline = time.monotonic() + 60.0
        while not all(probed) and time.monotonic() < deadline:
            time.sleep(0.005)
        conn.send("ready" if all(probed) else f"only {sum(probed)} of {n} probed")
        conn.recv()  # "done": the publisher has put its last message
        last, stable_since = -1, time.monotonic()
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:  # wait for stragglers: counts stable for 0.3 s
            with lock:
                total = sum(len(s) for s in seen)
            if total != last:
                last, stable_since = total, time.monotonic()
            elif time.monotonic() - stable_since > 0.3:
                break
            time.sleep(0.02)
        with lock:
            counts = [{t: sum(1 for tt, _ in s if tt == t) for t in keys.TELEMETRY_TOPICS}
                      for s in seen]
            conn.send({"counts": counts, "latency_s": [list(x) for x in lat_s]})
    finally:
        for sub in subs:
            sub.undeclare()
        for session in sessions:
            session.close()
        conn.close()


def fan_out(n_subscribers: int, rate_scale: float = 1.0, window_s: float = 3.0
            ) -> dict[str, float]:
    """One measurement: ``n_subscribers`` sessions, every default rate x ``rate_scale``, a
    ``window_s`` [s] publishing window. Returns published, lost, lost_fraction,
    latency median/p99 [ms]."""
    from companion.zenoh_link import ZenohTelemetry
    from wire import zenoh_keys as keys

    rates = {t: hz * rate_scale for t, hz in keys.DEFAULT_RATES_HZ.items()}
    port = _free_port()
    tel = ZenohTelemetry(keys.zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]), 1, rates)
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_subscribers, args=(port, n_subscribers, child), daemon=True)
    proc.start()
    try:
        if not parent.poll(60.0) or parent.recv() != "declared":
            raise RuntimeError("bench zenoh: the subscriber sessions did not open")
        deadline = time.monotonic() + 60.0
        while not parent.poll(0.02):  # probe until every subscription has reached us
            tel.publish("status", _payload("status", 0), now_s=-1.0, force=True)
            if time.monotonic() > deadline or not proc.is_alive():
                raise RuntimeError("bench zenoh: subscribers never became ready")
        msg = parent.recv()
        if msg != "ready":
            raise RuntimeError(f"bench zenoh: {msg}")
        before = tel.stats().published
        # every topic's due times k / rate over the window, merged in time order
        sched = sorted((k / hz, t) for t, hz in rates.items() if hz > 0
                       for k in range(int(window_s * hz)))
        t0 = time.perf_counter()
        for due_s, topic in sched:
            pause = t0 + due_s - time.perf_counter()
            if pause > 0:
                time.sleep(pause)
            tu = 1 + int(round(due_s * 1e6))
            tel.publish(topic, _payload(topic, tu), now_s=due_s)
        after = tel.stats().published
        parent.send("done")
        if not parent.poll(30.0):
            raise RuntimeError("bench zenoh: no result from the subscribers")
        res = parent.recv()
    finally:
        proc.join(15.0)
        if proc.is_alive():
            proc.terminate()
            proc.join(5.0)
        tel.close()
    published = {t: after[t] - before[t] for t in keys.TELEMETRY_TOPICS}
    n_pub = sum(published.values())
    received = sum(sum(c.values()) for c in res["counts"])
    lost = n_pub * n_subscribers - received
    lat = np.concatenate([np.asarray(x, float) for x in res["latency_s"]]) * 1e3
    return {
        "published": float(n_pub),
        "lost": float(lost),
        "lost_fraction": lost / max(1, n_pub * n_subscribers),
        "latency_median_ms": float(np.median(lat)) if lat.size else float("nan"),
        "latency_p99_ms": float(np.percentile(lat, 99)) if lat.size else float("nan"),
    }


def run(counts: tuple[int, ...] = SUBSCRIBER_COUNTS, stress_scale: float = 10.0,
        window_s: float = 6.0, stress_window_s: float = 2.0) -> dict[str, float]:
    """Every subscriber count at the default rates and at ``stress_scale`` x them (0: no
    stress case); see the module docstring for the figures."""
    out: dict[str, float] = {}
    cases = [("default", 1.0, window_s)]
    if stress_scale > 0:
        cases.append((f"x{stress_scale:g}", stress_scale, stress_window_s))
    for label, scale, win in cases:
        base: dict[str, float] | None = None
        for n in counts:
            r = fan_out(n, scale, win)
            if base is None:
                base = r
            tag = f"{label}_{n}sub"
            out[f"{tag}_msgs_per_s"] = r["published"] / win
            out[f"{tag}_lost"] = r["lost"]
            out[f"{tag}_lost_fraction"] = r["lost_fraction"]
            out[f"{tag}_latency_median_ms"] = r["latency_median_ms"]
            out[f"{tag}_latency_p99_ms"] = r["latency_p99_ms"]
            out[f"{tag}_median_over_1sub"] = r["latency_median_ms"] / base["latency_median_ms"]
            out[f"{tag}_p99_over_1sub"] = r["latency_p99_ms"] / base["latency_p99_ms"]
    return out


def main() -> int:
    """Print the figures."""
    for k, v in run().items():
        print(f"{k:36s} {v:12.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

