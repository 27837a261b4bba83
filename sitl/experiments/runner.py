"""Running the flights of ``sitl experiments``: each :class:`~.planning.RunSpec`
as one ``sitl run --isolated`` subprocess (:func:`fly`), ``jobs`` at a time
(:func:`run_all`), classified into a :class:`RunResult` (:func:`classify`), with the figures
read from the run's own records (:func:`run_extras`)."""

from __future__ import annotations

import hashlib
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs_cli.metrics import scale_convergence, scale_rms_error_pct, time_in_s, window_mask
from sitl.experiments.planning import FIG7_SCALE_BAND, RunSpec
from wire.vio import VS_QUAL_CODES

RUN_TIMEOUT_S = 900.0
#: resident memory of one camera flight's processes (sim ~540 MB with JSBSim and the world,
#: companion ~180, launcher ~120, autopilot ~55; measured on the realistic world) [bytes],
#: rounded up: the default lanes never ask for more memory than the machine has
FLIGHT_MEMORY_BYTES = 1 << 30


def default_jobs(cores: int | None = None, memory_bytes: int | None = None) -> int:
    """Flights at a time by default: one more than the cores this process may use, at most
    one per ``FLIGHT_MEMORY_BYTES`` of the machine's memory, at least 1. A lockstep flight's
    processes take turns (the sim waits for the autopilot, the autopilot for the sim), so
    one flight keeps about 0.7 of a core busy: on a 2-core machine 2 realistic-world hovers
    at a time kept 1.45 cores busy (``ps``) and 3 left the cores 8.5 % idle (``/proc/stat``
    over 15 s)."""
    if cores is None:
        try:
            cores = len(os.sched_getaffinity(0))
        except (AttributeError, OSError):
            cores = os.cpu_count() or 1
    if memory_bytes is None:
        try:
            memory_bytes = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            memory_bytes = 0
    by_memory = memory_bytes // FLIGHT_MEMORY_BYTES if memory_bytes > 0 else cores + 1
    return max(1, min(cores + 1, int(by_memory)))


#: ``--jobs`` help of the commands that fly flights side by side
JOBS_HELP = ("flights at a time on this machine (a lockstep flight keeps about 0.7 of a core "
             "busy; default: the cores + 1, at most one per GiB of memory: "
             f"{default_jobs()} here)")


#: a finished flight's record in its run dir: the spec's hash and its result (a rerun into
#: the same DIR takes it instead of flying again)
DONE_MARKER = "experiments_done.json"
#: a launcher's exit after SIGINT / SIGTERM (its own 128 + signal)
STOPPED_EXIT_CODES = (130, 143)
MAV_CMD_NAV_LAND = 21
MAX_LOST_FRACTION = 0.1  # tracking lost longer than this share of the hover: not counted

Runner = Callable[["RunSpec", Path], "RunResult"]


@dataclass(frozen=True)
class RunResult:
    """The outcome of one flight. ``status``: ``ok``, ``crashed`` (the report says so),
    ``failed`` (no report, the launcher's error, no VSLAM, a failsafe landing) or
    ``timeout``; ``reason`` says why when not ok; ``wall_s`` [s]; ``report``: the launcher's
    report.json (None without one); ``notes``: warnings that do not fail the run."""

    spec: RunSpec
    status: str
    reason: str
    wall_s: float
    out_dir: str
    report: dict[str, Any] | None = None
    notes: tuple[str, ...] = ()
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """True when the flight's numbers count."""
        return self.status == "ok"


