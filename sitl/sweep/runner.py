"""Flying a sweep: every :class:`~sitl.sweep.spec.Flight` through a flight function (by
default :func:`sitl.experiments.runner.fly`, one ``sitl run --isolated`` subprocess), on
an executor (:class:`LocalExecutor`: N flights at a time on this machine, the experiments'
:func:`~sitl.experiments.runner.run_all`; :class:`RayExecutor`: one Ray task per flight),
with resumable state: a finished flight leaves ``DIR/runs/<id>/sweep_done.json`` (its spec
hash and result, written atomically as soon as it finished), and a rerun skips a flight
whose marker holds its current hash (:func:`run_sweep`)."""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import resource
import signal
import socket
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol, cast

from sitl.experiments.planning import RunSpec
from sitl.experiments.runner import (
    RUN_TIMEOUT_S,
    Runner,
    RunResult,
    fly,
    result_doc,
    result_from,
    run_all,
)
from sitl.sweep.spec import Flight, SweepRunSpec

MARKER = "sweep_done.json"
CPUS_PER_FLIGHT = 1.5  # a camera flight's need (sitl experiments: about 1.5 cores each)
#: statuses of a flight that ran to a result; anything else (a runner error, a lost Ray
#: node, an interrupted flight) leaves no marker and is flown again by the rerun
FINISHED = ("ok", "crashed", "failed", "timeout")
RUNNER_ERROR = "runner error"


@dataclass
class Outcome:
    """A flight's result in the sweep: ``done`` (it has a marker), ``skipped`` (the marker
    was there from an earlier run), the :class:`RunResult`, its CPU time [s] when known."""

    flight: Flight
    result: RunResult
    done: bool
    skipped: bool = False
    cpu_s: float = math.nan


@dataclass
class SweepState:
    """What :func:`run_sweep` returns: an outcome per flight (spec order), wall [s], the
    CPU seconds of the flights and the cores they had."""

    outcomes: list[Outcome]
    wall_s: float
    cpu_s: float
    cores: float
    interrupted: bool = False
    flown: list[str] = field(default_factory=list)

    @property
    def cpu_share(self) -> float:
        """CPU time of the flights / (wall time x cores)."""
        return self.cpu_s / (self.wall_s * self.cores) if self.wall_s > 0 and self.cores \
            else math.nan


# --------------------------------------------------------------------------- markers
def write_marker(run_dir: Path, flight: Flight, r: RunResult, cpu_s: float,
                 where: dict[str, str] | None = None) -> None:
    """``run_dir/sweep_done.json``: written to a temporary name and renamed, so a marker
    is whole or absent. ``where``: where it flew (:func:`where_here`; not part of the
    result)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    doc = {"run_id": flight.run_id, "hash": flight.spec_hash, "cpu_s": cpu_s,
           "where": where if where is not None else where_here(), "result": result_doc(r)}
    tmp = run_dir / f".{MARKER}.tmp"
    tmp.write_text(json.dumps(doc, indent=1) + "\n")
    os.replace(tmp, run_dir / MARKER)


def read_marker(run_dir: Path, flight: Flight, dry_ok: bool = False
                ) -> tuple[RunResult, float] | None:
    """The finished result of ``flight`` from its marker, None when there is none, it was
    written for another spec (the flight changed: it is flown again), or it holds a
    ``--dry-run`` stand-in and ``dry_ok`` is false (a real sweep flies what a dry run of
    the same DIR only pretended to)."""
    p = run_dir / MARKER
    try:
        doc = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if doc.get("hash") != flight.spec_hash:
        return None
    rep = doc.get("result", {}).get("report") or {}
    if not dry_ok and isinstance(rep, dict) and rep.get("dry_run") is True:
        return None
    return (result_from(doc["result"], flight.run_spec(), str(run_dir)),
            float(doc.get("cpu_s", math.nan)))


# --------------------------------------------------------------------------- flights
FlightFn = Callable[[SweepRunSpec, Path], RunResult]


def real_flight(timeout_s: float = RUN_TIMEOUT_S) -> FlightFn:
    """The experiments' :func:`~sitl.experiments.runner.fly` with a timeout (picklable)."""
    return functools.partial(fly, timeout_s=timeout_s)  # type: ignore[return-value]


