"""``python -m bench [--flights]``: run every benchmark, print one table and write it to
``out/bench/bench.md`` (markdown) and ``out/bench/bench.json``.

Every figure is a ratio to a baseline measured in the same invocation (or a fixed budget:
the 1 ms tick, the modelled camera latency). The SITL flights (closed-loop real-time factor
with and without the camera, vision delay) take about a minute and run only with
``--flights``. A benchmark that fails is reported in the table and makes the exit code 1.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

Figures = dict[str, float]
Bench = Callable[[], Figures]

ROOT = Path(__file__).resolve().parent.parent


def _plant() -> Figures:
    from bench import bench_plant
    return bench_plant.run()


def _lockstep() -> Figures:
    from bench import bench_lockstep
    return bench_lockstep.run(closed_loop=False)


def _tick() -> Figures:
    from bench import bench_tick
    return bench_tick.run()


def _tracker() -> Figures:
    from bench import bench_tracker
    return bench_tracker.run()


def _render() -> Figures:
    from bench import bench_render
    return bench_render.run()


def _keyframe_cap() -> Figures:
    from bench import bench_keyframe_cap
    return bench_keyframe_cap.run()


def _zenoh() -> Figures:
    from bench import bench_zenoh
    return bench_zenoh.run()


def _mavlink() -> Figures:
    from bench import bench_mavlink
    return bench_mavlink.run()


def _flights(out: Path) -> Bench:
    def go() -> Figures:
        from bench import bench_flights
        return bench_flights.run(out / "flights")
    return go


#: benchmark name -> title in the progress lines
TITLES: dict[str, str] = {
    "plant": "plant step rate vs RotorPy",
    "lockstep": "lockstep transport-only ping-pong",
    "flights": "SITL flights: real-time factor, vision delay",
    "tick": "autopilot 1 kHz tick",
    "tracker": "tracker vs OpenCV KLT + solvePnPRansac",
    "render": "camera render: five objects vs ground only",
    "keyframe_cap": "keyframe-capped tracker over 60 s: cost and memory flat",
    "zenoh": "Zenoh telemetry fan-out",
    "mavlink": "MAVLink parser flood",
}


def default_benches(flights: bool, out: Path) -> dict[str, Bench]:
    """The benchmarks of one invocation, in run order."""
    benches: dict[str, Bench] = {"plant": _plant, "lockstep": _lockstep}
    if flights:
        benches["flights"] = _flights(out)
    benches.update({"tick": _tick, "tracker": _tracker, "render": _render,
                    "keyframe_cap": _keyframe_cap, "zenoh": _zenoh,
                    "mavlink": _mavlink})
    return benches


@dataclass(frozen=True)
class Row:
    """One line of the summary: a figure, its baseline and the ratio figure / baseline."""

    benchmark: str
    figure: str
    value: float
    unit: str
    baseline: str
    baseline_value: float
    ratio: float
    note: str = ""


def _ratio(a: float, b: float) -> float:
    return a / b if b and not (math.isnan(a) or math.isnan(b)) else math.nan


def summary(results: dict[str, Figures]) -> list[Row]:
    """The summary rows for the figures in ``results`` (``{benchmark: figures}``); a
    benchmark that was not run or failed gives no rows."""
    rows: list[Row] = []
    r = results.get("plant")
    if r:
        rp = "RotorPy Multirotor.step (solve_ivp RK45)"
        if not r.get("rotorpy_available", 0.0):
            rp = "RotorPy (not installed)"
        rows += [
            Row("plant", "JSBSim plant + motors + truth, 1 ms step", r["plant_steps_per_s"],
                "steps/s", rp, r["rotorpy_steps_per_s"], r["plant_over_rotorpy"],
                "Pelican airframe, airborne at hover thrust"),
            Row("plant", "sim core step (sensors + motors + plant + truth)",
                r["simulation_steps_per_s"], "steps/s", rp, r["rotorpy_steps_per_s"],
                r["simulation_over_rotorpy"]),
            Row("plant", "JSBSim plant + motors + truth, 1 ms step", r["plant_steps_per_s"],
                "steps/s", "plain numpy RK4 rigid body", r["numpy_rk4_steps_per_s"],
                r["plant_over_numpy_rk4"], "reference, and the fallback without RotorPy"),
        ]
    f, ls = results.get("flights"), results.get("lockstep")
    if f:
        rows.append(Row("flights", "closed-loop RTF, camera (hover_indoor, --speed 0)",
                        f["camera_rtf"], "x real time", "same flight with mocap",
                        f["mocap_rtf"], f["camera_over_mocap_rtf"],
                        f"best of the flights; worst {fmt(f['camera_rtf_worst'])} vs "
                        f"{fmt(f['mocap_rtf_worst'])}"))
        if ls:
            rows.append(Row("flights", "closed-loop RTF, mocap (hover_indoor, --speed 0)",
                            f["mocap_rtf"], "x real time", "transport-only lockstep ping-pong",
                            ls["transport_only_rtf"],
                            _ratio(f["mocap_rtf"], ls["transport_only_rtf"])))
        for tag, what in (("lockstep", "--speed 0, frame lockstep: modelled by construction"),
                          ("free", "--speed 1, free running: real pipeline")):
            for stat in ("median", "p99"):
                rows.append(Row(
                    "flights", f"vision delay exposure -> autopilot, {stat}",
                    f[f"{tag}_delay_{stat}_ms"], "ms", "modelled camera latency",
                    f["modelled_latency_ms"], f[f"{tag}_delay_{stat}_over_modelled"],
                    f"{what}; {f[f'{tag}_vision_estimates']:.0f} estimates"))
    r = results.get("tick")
    if r:
        rows += [
            Row("tick", "autopilot 1 kHz tick, median", r["tick_median_us"], "us",
                "1 ms tick budget", 1000.0, r["tick_budget_fraction"],
                "ratio = fraction of the budget"),
            Row("tick", "autopilot 1 kHz tick, p99", r["tick_p99_us"], "us",
                "1 ms tick budget", 1000.0, r["tick_p99_budget_fraction"],
                "ratio = fraction of the budget"),
            Row("tick", "autopilot 1 kHz tick, median", r["tick_median_us"], "us",
                "the link's decode of one HIL_SENSOR", r["hil_sensor_parse_us"],
                r["tick_over_parse"]),
            Row("tick", "the link's decode of one HIL_SENSOR (Parser, FastCodec)",
                r["hil_sensor_parse_us"], "us", "pymavlink's decode of the same frame",
                r["pymavlink_decode_us"], r["parse_over_pymavlink"]),
        ]
    r = results.get("render")
    if r:
        rows.append(Row("render", "camera frame render, five objects in view",
                        r["render_objects_ms"], "ms", "same frame, ground only",
                        r["render_ground_ms"], r["objects_over_ground"],
                        "752 x 480 from 2.5 m, thread CPU time, median of 9"))
    r = results.get("keyframe_cap")
    if r:
        rows += [
            Row("keyframe_cap", "tracker time per frame, last third", r["cap_late_ms"], "ms",
                "middle third, same flight", r["cap_middle_ms"], r["cap_late_over_middle"],
                "cap 4 keyframes, 60 s lawnmower, inline mapper; flat = 1.0"),
            Row("keyframe_cap", "resident memory growth, last third vs middle",
                r["cap_rss_growth_mb"], "MB", "resident memory at the middle third",
                r["cap_rss_middle_mb"],
                _ratio(r["cap_rss_growth_mb"], r["cap_rss_middle_mb"])),
        ]
    r = results.get("tracker")
    if r:
        base = "OpenCV KLT + solvePnPRansac, same frames"
        rows += [
            Row("tracker", "tracker time per frame, median", r["tracker_median_ms"], "ms",
                base, r["baseline_median_ms"], r["median_ratio_to_baseline"],
                "752 x 480, 300 features, one core, mapper running"),
            Row("tracker", "tracker time per frame, p99", r["tracker_p99_ms"], "ms", base,
                r["baseline_p99_ms"], r["p99_ratio_to_baseline"]),
            Row("tracker", "ATE (similarity-aligned RMSE)", r["tracker_ate_pct_of_path"],
                "% of path", base, r["baseline_ate_pct_of_path"], r["ate_ratio_to_baseline"],
                f"path {r['path_m']:.1f} m; tracked {100 * r['tracker_tracked_fraction']:.0f} %"
                f" vs {100 * r['baseline_tracked_fraction']:.0f} % of frames"),
        ]
    r = results.get("zenoh")
    if r:
        cases = sorted({k.split("_", 1)[0] for k in r}, key=lambda c: (c != "default", c))
        counts = sorted({int(k.split("_")[1][:-3]) for k in r})
        for case in cases:
            n1 = counts[0]
            b = f"{case}_{n1}sub"
            for n in counts[1:]:
                t = f"{case}_{n}sub"
                rows.append(Row(
                    "zenoh", f"telemetry to {n} subscribers, p99 latency",
                    r[f"{t}_latency_p99_ms"], "ms", f"{n1} subscriber",
                    r[f"{b}_latency_p99_ms"], r[f"{t}_p99_over_1sub"],
                    f"{r[f'{t}_msgs_per_s']:.0f} msg/s ({case} rates); median "
                    f"{r[f'{t}_latency_median_ms']:.2f} ms vs {r[f'{b}_latency_median_ms']:.2f}"
                    f"; lost {r[f'{t}_lost']:.0f} ({100 * r[f'{t}_lost_fraction']:.2f} %) vs "
                    f"{r[f'{b}_lost']:.0f}"))
    r = results.get("mavlink")
    if r:
        sizes = sorted({int(k.rsplit("_", 1)[1][:-1]) for k in r if k.startswith("parser_pkts")})
        for size in sizes:
            t = f"{size}B"
            rows.append(Row(
                "mavlink", f"shim Parser, flood of valid packets, {size} B reads",
                r[f"parser_pkts_per_s_{t}"], "packets/s", "pymavlink parse_buffer",
                r[f"pymavlink_pkts_per_s_{t}"], r[f"parser_over_pymavlink_{t}"],
                f"{r[f'parser_MB_per_s_{t}']:.1f} MB/s; all {r['packets_sent']:.0f} "
                "packets returned by both" if r[f"parser_packets_{t}"]
                == r[f"pymavlink_packets_{t}"] == r["packets_sent"] else "PACKETS MISSING"))
        if "worst_datagram_us" in r:
            rows.append(Row(
                "mavlink", "shim Parser, worst 4 KB datagram (a frame start every 10 B)",
                r["worst_datagram_us"], "us", "same size of valid packets",
                r["valid_datagram_us"], r["worst_over_valid"],
                f"one poll of both links: {100 * r['worst_tick_budget_fraction']:.1f} % of "
                "the 1 ms tick"))
    return rows


def fmt(x: float) -> str:
    """A number for the table: 3 significant digits, thousands separated; '-' for NaN."""
    if isinstance(x, float) and math.isnan(x):
        return "-"
    if math.isinf(x):
        return "inf"
    a = abs(x)
    if a >= 1000:
        return f"{x:,.0f}"
    if a >= 100:
        return f"{x:.0f}"
    if a >= 10:
        return f"{x:.1f}"
    if a >= 1:
        return f"{x:.2f}"
    if a == 0:
        return "0"
    if a >= 0.001:
        return f"{x:.3f}"
    return f"{x:.2e}"


def markdown(rows: Sequence[Row], results: dict[str, Figures], errors: dict[str, str],
             command: str, notes: Sequence[str] = ()) -> str:
    """The report: the summary table, failures, then every figure of every benchmark."""
    out = [f"Command: `{command}`", ""]
    out += list(notes) + ([""] if notes else [])
    out += ["| benchmark | figure | value | baseline | baseline value | ratio | notes |",
            "|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r.benchmark} | {r.figure} | {fmt(r.value)} {r.unit} | {r.baseline} "
                   f"| {fmt(r.baseline_value)} {r.unit} | {fmt(r.ratio)} | {r.note} |")
    if errors:
        out += ["", "Failed:", ""]
        out += [f"- {name}: {msg}" for name, msg in errors.items()]
    out += ["", "All figures:", "", "| benchmark | figure | value |", "|---|---|---|"]
    for name, figs in results.items():
        for k, v in figs.items():
            out.append(f"| {name} | {k} | {fmt(v)} |")
    return "\n".join(out) + "\n"


def _json_safe(x: object) -> object:
    if isinstance(x, float) and (math.isnan(x) or math.isinf(x)):
        return None
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_json_safe(v) for v in x]
    return x


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(prog="python -m bench", description=__doc__.split("\n")[0])
    p.add_argument("--flights", action="store_true",
                   help="also fly the SITL runs (real-time factor with and without the "
                        "camera, vision delay; about a minute)")
    p.add_argument("--out", default=str(ROOT / "out" / "bench"),
                   help="output directory for bench.md, bench.json and the flights")
    p.add_argument("--only", action="append", choices=sorted(TITLES), default=None,
                   help="run only this benchmark (repeatable)")
    return p


def main(argv: Sequence[str] | None = None,
         benches: dict[str, Bench] | None = None) -> int:
    """Run, print and write the report; 0 if every benchmark ran, 1 otherwise."""
    args = build_parser().parse_args(argv)
    out = Path(args.out)
    todo = benches if benches is not None else default_benches(
        args.flights or bool(args.only and "flights" in args.only), out)
    if args.only:
        todo = {k: v for k, v in todo.items() if k in args.only}
    command = "python -m bench" + (" --flights" if args.flights else "")
    if args.only:
        command += "".join(f" --only {k}" for k in args.only)
    results: dict[str, Figures] = {}
    errors: dict[str, str] = {}
    wall: dict[str, float] = {}
    t_start = time.monotonic()
    load0 = os.getloadavg()
    for name, bench in todo.items():
        print(f"bench: {name} ({TITLES.get(name, name)}) ...", file=sys.stderr, flush=True)
        t0 = time.monotonic()
        try:
            results[name] = {k: float(v) for k, v in bench().items()}
        except Exception as exc:  # noqa: BLE001 - one failing benchmark must not hide the rest
            msg = str(exc).strip().splitlines()
            errors[name] = f"{type(exc).__name__}: {msg[0] if msg else ''}"
            print(f"bench: {name} failed: {errors[name]}", file=sys.stderr)
            print(traceback.format_exc(), file=sys.stderr)
        wall[name] = time.monotonic() - t0
    load1 = os.getloadavg()
    total = time.monotonic() - t_start
    rows = summary(results)
    notes = [f"Host: {os.cpu_count()} CPUs, load average {load0[0]:.1f} at the start and "
             f"{load1[0]:.1f} at the end; total {total:.0f} s. Absolute figures move with the "
             "load; the ratios (same invocation) are the result."]
    if not args.flights and "flights" not in todo:
        notes.append("SITL flights (real-time factor with and without the camera, vision "
                     "delay) not run: add `--flights`.")
    text = markdown(rows, results, errors, command, notes)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench.md").write_text(text)
    doc = {"command": command, "started_unix_s": time.time() - total, "total_wall_s": total,
           "cpus": os.cpu_count(), "loadavg_start": list(load0), "loadavg_end": list(load1),
           "wall_s": wall, "results": results, "errors": errors,
           "summary": [asdict(r) for r in rows]}
    (out / "bench.json").write_text(json.dumps(_json_safe(doc), indent=1) + "\n")
    print(text)
    print(f"bench: wrote {out / 'bench.md'} and {out / 'bench.json'}", file=sys.stderr)
    return 1 if errors else 0


if __name__ == "__main__":
    raise SystemExit(main())
