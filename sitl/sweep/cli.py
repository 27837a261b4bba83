"""The ``sitl sweep`` command: its arguments, and :func:`run_sweep_cli` (load the spec,
expand it, fly what is not finished yet, write ``results.md`` / ``results.json``)."""

from __future__ import annotations

import argparse
import json
import shlex
import signal
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sitl.experiments.cli import _commit
from sitl.experiments.planning import _rel
from sitl.experiments.runner import JOBS_HELP, RUN_TIMEOUT_S, default_jobs
from sitl.sweep.results import results_json, results_markdown
from sitl.sweep.runner import (
    CPUS_PER_FLIGHT,
    Executor,
    FlightFn,
    LocalExecutor,
    Outcome,
    RayExecutor,
    dry_run_flight,
    real_flight,
    run_sweep,
    stop_children,
)
from sitl.sweep.spec import expand, load
from wire.config import ConfigError


def add_sweep_parser(sub: Any) -> None:
    """Register ``sitl sweep`` on the launcher's subparsers."""
    s = sub.add_parser("sweep", help="a Monte-Carlo study: scenarios x parameter grid x seeds, "
                       "every flight isolated, resumable, locally or on Ray")
    s.add_argument("spec", help="sweep spec JSON (wire/schemas/sweep.schema.json), or the "
                   "name of a shipped one (table1)")
    s.add_argument("--out", required=True, help="output directory (results.md, results.json, "
                   "runs/<flight>/); a rerun into it skips the finished flights")
    s.add_argument("--jobs", type=int, default=default_jobs(), help=JOBS_HELP)
    s.add_argument("--ray", default=None, metavar="auto|local|ADDRESS",
                   help="fly on Ray instead (pip install 'monoflight[cluster]'): auto = the "
                        "running cluster, local = a new one-machine cluster, or its address")
    s.add_argument("--cpus-per-flight", type=float, default=CPUS_PER_FLIGHT,
                   help=f"with --ray: the CPUs each flight's task declares "
                        f"(default {CPUS_PER_FLIGHT})")
    s.add_argument("--seeds", type=int, default=None,
                   help="seeds 1..N instead of the spec's")
    s.add_argument("--quick", action="store_true",
                   help="the spec's smoke settings (its \"quick\": seeds, short hovers)")
    s.add_argument("--timeout", type=float, default=None,
                   help=f"stop a flight after this long [s] (default the spec's or "
                        f"{RUN_TIMEOUT_S:.0f})")
    s.add_argument("--rerun-failed", action="store_true",
                   help="fly the finished flights that did not count again too")
    s.add_argument("--dry-run", action="store_true",
                   help="no flights: stand-in reports from each flight's arguments (checks "
                        "the plan, the state and the results)")


def _progress(total: int) -> tuple[Any, Any]:
    """A progress callback and the context to run it in: a rich bar on stderr when it is
    a terminal, else one line per flight."""
    if sys.stderr.isatty():
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        bar = Progress(TextColumn("sitl sweep"), BarColumn(), MofNCompleteColumn(),
                       TimeElapsedColumn(), TimeRemainingColumn(),
                       TextColumn("{task.description}"), console=Console(stderr=True))
        task = bar.add_task("", total=total)

        def cb(o: Outcome, k: int, n: int) -> None:
            bar.update(task, completed=max(k, 0) if k else None, advance=1 if not k else 0,
                       description=f"{o.flight.run_id}: {o.result.status}")
        return cb, bar

    def line(o: Outcome, k: int, n: int) -> None:
        if k == 0:
            return  # resumed flights: counted in the summary line
        print(f"sitl sweep: [{k}/{n}] {o.flight.run_id}: {o.result.status}"
              + (f" ({o.result.reason})" if o.result.reason else "")
              + f", {o.result.wall_s:.0f} s", file=sys.stderr, flush=True)
    return line, _nullcontext()


@contextmanager
def _nullcontext() -> Iterator[None]:
    yield