def dry_run_flight(spec: SweepRunSpec, runs_dir: Path) -> RunResult:
    """A stand-in for a flight (``sitl sweep --dry-run``, the tests): no processes; a
    report whose figures follow from the run's arguments alone (the same spec gives the same
    numbers anywhere), written to ``runs_dir/<id>/report.json``."""
    out = runs_dir / spec.run_id
    out.mkdir(parents=True, exist_ok=True)
    key = " ".join(a for a in spec.argv(Path("OUT")) if not a.startswith("/"))
    for f in (spec.scenario, spec.params_file):  # contents, not where they are
        if f:
            key += json.dumps(json.loads(Path(f).read_text()), sort_keys=True)
    h = hashlib.sha256(key.encode()).digest()
    u = [b / 255.0 for b in h[:6]]
    x, y = 0.01 + 0.02 * u[0], 0.01 + 0.02 * u[1]
    rep: dict[str, Any] = {
        "dry_run": True,
        "hover_rms_m": {"x": x, "y": y, "z": 0.002 + 0.01 * u[2],
                        "xy": math.hypot(x, y) / math.sqrt(2.0)},
        "scale": {"error_pct": 4.0 * u[3], "converged_after_s": 0.5 + 2.0 * u[4]},
        "stop_reason": "landed and disarmed"}
    (out / "report.json").write_text(json.dumps(rep, indent=1) + "\n")
    return RunResult(spec, "ok", "", 0.0, str(out), rep, (), {})


def _children_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return float(ru.ru_utime + ru.ru_stime)


def stop_children(sig: int = signal.SIGTERM) -> list[int]:
    """Send ``sig`` to this process's child processes (the flights' launchers, which stop
    every process they started); their pids. Linux /proc."""
    me, hit = os.getpid(), []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == me:
            try:
                os.kill(int(d.name), sig)
                hit.append(int(d.name))
            except OSError:
                pass
    return hit


# --------------------------------------------------------------------------- executors
class Done(Protocol):
    """``done(flight, result, cpu_s, where=None)``: a flight finished (``where``: where it
    flew, :func:`where_here`; None: here)."""

    def __call__(self, flight: Flight, r: RunResult, cpu_s: float,
                 where: dict[str, str] | None = None, /) -> None: ...


class Executor(Protocol):
    """Flies flights with a flight function; ``done(flight, result, cpu_s, where)`` is called
    (in any thread) as each one finishes; ``stop`` set: fly no more (running ones stop)."""

    cores: float

    def run(self, flights: Sequence[Flight], fn: FlightFn, runs_dir: Path, done: Done,
            stop: threading.Event) -> float:
        """Fly them all; the flights' CPU seconds."""
        ...


class _NotRun(Exception):
    pass


class LocalExecutor:
    """``jobs`` flights at a time on this machine, each its own ``sitl run`` process:
    the experiments' :func:`~sitl.experiments.runner.run_all` (longest first). The flights'
    CPU time is this process's children's."""

    def __init__(self, jobs: int = 2) -> None:
        self.jobs = max(1, int(jobs))
        self.cores = float(os.cpu_count() or 1)

    def run(self, flights: Sequence[Flight], fn: FlightFn, runs_dir: Path, done: Done,
            stop: threading.Event) -> float:
        by_id = {f.run_id: f for f in flights}
        reported: set[str] = set()
        cpu0 = _children_cpu_s()

        def go(spec: RunSpec, rd: Path) -> RunResult:
            if stop.is_set():
                raise _NotRun("the sweep was stopped before this flight")
            r = fn(cast(SweepRunSpec, spec), rd)  # run_all hands back the specs it got
            done(by_id[spec.run_id], r, math.nan)  # the marker, as soon as it finished
            reported.add(spec.run_id)
            return r

        for r in run_all([f.run_spec() for f in flights], runs_dir, self.jobs, go):
            if r.spec.run_id not in reported:  # run_all's "runner error: ..." results
                done(by_id[r.spec.run_id], r, math.nan)
        return _children_cpu_s() - cpu0


#: suffixes of a flight's text files whose paths the caller maps onto its own DIR
TEXT_SUFFIXES = (".json", ".log", ".stdout", ".stderr", ".md", ".txt")


def code_root() -> Path:
    """The directory this process imports the project from (the parent of ``sitl/``)."""
    return Path(__file__).resolve().parents[2]


@contextmanager
def _flight_imports_this_code() -> Iterator[None]:
    """For a flight's ``sitl run`` subprocess: ``PYTHONPATH`` starting with
    :func:`code_root`, so the flight runs the code its Ray task imported (Ray puts the
    driver's directory on a worker's ``sys.path``; a subprocess would otherwise import
    whatever copy of the project the worker's environment has installed)."""
    old = os.environ.get("PYTHONPATH")
    root = str(code_root())
    os.environ["PYTHONPATH"] = root + (os.pathsep + old if old else "")
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = old


