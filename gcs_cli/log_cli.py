"""``gcs log analyze FILE.tlog [--plots DIR] [--json]``: the shell around the log analysis.

Reads the tlog (:mod:`gcs_cli.tlog`), analyses it (:mod:`gcs_cli.log_analysis`), draws
the figures (:mod:`gcs_cli.plots`) and prints a rich table or JSON. User errors (missing
or unreadable file, no MAVLink in it, an impossible ``--position``/``--reference``) give
one line on stderr and exit status 1.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from gcs_cli.log_analysis import DEFAULT_SETTLE_S, WANTED_TYPES, analyze, extract
from gcs_cli.tlog import TlogData, TlogError, read_tlog

__all__ = ["add_log_parser", "run_log_analyze", "analyze_file"]

PROGRESS_MIN_BYTES = 1 << 20


def add_log_parser(subparsers: Any) -> None:
    """Add ``log analyze`` to the ``gcs`` subcommands (``func`` runs it)."""
    p = subparsers.add_parser("log", help="flight-log tools")
    sub = p.add_subparsers(dest="log_cmd", required=True)
    a = sub.add_parser("analyze", help="hover RMS (paper Table I), disturbances, vision, "
                                       "scale EKF and figures from a .tlog")
    a.add_argument("file", help="MAVLink telemetry log (.tlog)")
    a.add_argument("--plots", metavar="DIR", default=None, help="write PNG figures here")
    a.add_argument("--json", dest="log_json", action="store_true",
                   help="machine-readable output")
    a.add_argument("--settle", type=float, default=DEFAULT_SETTLE_S, metavar="S",
                   help="hover starts this long after take-off or a setpoint step "
                        f"(default {DEFAULT_SETTLE_S:g} s, the scenarios' settle_s)")
    a.add_argument("--reference", choices=("auto", "setpoint", "mean"), default="auto",
                   help="error reference: setpoint, hover mean (the paper outdoors), or "
                        "auto (setpoint when logged)")
    a.add_argument("--position", choices=("auto", "truth", "estimate"), default="auto",
                   help="position: ground truth (HIL_STATE_QUATERNION), the autopilot's "
                        "LOCAL_POSITION_NED, or auto (truth when logged)")
    a.add_argument("--progress", action="store_true",
                   help="show a progress bar even when stderr is not a terminal")
    a.set_defaults(func=run_log_analyze)


def _read(path: Path, show_progress: bool, force: bool = False) -> TlogData:
    """Read the tlog, with a rich progress bar on stderr if ``show_progress`` (drawn even
    when stderr is not a terminal if ``force``)."""
    if not show_progress:
        return read_tlog(path, WANTED_TYPES)
    from rich.console import Console
    from rich.progress import BarColumn, DownloadColumn, Progress, TimeRemainingColumn

    with Progress("[progress.description]{task.description}", BarColumn(), DownloadColumn(),
                  TimeRemainingColumn(),
                  console=Console(stderr=True, force_terminal=True if force else None),
                  transient=not force) as bar:
        task = bar.add_task(f"reading {path.name}", total=None)

        def cb(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)

        return read_tlog(path, WANTED_TYPES, cb)


def analyze_file(path: str | Path, plots_dir: str | Path | None = None,
                 settle_s: float = DEFAULT_SETTLE_S, reference: str = "auto",
                 position: str = "auto", progress: bool = False,
                 force_progress: bool = False) -> dict[str, Any]:
    """Read, analyse and (optionally) plot one tlog; the JSON document of the command.

    Raises :class:`TlogError` (unreadable, no MAVLink) or ValueError (impossible option).
    """
    p = Path(path)
    data = _read(p, progress or force_progress, force_progress)
    if not data.records:
        raise TlogError(f"{p}: no MAVLink packets found ({data.stats.summary()})")
    log = extract(data.records)
    an = analyze(log, settle_s=settle_s, reference=reference, position=position)
    written: list[str] = []
    if plots_dir is not None:
        from gcs_cli.plots import write_plots

        written = [str(x) for x in write_plots(log, an, plots_dir)]
    return {
        "file": str(p),
        "read": data.stats.as_dict(),
        "read_summary": data.stats.summary(),
        "vehicle": {"sysid": log.sysid, "compid": log.compid,
                    "truth_origin": log.truth_origin,
                    "log_span_s": [log.t_begin_s, log.t_end_s]},
        **an.as_dict(),
        "plots": written,
    }


def run_log_analyze(args: argparse.Namespace) -> int:
    """``gcs log analyze``: print the analysis; 1 on a user error."""
    show = False
    try:
        show = sys.stderr.isatty() and Path(args.file).stat().st_size >= PROGRESS_MIN_BYTES
    except OSError:
        pass
    try:
        doc = analyze_file(args.file, args.plots, args.settle, args.reference, args.position,
                           show, force_progress=bool(args.progress))
    except TlogError as exc:
        print(f"gcs: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:
        print(f"gcs: {args.file}: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"gcs: {exc.filename or args.plots}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    if args.log_json or getattr(args, "json", False):
        print(json.dumps(doc, indent=1, allow_nan=False))
    else:
        print_human(doc)
    return 0


def _m(x: Any, digits: int = 3) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) \
        else f"{x:.{digits}f}"


def print_human(doc: dict[str, Any]) -> None:
    """Rich tables of the analysis document on stdout."""
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    con = Console()
    con.print(f"[bold]{escape(doc['file'])}[/bold]: {doc['read_summary']}")
    ref = {"setpoint": "setpoint (POSITION_TARGET_LOCAL_NED)",
           "hover_mean": "hover mean (as the paper outdoors)"}.get(doc["reference"], "none")
    pos = {"truth": "ground truth (HIL_STATE_QUATERNION)",
           "estimate": "estimate (LOCAL_POSITION_NED)"}.get(doc["position_source"], "none")
    con.print(f"position: {pos}; reference: {ref}; phases from {doc['phase_source']}, "
              f"settle {doc['settle_s']:g} s")
    ti = doc["table_i"]
    t = Table(title="Table I: RMS error while hovering")
    for c in ("type", "RMS error [m]", "height [m]", "samples"):
        t.add_column(escape(c), justify="right" if c != "type" else "left")
    for axis, label in (("xy", "x/y"), ("x", "x"), ("y", "y"), ("z", "z")):
        t.add_row(label, _m(ti["hover_rms_m"].get(axis)), _m(ti["height_m"], 2),
                  str(ti["samples"]))
    con.print(t)
    if doc["phases"]:
        t = Table(title="Hover phases")
        for c in ("start [s]", "end [s]", "began by", "x/y RMS [m]", "z RMS [m]",
                  "height [m]"):
            t.add_column(escape(c), justify="right")
        for ph in doc["phases"]:
            t.add_row(_m(ph["start_s"], 2), _m(ph["end_s"], 2), ph["began_by"],
                      _m(ph["rms_m"]["xy"]), _m(ph["rms_m"]["z"]), _m(ph["height_m"], 2))
        con.print(t)
    con.print("take-off at " + (", ".join(f"{x:.2f}" for x in doc["takeoffs_s"]) or "-")
              + " s; landing at " + (", ".join(f"{x:.2f}" for x in doc["landings_s"]) or "-")
              + " s")
    if doc["disturbances"]:
        t = Table(title="Disturbances")
        for c in ("t [s]", "axis", "peak [m]", "settle [s]", "overshoot [m]", "overshoot"):
            t.add_column(escape(c), justify="right")
        for d in doc["disturbances"]:
            t.add_row(_m(d["t_s"], 2), d["axis"], _m(d["peak_deviation_m"]),
                      _m(d["settle_time_s"], 2), _m(d["overshoot_m"]),
                      f"{100 * d['overshoot_ratio']:.0f} %" if d["overshoot_ratio"] is not None
                      else "-")
        con.print(t)
    v = doc["vision"]
    if v.get("present"):
        d = v.get("delay_ms")
        con.print(
            f"vision: {v.get('count', 0)} estimates at {_m(v.get('rate_hz'), 1)} Hz, "
            f"{v['gaps']['count'] if 'gaps' in v else 0} gaps, "
            + (f"delay median {_m(d['median'], 1)} ms (max {_m(d['max'], 1)})" if d
               else v.get("delay_note", "delay unknown"))
            + f", {v.get('resets', {}).get('count', 0)} resets"
            + (f", {v['tracking']['losses']} tracking losses" if "tracking" in v else ""))
    else:
        con.print("vision: no VISION_POSITION_ESTIMATE in the log")
    e = doc["ekf"]
    if e.get("present"):
        f = e.get("final", {})
        line = (f"scale EKF: final scale {_m(f.get('scale'))}, bias {_m(f.get('bias_m'))} m, "
                f"converged in {_m(e.get('time_to_converge_s'), 2)} s")
        if e.get("true_scale") is not None:
            line += (f"; true scale {_m(e['true_scale'])} "
                     f"(error {_m(e.get('scale_error_pct'), 1)} %)")
        con.print(line)
    for n in doc["notes"]:
        con.print(f"[yellow]note:[/yellow] {escape(n)}")
    for pth in doc["plots"]:
        con.print(f"wrote {escape(pth)}")