# --------------------------------------------------------------------------- one flight
def classify(returncode: int | None, report: dict[str, Any] | None, stderr: str,
             timed_out: bool, timeout_s: float = RUN_TIMEOUT_S,
             lost_in_hover_s: float | None = None) -> tuple[str, str, tuple[str, ...]]:
    """``(status, reason, notes)`` of a finished ``sitl run`` (see :class:`RunResult`); a
    camera flight must have initialised its VSLAM, a mocap flight (``vision: mocap`` in the
    report) has none.
    ``lost_in_hover_s``: how long tracking was lost inside the hover phase [s] (from the
    companion's record); without it the report's ``vslam.lost_s`` (from the map to the end,
    the landing included) is used."""
    if timed_out:
        return "timeout", f"no result within {timeout_s:.0f} s (stopped)", ()
    if returncode != 0 or report is None:
        lines = [ln.strip() for ln in stderr.splitlines() if ln.strip()]
        err = next((i for i, ln in enumerate(lines) if ln.startswith("sitl: error:")), None)
        why = lines[err] if err is not None else " / ".join(lines[-3:])
        if err is not None and lines[-1] != lines[err]:
            why += f" ... {lines[-1]}"  # a child's traceback ends with its exception
        return "failed", f"sitl run exit {returncode}: {why[:400] or 'no output'}", ()
    notes: list[str] = []
    vs = report.get("vslam") or {}
    hover = report.get("hover_phase_s") or [math.nan, math.nan]
    span = float(hover[1]) - float(hover[0])
    lost = (float(lost_in_hover_s) if lost_in_hover_s is not None
            else float(vs.get("lost_s", 0.0) or 0.0))
    if lost > 0.0:
        notes.append(f"tracking lost {lost:.1f} s" + (" of the hover" if lost_in_hover_s
                                                       is not None else ""))
    if report.get("crashed"):
        extra = (f"; vision: {vs.get('vision_sent', 0)} estimates, tracking lost {lost:.1f} s"
                 if vs else "")
        return "crashed", f"{report.get('crash_reason', 'crashed')}{extra}", tuple(notes)
    scale = report.get("scale") or {}
    camera = report.get("vision", "camera") == "camera"  # mocap flights have no VSLAM
    if camera and not math.isfinite(float(scale.get("initialised_at_s", math.nan))):
        return "failed", "VSLAM never initialised (no map, no vision position)", ()
    stop = str(report.get("stop_reason", ""))
    landed_cmd = any(c.get("command") == MAV_CMD_NAV_LAND and c.get("result") == 0
                     for c in report.get("commands") or [])
    if stop == "time limit reached" and landed_cmd:
        # the hover was flown to its end and the land command accepted: the hover figures
        # stand; the landing is not part of any measurement
        notes.append("did not land and disarm within the time limit after the land command")
    elif not stop.endswith("landed and disarmed"):
        return "failed", (f"did not end in a normal landing: {stop or 'no stop reason'}"
                          + "".join(f"; {n}" for n in notes)), tuple(notes)
    if span > 0 and lost > MAX_LOST_FRACTION * span:
        return "failed", (f"tracking lost {lost:.1f} s of the {span:.0f} s hover: not a "
                          "vision hover"), tuple(notes)
    return "ok", "", tuple(notes)


def fly(spec: RunSpec, runs_dir: Path, timeout_s: float = RUN_TIMEOUT_S) -> RunResult:
    """Fly ``spec`` as a ``sitl run`` subprocess into ``runs_dir/<run_id>``."""
    out = runs_dir / spec.run_id
    out.mkdir(parents=True, exist_ok=True)
    for stale in ("report.json",):
        (out / stale).unlink(missing_ok=True)
    argv = [sys.executable, "-m", "sitl.launcher", *spec.argv(out)]
    t0 = time.monotonic()
    timed_out = False
    with open(out / "sitl.stdout", "wb") as so, open(out / "sitl.stderr", "wb") as se:
        proc = subprocess.Popen(argv, stdout=so, stderr=se)  # in our working directory
        try:
            rc: int | None = proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            timed_out = True
            proc.terminate()  # the launcher stops every process it started
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            rc = proc.returncode
        except BaseException:
            proc.terminate()
            proc.wait(30)
            raise
    wall = time.monotonic() - t0
    rp = out / "report.json"
    report = None
    if rp.exists():
        try:
            report = json.loads(rp.read_text())
        except json.JSONDecodeError:
            report = None
    stderr = (out / "sitl.stderr").read_text(errors="replace")
    extra = run_extras(out, report) if report is not None else {}
    status, reason, notes = classify(rc, report, stderr, timed_out, timeout_s,
                                     extra.get("lost_in_hover_s"))
    if not timed_out and rc is not None and (rc in STOPPED_EXIT_CODES or rc < 0):
        # stopped by a signal (the experiments run's Ctrl-C or kill reaches its flights
        # too): not the flight's result, so no marker is written for it (run_all)
        extra = {**extra, "interrupted": True}
    if reason.startswith("VSLAM never initialised"):
        reason += _vslam_init_detail(out / "companion.log")
    return RunResult(spec, status, reason, wall, str(out), report, notes, extra)


