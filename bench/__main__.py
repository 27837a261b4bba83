"""``python -m bench``: run every benchmark and print one table (figures are ratios to
baselines measured in the same invocation)."""

from __future__ import annotations

from bench import bench_lockstep, bench_tick, bench_tracker


def main() -> int:
    rows: list[tuple[str, str, float]] = []
    for name, mod in (("shim 1 kHz tick", bench_tick), ("lockstep", bench_lockstep),
                      ("tracker", bench_tracker)):
        for k, v in mod.run().items():
            rows.append((name, k, v))
    width = max(len(k) for _, k, _ in rows)
    print(f"{'benchmark':18s} {'figure':{width}s} {'value':>10s}")
    for name, k, v in rows:
        print(f"{name:18s} {k:{width}s} {v:10.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