def where_here() -> dict[str, str]:
    """Where a flight flies: this host's name, and with Ray the node's id and IP."""
    w = {"host": socket.gethostname()}
    try:
        import ray

        if ray.is_initialized():
            w["node_id"] = ray.get_runtime_context().get_node_id()
            w["node_ip"] = ray.util.get_node_ip_address()
    except ImportError:
        pass
    return w


def _ray_task(flight: Flight, fn: FlightFn
              ) -> tuple[dict[str, Any], dict[str, bytes], float, str, dict[str, str]]:
    """One flight on a Ray worker: its inputs written to a temporary directory of the
    worker's, the flight flown there (its ``sitl run`` importing the code this task runs),
    and everything it wrote returned as bytes (the caller writes them into its own DIR),
    with the flight's CPU time [s] (the worker's children), the worker's run directory (the
    caller maps paths under it onto its own) and where it flew (:func:`where_here`)."""
    with tempfile.TemporaryDirectory(prefix="sweep-") as tmp:
        t = Path(tmp)
        (t / "inputs").mkdir()
        sc = t / "inputs" / Path(flight.scenario_file).name
        sc.write_text(json.dumps(flight.scenario, indent=2) + "\n")
        pf = None
        if flight.params_file:
            pf = t / "inputs" / Path(flight.params_file).name
            pf.write_text(json.dumps(flight.params, sort_keys=True) + "\n")
        cpu0 = _children_cpu_s()
        with _flight_imports_this_code():
            r = fn(flight.run_spec(str(sc), str(pf) if pf else None), t / "runs")
        cpu = _children_cpu_s() - cpu0
        out = t / "runs" / flight.run_id
        files = {str(p.relative_to(out)): p.read_bytes()
                 for p in sorted(out.rglob("*")) if p.is_file()} if out.is_dir() else {}
        return result_doc(r), files, cpu, str(out), where_here()


def _moved(x: Any, old: str, new: str) -> Any:
    """``x`` (a JSON document) with every string path under ``old`` moved under ``new``."""
    if isinstance(x, dict):
        return {k: _moved(v, old, new) for k, v in x.items()}
    if isinstance(x, list):
        return [_moved(v, old, new) for v in x]
    if isinstance(x, str) and (x == old or x.startswith(old + "/")):
        return new + x[len(old):]
    return x


class RayExecutor:
    """One Ray task per flight (``num_cpus`` = the flight's CPU need), on the cluster at
    ``address`` (``auto``: the running one; ``local``: a new one in this process). Each task
    flies in a temporary directory of its worker and returns the files; they are written to
    the caller's ``DIR/runs/<id>``, so the result does not depend on where it flew. A task
    lost with its node is a runner error (no marker): the rerun flies it."""

    def __init__(self, address: str = "auto", cpus_per_flight: float = CPUS_PER_FLIGHT,
                 max_retries: int = 0, init: bool = True) -> None:
        import ray

        self.ray = ray
        if init and not ray.is_initialized():
            ray.init(address=None if address == "local" else address,
                     include_dashboard=False, log_to_driver=False,
                     configure_logging=False)
        self.cpus_per_flight = float(cpus_per_flight)
        self.max_retries = int(max_retries)
        self.cores = float(ray.cluster_resources().get("CPU", 0.0))
        #: where each flight flew (run id -> :func:`where_here` of its task)
        self.where: dict[str, dict[str, str]] = {}

    def run(self, flights: Sequence[Flight], fn: FlightFn, runs_dir: Path, done: Done,
            stop: threading.Event) -> float:
        ray = self.ray
        task = ray.remote(_ray_task).options(num_cpus=self.cpus_per_flight,
                                             max_retries=self.max_retries)
        fn_ref = ray.put(fn)
        pending = {task.remote(f, fn_ref): f for f in flights}
        cpu = 0.0
        while pending:
            if stop.is_set():
                for ref in pending:
                    ray.cancel(ref, force=True)
                for f in pending.values():
                    done(f, _error(f, runs_dir, "the sweep was stopped"), math.nan)
                break
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            for ref in ready:
                f = pending.pop(ref)
                try:
                    doc, files, c, theirs, where = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - a lost task is one flight's error
                    done(f, _error(f, runs_dir, f"Ray task failed: {type(exc).__name__}: "
                                   f"{str(exc).splitlines()[0][:300] if str(exc) else ''}"),
                         math.nan)
                    continue
                rd = runs_dir / f.run_id
                rd.mkdir(parents=True, exist_ok=True)
                # the flight wrote the worker's paths (report.json's tlog, its logs): they
                # name the caller's copies, as a local flight's do
                old, new = theirs.encode(), str(rd).encode()
                for rel, data in files.items():
                    (rd / rel).parent.mkdir(parents=True, exist_ok=True)
                    if rel.endswith(TEXT_SUFFIXES):
                        data = data.replace(old, new)
                    (rd / rel).write_bytes(data)
                cpu += c
                self.where[f.run_id] = where
                done(f, result_from(_moved(doc, theirs, str(rd)), f.run_spec(), str(rd)), c,
                     where)
        return cpu