@contextmanager
def _stop_on_signals(stop: threading.Event, local: bool) -> Iterator[None]:
    """SIGINT / SIGTERM: stop the sweep (no new flights; the running ones are stopped and
    get no marker); a second one raises KeyboardInterrupt."""
    def handler(signum: int, frame: object) -> None:
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()
        print("sitl sweep: stopping (finished flights are kept; rerun to fly the rest)",
              file=sys.stderr, flush=True)
        if local:
            stop_children(signal.SIGTERM)

    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    for s in old:
        signal.signal(s, handler)
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def run_sweep_cli(args: argparse.Namespace, flight_fn: FlightFn | None = None,
                  executor: Executor | None = None) -> int:
    """``sitl sweep``. Exit 0 when every flight finished (failed flights are results too),
    1 when some did not (a lost Ray node: rerun the same command), 2 on a usage error or an
    invalid spec, 130 when interrupted."""
    try:
        spec = load(args.spec)
    except ConfigError as exc:
        print(f"sitl: error: {exc}", file=sys.stderr)
        return 2
    if args.jobs < 1 or (args.seeds is not None and args.seeds < 1):
        print("sitl: error: --jobs and --seeds must be at least 1", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        flights = expand(spec, out, args.quick,
                         list(range(1, args.seeds + 1)) if args.seeds else None)
    except ConfigError as exc:
        print(f"sitl: error: {exc}", file=sys.stderr)
        return 2
    timeout = float(args.timeout or spec.timeout_s or RUN_TIMEOUT_S)
    fn = flight_fn or (dry_run_flight if args.dry_run else real_flight(timeout))
    if executor is None:
        executor = (RayExecutor(args.ray, args.cpus_per_flight) if args.ray
                    else LocalExecutor(args.jobs))
    kind = (f"ray ({args.ray}, {args.cpus_per_flight:g} CPUs per flight)" if args.ray
            else f"local, {args.jobs} at a time") if isinstance(
                executor, (RayExecutor, LocalExecutor)) else type(executor).__name__
    runs_dir = (out / "runs").resolve()
    print(f"sitl sweep: {spec.name}: {len(flights)} flights "
          f"({len({f.cell for f in flights})} cells); {kind}; runs in {runs_dir}",
          file=sys.stderr, flush=True)
    stop = threading.Event()
    cb, ctx = _progress(len(flights))
    with _stop_on_signals(stop, isinstance(executor, LocalExecutor)), ctx:
        state = run_sweep(flights, out, executor, fn, cb, stop, args.rerun_failed)
    resumed = sum(o.skipped for o in state.outcomes)
    finished = sum(o.done for o in state.outcomes)
    argv = ["sitl", "sweep", _rel(args.spec), "--out", _rel(out)]
    argv += ["--quick"] if args.quick else []
    argv += [f"--seeds={args.seeds}"] if args.seeds else []
    argv += [f"--ray={args.ray}"] if args.ray else []
    argv += ["--dry-run"] if args.dry_run else []
    meta = {"name": spec.name, "spec": _rel(spec.source),
            "command": " ".join(shlex.quote(a) for a in argv), "commit": _commit(),
            "date": time.strftime("%Y-%m-%d %H:%M %Z"), "executor": kind,
            "flights": len(flights), "finished": finished, "flown": len(state.flown),
            "resumed": resumed, "ok": sum(o.done and o.result.ok for o in state.outcomes),
            "wall_s": state.wall_s, "flights_cpu_s": state.cpu_s, "cores": state.cores,
            "cpu_share": state.cpu_share, "interrupted": state.interrupted,
            "quick": bool(args.quick), "dry_run": bool(args.dry_run)}
    (out / "results.json").write_text(json.dumps(results_json(state, meta, runs_dir),
                                                 indent=1, allow_nan=False) + "\n")
    (out / "results.md").write_text(results_markdown(state, meta, runs_dir))
    print(f"sitl sweep: {finished} of {len(flights)} flights finished ({len(state.flown)} "
          f"flown now, {resumed} from before), {meta['ok']} ok; wrote {out / 'results.md'}",
          file=sys.stderr)
    print(f"sitl sweep: CPU share {100 * state.cpu_share:.0f} % of {state.cores:g} cores "
          f"over the sweep ({state.cpu_s:.0f} CPU-s of flights / ({state.wall_s:.0f} s wall "
          f"x {state.cores:g}))", file=sys.stderr)
    if state.interrupted:
        return 130
    return 0 if finished == len(flights) else 1