def _vslam_init_detail(log: Path) -> str:
    """The companion's last word on the VSLAM init (its log), as a reason's tail."""
    try:
        lines = log.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    said = [ln.split(" INFO ", 1)[-1] for ln in lines
            if "VSLAM init" in ln and ("fail" in ln or "not " in ln)]
    if not said:
        return ""
    n = sum("fail" in ln for ln in said)
    return f"; the companion: {said[-1]}" + (f" ({n} attempts)" if n > 1 else "")


def read_record(path: Path) -> dict[str, np.ndarray] | None:
    """The companion's per-frame record (``companion.npz``) as columns, None without one."""
    if not path.exists():
        return None
    z = np.load(path)
    cols = [str(c) for c in z["columns"]]
    d = z["data"]
    if d.size == 0:
        return None
    return {c: d[:, i] for i, c in enumerate(cols)}


def read_truth(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """The sim's truth: time [s] (N,) and NED position [m] (N, 3); None without one."""
    if not path.exists():
        return None
    d = np.load(path)["data"]
    return d[:, 0], d[:, 1:4]


def scale_track(rec: dict[str, np.ndarray], lam_true: float, hover_end_s: float,
                band: float = FIG7_SCALE_BAND) -> dict[str, float]:
    """From a record: the scale's RMS relative error [%] from the map (the first tracking
    frame) to ``hover_end_s`` [s] (:func:`gcs_cli.metrics.scale_rms_error_pct`), and the
    time from the map after which the error stays within ``band`` until ``hover_end_s``
    [s] (:func:`gcs_cli.metrics.scale_convergence` with ``band``; NaN if it never does).
    ``lam_true``: the report's true scale [map units / m]; NaN figures without a map or a
    positive true scale."""
    t = rec["time_usec"] * 1e-6
    tracking = rec["vs_state"] == 2
    if not tracking.any() or not (lam_true > 0):
        return {"rms_error_pct": math.nan, "within_band_after_s": math.nan}
    t_map = float(t[tracking][0])
    after, _ = scale_convergence(t, rec["scale"], lam_true, t_map, hover_end_s, band=band)
    return {"rms_error_pct": scale_rms_error_pct(rec["scale"], lam_true,
                                                 window_mask(t, t_map, hover_end_s)),
            "within_band_after_s": after}


def run_extras(out: Path, report: dict[str, Any]) -> dict[str, Any]:
    """Figures the report does not carry, from the run's records: the scale's RMS error
    and 5 % convergence time (:func:`scale_track`), and how long tracking was lost inside
    the hover phase [s] (:func:`gcs_cli.metrics.time_in_s`; the report's ``vslam.lost_s``
    counts from the map instead)."""
    rec = read_record(out / "companion.npz")
    lam = float((report.get("scale") or {}).get("true", math.nan))
    h0, end = (float(x) for x in (report.get("hover_phase_s") or [math.nan, math.nan]))
    if rec is None:
        return {}
    t = rec["time_usec"] * 1e-6
    return {"scale": scale_track(rec, lam, end),
            "lost_in_hover_s": time_in_s(t, rec["vs_qual"] == VS_QUAL_CODES["lost"],
                                         window_mask(t, h0, end))}


def _plain(x: Any) -> Any:
    """``x`` with numpy scalars and arrays as Python, NaN kept (a marker is read back by
    Python's json, and a figure's NaN must stay a NaN)."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, np.generic):
        return x.item()
    return x


def result_doc(r: RunResult) -> dict[str, Any]:
    """A :class:`RunResult` as JSON (the spec left out: the flight says it)."""
    return {"status": r.status, "reason": r.reason, "wall_s": r.wall_s,
            "out_dir": r.out_dir, "report": _plain(r.report), "notes": list(r.notes),
            "extra": _plain(r.extra)}


def result_from(doc: dict[str, Any], spec: RunSpec, out_dir: str | None = None) -> RunResult:
    """The :class:`RunResult` of ``spec`` that :func:`result_doc` wrote."""
    return RunResult(spec, str(doc["status"]), str(doc["reason"]), float(doc["wall_s"]),
                     out_dir or str(doc["out_dir"]), doc.get("report"),
                     tuple(doc.get("notes") or ()), dict(doc.get("extra") or {}))


def _file_digest(path: str | None) -> str:
    if not path:
        return ""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return "missing"


def spec_hash(spec: RunSpec) -> str:
    """What makes ``spec``'s flight: its fields, and the contents of the scenario and
    parameter files it names (``sitl experiments`` writes them into DIR each run; a
    changed one is a new flight)."""
    doc = {"run_id": spec.run_id, "group": spec.group, "label": spec.label,
           "seed": spec.seed, "env": spec.env, "companion_args": list(spec.companion_args),
           "run_args": list(spec.run_args), "scenario": _file_digest(spec.scenario),
           "params": _file_digest(spec.params_file)}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def write_done(run_dir: Path, r: RunResult) -> None:
    """``run_dir/experiments_done.json`` for the finished ``r``: written to a temporary
    name and renamed, so that a marker is whole or absent."""
    run_dir.mkdir(parents=True, exist_ok=True)
    tmp = run_dir / f".{DONE_MARKER}.tmp"
    tmp.write_text(json.dumps({"hash": spec_hash(r.spec), "result": result_doc(r)},
                              indent=1) + "\n")
    os.replace(tmp, run_dir / DONE_MARKER)


def read_done(run_dir: Path, spec: RunSpec) -> RunResult | None:
    """The result a finished flight of ``spec`` left in ``run_dir``; None when there is
    none, or it was written for another spec (then the flight is flown again)."""
    try:
        doc = json.loads((run_dir / DONE_MARKER).read_text())
        if doc.get("hash") != spec_hash(spec):
            return None
        return result_from(doc["result"], spec, str(run_dir))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def run_all(specs: Sequence[RunSpec], runs_dir: Path, jobs: int = 2,
            runner: Runner | None = None,
            progress: Callable[[RunResult, int, int], None] | None = None,
            resume: bool = False) -> list[RunResult]:
    """Fly every spec, ``jobs`` at a time (longest first); results in ``specs`` order.

    ``resume``: a spec whose run dir holds its finished result (:func:`read_done`, written
    by :func:`write_done` after each flight that ran; not after a runner error, nor for a
    flight a signal stopped) is not flown again; its result is taken from there and
    reported to ``progress`` at once."""
    go: Runner = runner if runner is not None else fly
    order = sorted(range(len(specs)), key=lambda i: (specs[i].env != "outdoor",
                                                       specs[i].group != "fig10", i))
    results: dict[int, RunResult] = {}
    done = 0
    if resume:
        for i in order:
            prev = read_done(runs_dir / specs[i].run_id, specs[i])
            if prev is not None:
                prev.extra["resumed"] = True
                results[i] = prev
                done += 1
                if progress is not None:
                    progress(prev, done, len(specs))
    todo = [i for i in order if i not in results]

    def one(i: int) -> tuple[int, RunResult]:
        try:
            r = go(specs[i], runs_dir)
        except Exception as exc:  # noqa: BLE001 - one broken run must not end the others
            return i, RunResult(specs[i], "failed", f"runner error: {exc!r}", 0.0,
                                str(runs_dir / specs[i].run_id))
        if not r.extra.get("interrupted"):
            write_done(runs_dir / specs[i].run_id, r)
        return i, r

    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        for i, res in pool.map(one, todo):
            results[i] = res
            done += 1
            if progress is not None:
                progress(res, done, len(specs))
    return [results[i] for i in range(len(specs))]