def _error(f: Flight, runs_dir: Path, why: str) -> RunResult:
    return RunResult(f.run_spec(), "failed", f"{RUNNER_ERROR}: {why}", 0.0,
                     str(runs_dir / f.run_id))


# --------------------------------------------------------------------------- the sweep
Progress = Callable[[Outcome, int, int], None]


def run_sweep(flights: Sequence[Flight], out: Path, executor: Executor | None = None,
              flight_fn: FlightFn | None = None, progress: Progress | None = None,
              stop: threading.Event | None = None, rerun_failed: bool = False) -> SweepState:
    """Fly the flights of a sweep into ``out/runs``, skipping those already finished
    (their marker holds their spec hash; with ``rerun_failed`` only the ok ones are kept).
    A flight's marker is written the moment it finished, so an interrupted sweep loses no
    finished flight. ``stop`` (an event) ends the sweep early: the flights not finished get
    no marker and a rerun flies them."""
    runs_dir = (out / "runs").resolve()
    runs_dir.mkdir(parents=True, exist_ok=True)
    ex: Executor = executor if executor is not None else LocalExecutor()
    fn: FlightFn = flight_fn if flight_fn is not None else real_flight()
    ev = stop if stop is not None else threading.Event()
    outcomes: dict[str, Outcome] = {}
    todo: list[Flight] = []
    for f in flights:
        prev = read_marker(runs_dir / f.run_id, f, dry_ok=fn is dry_run_flight)
        if prev is not None and (prev[0].ok or not rerun_failed):
            outcomes[f.run_id] = Outcome(f, prev[0], True, True, prev[1])
        else:
            (runs_dir / f.run_id / MARKER).unlink(missing_ok=True)
            todo.append(f)
    lock = threading.Lock()
    flown: list[str] = []
    count = [len(outcomes)]

    def done(f: Flight, r: RunResult, cpu_s: float, where: dict[str, str] | None = None
             ) -> None:
        finished = r.status in FINISHED and not r.reason.startswith(RUNNER_ERROR) \
            and not ev.is_set()
        if finished:
            write_marker(runs_dir / f.run_id, f, r, cpu_s, where)
        with lock:
            outcomes[f.run_id] = Outcome(f, r, finished, False, cpu_s)
            if finished:
                flown.append(f.run_id)
            count[0] += 1
            k = count[0]
        if progress is not None:
            progress(outcomes[f.run_id], k, len(flights))

    if progress is not None:
        for o in list(outcomes.values()):
            progress(o, 0, len(flights))
    t0 = time.monotonic()
    cpu = ex.run(todo, fn, runs_dir, done, ev) if todo else 0.0
    wall = time.monotonic() - t0
    for f in todo:  # a flight the executor never reported (stopped before it started)
        outcomes.setdefault(f.run_id, Outcome(f, _error(f, runs_dir, "not flown"), False))
    res = [outcomes[f.run_id] for f in flights]
    for o in res:  # a flight stopped by the interrupt: its failure is not its result
        if not o.done and not o.result.reason.startswith(RUNNER_ERROR):
            o.result = replace(o.result, status="failed",
                               reason=f"{RUNNER_ERROR}: interrupted ({o.result.reason})")
    return SweepState(res, wall, cpu, ex.cores, ev.is_set(), flown)


def iter_done(state: SweepState) -> Iterator[Outcome]:
    """The outcomes that have a marker (the sweep's results)."""
    return (o for o in state.outcomes if o.done)


__all__ = ["CPUS_PER_FLIGHT", "FINISHED", "MARKER", "RUNNER_ERROR", "Executor", "FlightFn",
           "LocalExecutor", "Outcome", "RayExecutor", "Runner", "SweepState",
           "dry_run_flight", "iter_done", "read_marker", "real_flight", "result_doc",
           "result_from", "run_sweep", "stop_children", "where_here", "write_marker"]
