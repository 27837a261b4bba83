"""``sitl experiments``: the paper's evaluation (Sec. V) regenerated in SITL with one command.

``sitl experiments --out DIR [--seeds N] [--quick]`` flies, with fixed seeds and the
camera (``sitl run --vision camera``: the rendered camera, the companion's VSLAM and scale
EKF, the autopilot's observer), the runs behind:

- Table I: hover RMS per axis indoor (``scenarios/hover_indoor.json``, 1.4 m) and outdoor
  (``scenarios/hover_outdoor.json``, 3.3 m, wind and gusts), mean and spread over the seeds,
  beside the paper's values;
- Fig. 6: the reference model's response to a position step (pure: eq. 15 with the
  autopilot's default parameters and a 4 m/s^2 acceleration limit, no flight);
- Fig. 7: the scale filter started at different heights (the indoor hover taken off to
  1.0, 1.4 and 2.0 m): height, scale against the truth, pressure bias, convergence time;
- Fig. 10: y pushes, a held pull and z pushes (``push_y``, ``pull_hold``, ``push_z``): peak
  deviation, settling time and overshoot;
- the Table I hovers again with the fusion switched off (autopilot ``OBS_FUSION = 0``: the
  controller flies on the last vision position held and its finite difference) and with the
  scale from the plain height ratio (companion ``--scale-mode ratio``).

Each flight is one ``sitl run --isolated`` subprocess (about 1.5 cores each); at most
``--jobs`` (default 2) run at a time. A run that fails, crashes or times out is reported as
such with its reason and left out of the means, never dropped silently. Writes
``DIR/results.md``, ``DIR/results.json``, the figures ``DIR/*.png`` and, per flight,
``DIR/runs/<id>/`` (the launcher's report.json, tlog, truth and companion records, logs).

The pure parts (the plan, the Fig. 6 response, the aggregation and the tables) take no
flights and are tested on their own; :func:`run_experiments` is the CLI's entry.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs_cli.metrics import scale_convergence, scale_rms_error_pct, time_in_s, window_mask
from sim.airframe import resolve_data_file
from wire.vio import VS_QUAL_CODES

# The source checkout, when this runs from one: commands in results.md are shown relative to
# it and the commit is read from it. No data is read through it: the scenarios are found by
# sim.airframe.resolve_data_file (the working directory, then the packaged copies).
REPO = Path(__file__).resolve().parents[1]
SCENARIOS = {
    "indoor": "scenarios/hover_indoor.json",
    "outdoor": "scenarios/hover_outdoor.json",
    "push_y": "scenarios/push_y.json",
    "pull_hold": "scenarios/pull_hold.json",
    "push_z": "scenarios/push_z.json",
}
#: Table I of the paper: RMS [m] while hovering, and the height [m].
PAPER_TABLE1: dict[str, dict[str, float]] = {
    "indoor": {"xy": 0.069, "z": 0.009, "height_m": 1.4},
    "outdoor": {"xy": 0.44, "z": 0.11, "height_m": 3.3},
}
PAPER_SCALE_CONVERGENCE_S = 1.0  # Sec. V: "the filter converges after approximately 1 s"
PAPER_Z_DEFLECTION_M = 0.20  # Sec. V: z pushes deflected the vehicle by less than 20 cm
FIG7_HEIGHTS_M = (1.0, 1.4, 2.0)
FIG7_HOVER_S = 12.0  # the scale filter's story is told in the first seconds after the init
FIG6_STEP_M = 6.0
FIG6_ACC_MAX_MPS2 = 4.0
GROUPS = ("table1", "fig6", "fig7", "fig10", "fusion_off", "ratio_scale")
RUN_TIMEOUT_S = 900.0
QUICK_HOVER_S = 8.0
QUICK_EVENT_AT_S = 3.0
QUICK_RECOVERY_S = 7.0
MAV_CMD_NAV_LAND = 21
COMPARISON_LAND_TIMEOUT_S = 15.0  # the scenarios' default is 30 s
MAX_LOST_FRACTION = 0.1  # tracking lost longer than this share of the hover: not counted
FIG7_SCALE_BAND = 0.05  # Fig. 7's own convergence band (the report's converged_after_s uses 2 %)
SCALE_CONVERGED_WITHIN_S = 2.0  # Table I's bar: within 2 % this soon after the map [s]

Runner = Callable[["RunSpec", Path], "RunResult"]


# --------------------------------------------------------------------------- the plan
@dataclass(frozen=True)
class RunSpec:
    """One camera flight: its id (``DIR/runs/<run_id>``), experiment group, label within the
    group (``indoor``, ``1.0 m``, ``push_y``), scenario file, seed, and the switches."""

    run_id: str
    group: str
    label: str
    scenario: str
    seed: int
    params_file: str | None = None
    companion_args: tuple[str, ...] = ()
    env: str = ""  # "indoor"/"outdoor" for Table I and the comparison rows

    def argv(self, out_dir: Path) -> list[str]:
        """The ``sitl run`` arguments that fly this run into ``out_dir``."""
        a = ["run", "--scenario", self.scenario, "--vision", "camera", "--seed",
             str(self.seed), "--isolated", "--out", str(out_dir)]
        if self.params_file:
            a += ["--params", self.params_file]
        a += [f"--companion-arg={c}" for c in self.companion_args]
        return a

    def command(self, out_dir: Path) -> str:
        """The shell command that reproduces this run (from the repository root)."""
        return "sitl " + " ".join(shlex.quote(_rel(x)) for x in self.argv(out_dir))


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


def _rel(p: str | Path) -> str:
    """``p`` relative to the repository when inside it (commands are run from there)."""
    s = str(p)
    if not Path(s).is_absolute():
        return s
    try:
        return str(Path(s).relative_to(REPO))
    except ValueError:
        return s


def _load_json(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text())  # type: ignore[no-any-return]


def scenario_ref(ref: str) -> str:
    """The scenario file ``ref`` names (``scenarios/hover_indoor.json``) as the flights are
    given it: ``ref`` itself when the working directory holds it (the repository root),
    else the path :func:`sim.airframe.resolve_data_file` finds (the packaged copy)."""
    return ref if Path(ref).is_file() else str(resolve_data_file(ref))


def _write_scenario(base: str, out: Path, name: str, **changes: Any) -> str:
    """A copy of scenario ``base`` (repo-relative or absolute) with ``changes``, as
    ``out/<name>.json``."""
    d = _load_json(resolve_data_file(base))
    d.update(changes)
    d["name"] = name
    d["description"] = (d.get("description", "") + f" [sitl experiments: {name}]").strip()
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.json"
    path.write_text(json.dumps(d, indent=2) + "\n")
    return str(path.resolve())


def _quick_disturbance(base: str, out: Path, name: str) -> str:
    """The scenario's first force disturbance only, early in a short hover (``--quick``)."""
    d = _load_json(resolve_data_file(base))
    ev = dict(d["timeline"][0])
    ev["t_s"] = QUICK_EVENT_AT_S
    return _write_scenario(base, out, name, timeline=[ev],
                           hover_s=QUICK_EVENT_AT_S + float(ev.get("duration_s", 0.0))
                           + QUICK_RECOVERY_S)


def plan(out: Path, seeds: int = 3, quick: bool = False,
         groups: Sequence[str] = GROUPS) -> list[RunSpec]:
    """The flights of an experiments run into ``out`` (scenario and parameter files that
    the runs need are written under ``out``). ``seeds``: seeds 1..N for Table I and the
    comparison rows; Fig. 7 and Fig. 10 fly seed 1. ``quick``: one seed, short hovers, the
    first disturbance of each Fig. 10 scenario only, comparison rows indoor only."""
    out = out.resolve()
    sc_dir, par_dir = out / "scenarios", out / "params"
    n = 1 if quick else max(1, int(seeds))
    hover: dict[str, str] = {}
    for env in ("indoor", "outdoor"):
        hover[env] = (_write_scenario(SCENARIOS[env], sc_dir, f"quick_hover_{env}",
                                      hover_s=QUICK_HOVER_S) if quick
                      else scenario_ref(SCENARIOS[env]))
    # the comparison rows fly the same hovers; their landings (not measured) get a shorter
    # window, since a naive system may never land and the sim would run on to the limit
    cmp_hover = {env: _write_scenario(hover[env], sc_dir, f"cmp_hover_{env}",
                                      land_timeout_s=COMPARISON_LAND_TIMEOUT_S)
                 for env in ("indoor", "outdoor")
                 if "fusion_off" in groups or "ratio_scale" in groups}
    runs: list[RunSpec] = []
    envs = ("indoor",) if quick else ("indoor", "outdoor")
    if "table1" in groups:
        runs += [RunSpec(f"table1-{env}-s{s}", "table1", env, hover[env], s, env=env)
                 for env in ("indoor", "outdoor") for s in range(1, n + 1)]
    if "fusion_off" in groups:
        par_dir.mkdir(parents=True, exist_ok=True)
        pf = par_dir / "fusion_off.json"
        pf.write_text(json.dumps({"OBS_FUSION": 0}) + "\n")
        runs += [RunSpec(f"fusion_off-{env}-s{s}", "fusion_off", env, cmp_hover[env], s,
                         params_file=str(pf), env=env)
                 for env in envs for s in range(1, n + 1)]
    if "ratio_scale" in groups:
        runs += [RunSpec(f"ratio_scale-{env}-s{s}", "ratio_scale", env, cmp_hover[env], s,
                         companion_args=("--scale-mode=ratio",), env=env)
                 for env in envs for s in range(1, n + 1)]
    if "fig7" in groups:
        hs = QUICK_HOVER_S if quick else FIG7_HOVER_S
        for h in FIG7_HEIGHTS_M:
            cm = int(round(h * 100))
            sc = _write_scenario(SCENARIOS["indoor"], sc_dir, f"fig7_h{cm}cm",
                                 takeoff_alt_m=h, hover_s=hs)
            runs.append(RunSpec(f"fig7-h{cm}cm-s1", "fig7", f"{h:.1f} m", sc, 1))
    if "fig10" in groups:
        for name in ("push_y", "pull_hold", "push_z"):
            sc = (_quick_disturbance(SCENARIOS[name], sc_dir, f"quick_{name}") if quick
                  else scenario_ref(SCENARIOS[name]))
            runs.append(RunSpec(f"fig10-{name}-s1", "fig10", name, sc, 1))
    return runs


# --------------------------------------------------------------------------- one flight
def classify(returncode: int | None, report: dict[str, Any] | None, stderr: str,
             timed_out: bool, timeout_s: float = RUN_TIMEOUT_S,
             lost_in_hover_s: float | None = None) -> tuple[str, str, tuple[str, ...]]:
    """``(status, reason, notes)`` of a finished ``sitl run`` (see :class:`RunResult`).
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
    if not math.isfinite(float(scale.get("initialised_at_s", math.nan))):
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


def run_all(specs: Sequence[RunSpec], runs_dir: Path, jobs: int = 2,
            runner: Runner | None = None,
            progress: Callable[[RunResult, int, int], None] | None = None) -> list[RunResult]:
    """Fly every spec, ``jobs`` at a time (longest first); results in ``specs`` order."""
    go: Runner = runner if runner is not None else fly
    order = sorted(range(len(specs)), key=lambda i: (specs[i].env != "outdoor",
                                                       specs[i].group != "fig10", i))
    results: dict[int, RunResult] = {}
    done = 0

    def one(i: int) -> tuple[int, RunResult]:
        try:
            return i, go(specs[i], runs_dir)
        except Exception as exc:  # noqa: BLE001 - one broken run must not end the others
            return i, RunResult(specs[i], "failed", f"runner error: {exc!r}", 0.0,
                                str(runs_dir / specs[i].run_id))

    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        for i, res in pool.map(one, order):
            results[i] = res
            done += 1
            if progress is not None:
                progress(res, done, len(specs))
    return [results[i] for i in range(len(specs))]


# --------------------------------------------------------------------------- Fig. 6 (pure)
def reference_step(step_m: float = FIG6_STEP_M, acc_max_mps2: float = FIG6_ACC_MAX_MPS2,
                   t_step_s: float = 0.5, t_end_s: float = 6.0, dt_s: float = 0.001
                   ) -> dict[str, Any]:
    """Fig. 6: the autopilot's reference model (eq. 15, default parameters, the horizontal
    acceleration limit set to ``acc_max_mps2``) after a position step of ``step_m`` [m] along
    x at ``t_step_s`` [s], sampled every ``dt_s`` up to ``t_end_s``. Returns the time [s],
    position [m], velocity [m/s] and acceleration [m/s^2] along x (arrays, N) and the
    figures: peak acceleration and velocity, overshoot past the command, when the
    acceleration first turns negative and when 95 % / 99 % of the step is reached (after the
    step [s])."""
    from autopilot_shim.flight import reference_params
    from autopilot_shim.params import ParamStore
    from autopilot_shim.reference_model import ReferenceModel

    params = reference_params(ParamStore({"MPC_ACC_HOR_MAX": acc_max_mps2}))
    rm = ReferenceModel(params)
    rm.reset((0.0, 0.0, 0.0))
    n = int(round(t_end_s / dt_s))
    t = np.arange(1, n + 1) * dt_s
    p, v, a = np.zeros(n), np.zeros(n), np.zeros(n)
    for k in range(n):
        cmd = step_m if t[k] > t_step_s else 0.0
        st = rm.update(dt_s, (cmd, 0.0, 0.0))
        p[k], v[k], a[k] = st.pos_ned_m[0], st.vel_ned_mps[0], st.acc_ned_mps2[0]
    after = t > t_step_s

    def first(mask: np.ndarray) -> float:
        i = np.flatnonzero(mask & after)
        return float(t[i[0]] - t_step_s) if i.size else math.nan

    return {
        "t_s": t, "pos_m": p, "vel_mps": v, "acc_mps2": a,
        "step_m": step_m, "t_step_s": t_step_s, "acc_limit_mps2": acc_max_mps2,
        "vel_limit_mps": params.vel_max_xy_mps, "omega0_rad_s": params.omega0_rad_s,
        "zeta": params.zeta,
        "peak_acc_mps2": float(np.max(np.abs(a))), "peak_vel_mps": float(np.max(v)),
        "overshoot_m": float(max(0.0, np.max(p) - step_m)),
        "braking_from_s": first(a < -1e-6),
        "t95_s": first(p >= 0.95 * step_m), "t99_s": first(p >= 0.99 * step_m),
        "final_error_m": float(step_m - p[-1]),
    }


# --------------------------------------------------------------------------- aggregation
def stats(values: Iterable[float]) -> dict[str, float]:
    """Mean, sample standard deviation (0 for one value), min, max and count of the finite
    values (NaN figures without any)."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return {"mean": math.nan, "std": math.nan, "min": math.nan, "max": math.nan, "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0,
            "min": float(v.min()), "max": float(v.max()), "n": int(v.size)}


def _rms(r: RunResult, axis: str) -> float:
    h = (r.report or {}).get("hover_rms_m") or {}
    return float(h.get(axis, math.nan))


def _scale_err(r: RunResult) -> float:
    return float(((r.report or {}).get("scale") or {}).get("error_pct", math.nan))


def _scale_conv(r: RunResult) -> float:
    return float(((r.report or {}).get("scale") or {}).get("converged_after_s", math.nan))


def distribution(values: Iterable[float]) -> dict[str, float]:
    """Median, spread (interquartile range) and worst (largest) of the finite values, with
    their count; NaN figures without any."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return {"median": math.nan, "iqr": math.nan, "worst": math.nan, "n": 0}
    q1, q3 = np.percentile(v, [25, 75])
    return {"median": float(np.median(v)), "iqr": float(q3 - q1), "worst": float(v.max()),
            "n": int(v.size)}


def scale_distribution(ok: Sequence[RunResult], n_runs: int) -> dict[str, Any]:
    """The scale over the seeds (issue 12.4's criterion): error at the end of the hover [%],
    time from the map to staying within 2 % [s] (never: infinite), and the share of the
    flights (all of them: one that did not count, or never converged, misses) within 2 %
    within ``SCALE_CONVERGED_WITHIN_S`` of the map."""
    conv = [_scale_conv(r) for r in ok]
    conv_inf = [c if math.isfinite(c) else math.inf for c in conv]
    hits = sum(c <= SCALE_CONVERGED_WITHIN_S for c in conv_inf)
    return {"error_end_pct": distribution(_scale_err(r) for r in ok),
            "converged_2pct_after_s": {**distribution(conv),
                                       "never": sum(not math.isfinite(c) for c in conv)},
            "within_2pct_in_2s": hits, "of": n_runs,
            "share_within_2pct_in_2s": hits / n_runs if n_runs else math.nan,
            "misses": [{"seed": r.spec.seed, "converged_after_s": c,
                        "error_end_pct": _scale_err(r)}
                       for r, c in zip(ok, conv_inf, strict=True)
                       if not c <= SCALE_CONVERGED_WITHIN_S]}


def _scale_rms(r: RunResult) -> float:
    return float((r.extra.get("scale") or {}).get("rms_error_pct", math.nan))


def hover_rows(results: Sequence[RunResult], group: str) -> dict[str, dict[str, Any]]:
    """Per environment: hover RMS statistics over the ok runs of ``group`` (x, y, z, xy [m]),
    the scale errors [%], and the runs that did not count with their reasons."""
    rows: dict[str, dict[str, Any]] = {}
    for env in ("indoor", "outdoor"):
        rs = [r for r in results if r.spec.group == group and r.spec.env == env]
        if not rs:
            continue
        ok = [r for r in rs if r.ok]
        rows[env] = {
            "runs": len(rs), "ok": len(ok),
            "seeds": [r.spec.seed for r in rs],
            **{a: stats(_rms(r, a) for r in ok) for a in ("x", "y", "z", "xy")},
            "scale_error_pct": stats(_scale_err(r) for r in ok),
            "scale_rms_error_pct": stats(_scale_rms(r) for r in ok),
            "xy_distribution": distribution(_rms(r, "xy") for r in ok),
            "scale_distribution": scale_distribution(ok, len(rs)),
            "landing_timed_out": sum(any(n.startswith("did not land") for n in r.notes)
                                     for r in ok),
            "not_counted": [{"run": r.spec.run_id, "seed": r.spec.seed, "status": r.status,
                             "reason": r.reason} for r in rs if not r.ok],
        }
    return rows


def compare(full: dict[str, Any], other: dict[str, Any], axis: str, unit: str = "m"
            ) -> dict[str, Any]:
    """Is ``other`` (a comparison row) measurably worse than ``full`` on ``axis``? Worse
    when its mean is more than 10 % higher and above the full system's by more than twice
    the combined standard error (with one seed each: the 10 % alone), or when it lost
    flights the full system did not."""
    f, o = full[axis], other[axis]
    lost = other["runs"] - other["ok"] > full["runs"] - full["ok"]
    if o["n"] == 0 or f["n"] == 0:
        return {"ratio": math.nan, "worse": lost, "worse_by_value": False, "lost": lost,
                "why": "no flight counted" + ("; more flights lost" if lost else "")}
    ratio = o["mean"] / f["mean"] if f["mean"] > 0 else math.inf
    se = math.sqrt(o["std"] ** 2 / o["n"] + f["std"] ** 2 / f["n"])
    diff = o["mean"] - f["mean"]
    by_value = ratio > 1.1 and diff > 2.0 * se
    why = (f"{o['mean']:.4f} vs {f['mean']:.4f} {unit} ({ratio:.2f}x, difference "
           f"{diff:+.4f} {unit}, 2 SE {2 * se:.4f} {unit})")
    if lost:
        why += f"; {other['runs'] - other['ok']} of {other['runs']} flights did not count"
    return {"ratio": ratio, "worse": bool(by_value or lost), "worse_by_value": bool(by_value),
            "lost": bool(lost), "why": why}


def fig7_rows(results: Sequence[RunResult]) -> list[dict[str, Any]]:
    """Fig. 7 figures per height: scale truth/estimate, errors, convergence, bias."""
    out = []
    for r in results:
        if r.spec.group != "fig7":
            continue
        rep = r.report or {}
        s, b = rep.get("scale") or {}, rep.get("pressure_bias") or {}
        out.append({
            "run": r.spec.run_id, "label": r.spec.label, "seed": r.spec.seed,
            "status": r.status, "reason": r.reason,
            "scale_true": s.get("true", math.nan), "scale_estimate": s.get("estimate", math.nan),
            "error_pct_end": s.get("error_pct", math.nan),
            "error_pct_2s_after_init": s.get("error_pct_2s_after_init", math.nan),
            "converged_2pct_after_s": s.get("converged_after_s", math.nan),
            "within_5pct_after_s": (r.extra.get("scale") or {}).get("within_band_after_s",
                                                                     math.nan),
            "bias_error_m": b.get("error_m", math.nan),
        })
    return out


def fig10_rows(results: Sequence[RunResult]) -> list[dict[str, Any]]:
    """Fig. 10 figures: one row per disturbance of each disturbance run."""
    out = []
    for r in results:
        if r.spec.group != "fig10":
            continue
        dist = (r.report or {}).get("disturbances") or []
        if not dist:
            out.append({"run": r.spec.run_id, "label": r.spec.label, "seed": r.spec.seed,
                        "status": r.status, "reason": r.reason or "no disturbance measured"})
        for d in dist:
            out.append({"run": r.spec.run_id, "label": r.spec.label, "seed": r.spec.seed,
                        "status": r.status, "reason": r.reason, **d})
    return out


def summarise(results: Sequence[RunResult], fig6: dict[str, Any] | None) -> dict[str, Any]:
    """Everything ``results.json`` holds but the metadata."""
    table1 = hover_rows(results, "table1")
    comparison: dict[str, Any] = {}
    for g in ("fusion_off", "ratio_scale"):
        rows = hover_rows(results, g)
        for env, row in rows.items():
            if env in table1:
                row["vs_full"] = {a: compare(table1[env], row, a) for a in ("xy", "z")}
                if g == "ratio_scale":  # the fusion does not touch the scale
                    row["vs_full"]["scale_rms_error_pct"] = compare(
                        table1[env], row, "scale_rms_error_pct", "%")
        comparison[g] = rows
    return {
        "table1": table1,
        "paper_table1": PAPER_TABLE1,
        "comparison": comparison,
        "fig6": {k: v for k, v in (fig6 or {}).items() if not isinstance(v, np.ndarray)},
        "fig7": fig7_rows(results),
        "fig10": fig10_rows(results),
    }


# --------------------------------------------------------------------------- tables
def _f(x: Any, nd: int = 3) -> str:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return "-"
    return f"{v:.{nd}f}" if math.isfinite(v) else "-"


def _ms(s: dict[str, float], nd: int = 3) -> str:
    if s["n"] == 0:
        return "no flight counted"
    return f"{_f(s['mean'], nd)} ± {_f(s['std'], nd)} (n={s['n']})"


def results_markdown(summary: dict[str, Any], results: Sequence[RunResult],
                     meta: dict[str, Any], runs_dir: Path) -> str:
    """``results.md``: the tables beside the paper's values, with seeds and commands."""
    L: list[str] = []
    cmd = meta.get("command", "sitl experiments")
    L += ["# The paper's experiments (Sec. V) in SITL", "",
          f"Generated by `{cmd}` at commit `{meta.get('commit', '?')}` on "
          f"{meta.get('date', '?')}: {len(results)} camera flights, {meta.get('jobs', 2)} at a "
          f"time, wall time **{meta.get('wall_s', math.nan) / 60:.1f} min** "
          f"({meta.get('wall_s', math.nan):.0f} s)"
          + _load_note(meta) + "."
          + (" `--quick`: one seed, short hovers, not the paper's protocol." if meta.get("quick")
             else ""), "",
          "Every flight is `sitl run --vision camera --speed 0` (the rendered downward camera, "
          "the companion's VSLAM and scale EKF, the autopilot's observer and NDI controller, in "
          "lockstep): the same seed gives the same numbers. RMS is of the true position "
          "(expressed in the VSLAM frame) against the command over the hover phase, disturbance "
          "responses left out, gusts left in (`sitl/report.py`). Means and spreads (sample "
          "standard deviation) are over the flights that counted; a flight that crashed, "
          "failed or timed out is listed with its reason and not counted.", ""]
    # Table I
    t1, paper = summary["table1"], PAPER_TABLE1
    L += ["## Table I: RMS error while hovering", "",
          "| Type | paper RMS [m] | this system RMS [m], mean ± sd | per axis x / y [m] | "
          "flights counted | height [m] |", "|---|---|---|---|---|---|"]
    for env in ("indoor", "outdoor"):
        row = t1.get(env)
        for ax, name in (("xy", "x/y"), ("z", "z")):
            if row is None:
                L.append(f"| {env} {name} | {paper[env][ax]} | not run | | | "
                         f"{paper[env]['height_m']} |")
                continue
            per = (f"{_ms(row['x'])} / {_ms(row['y'])}" if ax == "xy" else "")
            beat = ""
            if row[ax]["n"]:
                beat = " (below the paper)" if row[ax]["mean"] < paper[env][ax] else \
                    " (**not** below the paper)"
            L.append(f"| {env} {name} | {paper[env][ax]} | {_ms(row[ax], 4)}{beat} | {per} | "
                     f"{row['ok']} of {row['runs']} | {paper[env]['height_m']} |")
    L.append("")
    for env in ("indoor", "outdoor"):
        for nc in (t1.get(env) or {}).get("not_counted", []):
            L.append(f"- **{env}, seed {nc['seed']}: {nc['status']}** — {nc['reason']}")
    L += ["", "x/y is the RMS over both horizontal axes together.", ""]
    L += ["### Over the seeds: the scale and the worst hover", "",
          "Distributions over every seed (median, interquartile range, worst). Scale: the "
          "error at the end of the hover, and the time from the map (the end of the init "
          "climb) after which the EKF's error stays under 2 % until the landing; the bar is "
          f"within 2 % within {SCALE_CONVERGED_WITHIN_S:.0f} s of the map, on every seed. "
          "x/y: the worst seed's RMS over the median's (the bar: at most 2).", "",
          "| Type | seeds | scale error end [%] median / IQR / worst | converged 2 % after "
          "[s] median / IQR / worst | within 2 % in 2 s | x/y RMS [m] median / IQR / worst "
          "| worst / median x/y |", "|---|---|---|---|---|---|---|"]
    for env in ("indoor", "outdoor"):
        row = t1.get(env)
        if row is None:
            continue
        sd, xy = row["scale_distribution"], row["xy_distribution"]
        e, c = sd["error_end_pct"], sd["converged_2pct_after_s"]
        never = f" ({c['never']} never)" if c["never"] else ""
        L.append(f"| {env} | {row['runs']} | {_f(e['median'], 2)} / {_f(e['iqr'], 2)} / "
                 f"{_f(e['worst'], 2)} | {_f(c['median'], 2)} / {_f(c['iqr'], 2)} / "
                 f"{_f(c['worst'], 2)}{never} | {sd['within_2pct_in_2s']} of {sd['of']} "
                 f"({100 * sd['share_within_2pct_in_2s']:.0f} %) | {_f(xy['median'], 4)} / "
                 f"{_f(xy['iqr'], 4)} / {_f(xy['worst'], 4)} | "
                 f"{_f(xy['worst'] / xy['median'] if xy['median'] else math.nan, 2)} |")
    L.append("")
    for env in ("indoor", "outdoor"):
        for m in ((t1.get(env) or {}).get("scale_distribution") or {}).get("misses", []):
            after = (f"only after {_f(m['converged_after_s'], 2)} s"
                     if math.isfinite(m["converged_after_s"]) else "never")
            L.append(f"- {env}, seed {m['seed']}: scale within 2 % {after} (end error "
                     f"{_f(m['error_end_pct'], 2)} %)")
    L.append("")
    L += _runs_table([r for r in results if r.spec.group == "table1"], runs_dir)
    # comparison
    L += ["## What the fusion and the scale filter buy", "",
          "The Table I hovers flown again with one part of the paper replaced by what a naive "
          "system would do: **fusion off** (`OBS_FUSION = 0`: the controller flies on the last "
          "vision position held, velocity its finite difference between vision samples, no "
          "IMU observer, no delay compensation) and **ratio scale** (`--scale-mode ratio`: the "
          "VSLAM scale is the map height over the pressure height above the ground, per frame, "
          "no filter). Scale error: at the end of the hover; scale RMS: over every frame from "
          "the map on.", "",
          "| variant | env | x/y RMS [m] | z RMS [m] | scale error end [%] | scale RMS [%] | "
          "flights counted | landing timed out | x/y vs full | z vs full | scale RMS vs full |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]
    for env, row in t1.items():
        L.append(f"| full system | {env} | {_ms(row['xy'], 4)} | {_ms(row['z'], 4)} | "
                 f"{_ms(row['scale_error_pct'], 2)} | {_ms(row['scale_rms_error_pct'], 2)} | "
                 f"{row['ok']} of {row['runs']} | {row['landing_timed_out']} | | | |")
    verdicts: list[str] = []
    for g, gname in (("fusion_off", "fusion off"), ("ratio_scale", "ratio scale")):
        for env, row in summary["comparison"].get(g, {}).items():
            vs = row.get("vs_full", {})

            def cell(ax: str, vs: dict[str, Any] = vs) -> str:
                c = vs.get(ax)
                if not c:
                    return "-"
                if not math.isfinite(c["ratio"]):
                    return ("**worse**: " if c["worse"] else "") + c["why"]
                if c["worse_by_value"]:
                    verdict = "**worse**"
                elif c["lost"]:
                    verdict = "**worse**: flights lost (counted ones not measurably worse)"
                else:
                    verdict = "not measurably worse"
                return f"{_f(c['ratio'], 2)}x, {verdict}"

            L.append(f"| {gname} | {env} | {_ms(row['xy'], 4)} | {_ms(row['z'], 4)} | "
                     f"{_ms(row['scale_error_pct'], 2)} | {_ms(row['scale_rms_error_pct'], 2)} | "
                     f"{row['ok']} of {row['runs']} | {row['landing_timed_out']} | "
                     f"{cell('xy')} | {cell('z')} | {cell('scale_rms_error_pct')} |")
            for ax in ("xy", "z", "scale_rms_error_pct"):
                c = vs.get(ax)
                if c and not c["worse_by_value"] and math.isfinite(c["ratio"]):
                    what = "scale RMS" if ax.startswith("scale") else f"{ax} RMS"
                    verdicts.append(f"- {gname}, {env}, {what}: **not measurably worse** than "
                                    f"the full system: {c['why']}.")
            for nc in row["not_counted"]:
                verdicts.append(f"- {gname}, {env}, seed {nc['seed']}: **{nc['status']}** — "
                                f"{nc['reason']}")
    L += ["", "Worse means: mean more than 10 % above the full system's and by more than "
          "twice the combined standard error, or flights lost that the full system did not "
          "lose. Landing timed out: hovers flown to their end and counted whose landing (not "
          "measured) did not finish in its window (30 s for the full system, "
          f"{COMPARISON_LAND_TIMEOUT_S:.0f} s for the comparison rows).", ""]
    if verdicts:
        L += ["Where a row is not measurably worse, or did not fly:", "", *verdicts, ""]
    ratio_rows = summary["comparison"].get("ratio_scale", {}).values()
    if any(not (row.get("vs_full", {}).get("xy") or {"worse": True})["worse"]
           for row in ratio_rows):
        L += ["Why a wrong scale can leave the hover RMS alone: the vision position is "
              "`origin + R p_map / lambda` (eq. 7), so a scale error moves it only in "
              "proportion to the distance from the map's origin, the first keyframe. In a hover "
              "the vehicle stays near that point, and the ratio's frame-to-frame scale noise "
              "(one pressure reading's noise over the height) barely reaches the position; it "
              "shows in the scale columns, and it would in any flight that moves away from the "
              "origin (waypoints, or a push: see Fig. 10 for the full system).", ""]
    notes = meta.get("comparison_notes") or []
    L += [*notes, ""] if notes else []
    L += _runs_table([r for r in results if r.spec.group in ("fusion_off", "ratio_scale")],
                     runs_dir)
    # Fig. 6
    f6 = summary.get("fig6") or {}
    if f6:
        L += ["## Fig. 6: the reference model's response to a position step", "",
              "![Fig. 6](fig6_reference_model.png)", "",
              f"Eq. (15) as the autopilot runs it (`autopilot_shim.reference_model`, omega0 "
              f"{_f(f6['omega0_rad_s'], 1)} rad/s, zeta {_f(f6['zeta'], 1)}, acceleration limit "
              f"{_f(f6['acc_limit_mps2'], 1)} m/s^2, velocity limit {_f(f6['vel_limit_mps'], 1)} "
              f"m/s) after a {_f(f6['step_m'], 1)} m step; no flight.", "",
              "| figure | value |", "|---|---|",
              f"| peak acceleration | {_f(f6['peak_acc_mps2'])} m/s^2 (limit "
              f"{_f(f6['acc_limit_mps2'], 1)}) |",
              f"| peak velocity | {_f(f6['peak_vel_mps'])} m/s |",
              f"| braking (acceleration < 0) from | {_f(f6['braking_from_s'], 2)} s after the "
              "step |",
              f"| 95 % / 99 % of the step | {_f(f6['t95_s'], 2)} s / {_f(f6['t99_s'], 2)} s |",
              f"| overshoot | {_f(f6['overshoot_m'], 4)} m (the paper: none) |", ""]
    # Fig. 7
    f7 = summary["fig7"]
    if f7:
        L += ["## Fig. 7: the scale filter started at different heights", "",
              "![Fig. 7](fig7_scale_filter.png)", "",
              "The indoor hover taken off to each height; the VSLAM init (first view, 0.3 m "
              "climb, second view) starts the filter there. True scale: the map height over "
              "the true height, median over the hover. Converged (2 %): from the map to the "
              "frame after which the scale error stays under 2 % (the report's "
              "`converged_after_s`); within 5 %: the same with a 5 % band. The paper: about "
              f"{PAPER_SCALE_CONVERGENCE_S:.0f} s, judged by eye (no ground truth).", "",
              "| height | seed | status | scale true | estimate | error 2 s after init [%] | "
              "error end [%] | converged 2 % after [s] | within 5 % after [s] | "
              "bias error [m] | command |", "|---|---|---|---|---|---|---|---|---|---|---|"]
        by_id = {r.spec.run_id: r for r in results}
        for row in f7:
            r = by_id[row["run"]]
            L.append(f"| {row['label']} | {row['seed']} | {_status(r)} | "
                     f"{_f(row['scale_true'], 4)} | {_f(row['scale_estimate'], 4)} | "
                     f"{_f(row['error_pct_2s_after_init'], 2)} | {_f(row['error_pct_end'], 2)} | "
                     f"{_f(row['converged_2pct_after_s'], 2)} | "
                     f"{_f(row['within_5pct_after_s'], 2)} | {_f(row['bias_error_m'], 3)} | "
                     f"`{r.spec.command(runs_dir / r.spec.run_id)}` |")
        L.append("")
    # Fig. 10
    f10 = summary["fig10"]
    if f10:
        L += ["## Fig. 10: pushes and pulls", "", "![Fig. 10](fig10_disturbances.png)", "",
              "Peak: the largest deviation along the pushed axis from the pre-push mean; "
              "settled: when it last leaves max(5 cm, 10 % of the peak); overshoot: the "
              "far-side excursion after the first return through the setpoint "
              f"(`sitl/report.py`). The paper: z pushes deflected it less than "
              f"{PAPER_Z_DEFLECTION_M * 100:.0f} cm; returns \"with almost no overshoot\".", "",
              "| scenario | seed | status | at [s] | axis | force [N] x duration [s] | peak [m] | "
              "settled after [s] | overshoot [m] (ratio) | command |",
              "|---|---|---|---|---|---|---|---|---|---|"]
        by_id = {r.spec.run_id: r for r in results}
        for row in f10:
            r = by_id[row["run"]]
            if "peak_deviation_m" not in row:
                L.append(f"| {row['label']} | {row['seed']} | {_status(r)} | | | | | | | "
                         f"`{r.spec.command(runs_dir / r.spec.run_id)}` |")
                continue
            zflag = ""
            if row["axis"] == "z":
                zflag = (" (< 20 cm)" if row["peak_deviation_m"] < PAPER_Z_DEFLECTION_M
                         else " (**>= 20 cm**)")
            L.append(f"| {row['label']} | {row['seed']} | {_status(r)} | {_f(row['t_s'], 1)} | "
                     f"{row['axis']} | {_f(row['force_n'], 1)} x {_f(row['duration_s'], 2)} | "
                     f"{_f(row['peak_deviation_m'])}{zflag} | {_f(row['settle_time_s'], 2)} | "
                     f"{_f(row['overshoot_m'])} ({_f(row['overshoot_ratio'], 2)}) | "
                     f"`{r.spec.command(runs_dir / r.spec.run_id)}` |")
        L.append("")
    return "\n".join(L) + "\n"


def _load_note(meta: dict[str, Any]) -> str:
    """How busy the shared machine was, and the flights' own CPU time."""
    load, cpu = meta.get("load_average_1min"), meta.get("flights_cpu_s")
    if not load or cpu is None:
        return ""
    n = meta.get("cpus") or 2
    return (f", with the machine's 1-min load average at {load[0]:.1f} when it started and "
            f"{load[1]:.1f} when it ended on {n} cores (other work shares them); the flights "
            f"used {cpu / 60:.1f} CPU-minutes, {cpu / 60 / n:.1f} min of {n} cores")


def _status(r: RunResult) -> str:
    return "ok" if r.ok else f"**{r.status}**: {r.reason}"


def _runs_table(rs: Sequence[RunResult], runs_dir: Path) -> list[str]:
    if not rs:
        return []
    L = ["<details><summary>Flights (seed, result, the command that reproduces each)"
         "</summary>", "", "| flight | seed | result | x | y | z | x/y | scale err [%] | wall [s] "
         "| command |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rs:
        res = _status(r) + (f" ({'; '.join(r.notes)})" if r.notes else "")
        L.append(f"| {r.spec.run_id} | {r.spec.seed} | {res} | {_f(_rms(r, 'x'), 4)} | "
                 f"{_f(_rms(r, 'y'), 4)} | {_f(_rms(r, 'z'), 4)} | {_f(_rms(r, 'xy'), 4)} | "
                 f"{_f(_scale_err(r), 2)} | {_f(r.wall_s, 0)} | "
                 f"`{r.spec.command(runs_dir / r.spec.run_id)}` |")
    return [*L, "", "</details>", ""]


def jsonable(x: Any) -> Any:
    """``x`` with NaN/inf as None, numpy scalars and arrays as Python (strict JSON)."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def results_json(summary: dict[str, Any], results: Sequence[RunResult], meta: dict[str, Any],
                 runs_dir: Path) -> dict[str, Any]:
    """``results.json``: the summary, the metadata and every flight with its command."""
    runs = []
    for r in results:
        rep = r.report or {}
        runs.append({
            "id": r.spec.run_id, "group": r.spec.group, "label": r.spec.label,
            "env": r.spec.env, "seed": r.spec.seed, "status": r.status, "reason": r.reason,
            "notes": list(r.notes), "wall_s": r.wall_s, "out_dir": r.out_dir,
            "command": r.spec.command(runs_dir / r.spec.run_id),
            "hover_rms_m": rep.get("hover_rms_m"), "scale": rep.get("scale"),
            "pressure_bias": rep.get("pressure_bias"), "vslam": rep.get("vslam"),
            "disturbances": rep.get("disturbances"), "crashed": rep.get("crashed"),
            "real_time_factor": rep.get("real_time_factor"), "extra": r.extra,
        })
    return jsonable({"meta": meta, **summary, "runs": runs})  # type: ignore[no-any-return]


# --------------------------------------------------------------------------- figures
def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_fig6(f6: dict[str, Any], path: Path) -> None:
    """Position, velocity and acceleration of the reference after the step."""
    plt = _plt()
    fig, axs = plt.subplots(3, 1, figsize=(6.4, 6.4), sharex=True)
    t = f6["t_s"]
    axs[0].plot(t, f6["pos_m"], label="reference position")
    axs[0].plot(t, np.where(t > f6["t_step_s"], f6["step_m"], 0.0), "k--", lw=0.8,
                label="command")
    axs[0].set_ylabel("position [m]")
    axs[0].legend(loc="lower right")
    axs[1].plot(t, f6["vel_mps"])
    axs[1].set_ylabel("velocity [m/s]")
    axs[2].plot(t, f6["acc_mps2"])
    for s in (1, -1):
        axs[2].axhline(s * f6["acc_limit_mps2"], color="k", ls=":", lw=0.8)
    axs[2].set_ylabel("acceleration [m/s²]")
    axs[2].set_xlabel("time [s]")
    fig.suptitle(f"Fig. 6: reference model, {f6['step_m']:.0f} m step, "
                 f"acceleration limit {f6['acc_limit_mps2']:.0f} m/s²")
    for a in axs:
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_fig7(results: Sequence[RunResult], path: Path) -> bool:
    """Per height: heights (filter, VSLAM raw, pressure, truth), scale against the truth and
    the pressure bias, from the map on. False when no Fig. 7 run left a record."""
    rs = [r for r in results if r.spec.group == "fig7" and r.report is not None]
    data = []
    for r in rs:
        rec = read_record(Path(r.out_dir) / "companion.npz")
        tru = read_truth(Path(r.out_dir) / "truth.npz")
        if rec is None or tru is None:
            continue
        data.append((r, rec, tru))
    if not data:
        return False
    plt = _plt()
    fig, axs = plt.subplots(3, len(data), figsize=(4.2 * len(data), 7.5), squeeze=False)
    for j, (r, rec, (tt, pt)) in enumerate(data):
        rep = r.report or {}
        s, b = rep.get("scale") or {}, rep.get("pressure_bias") or {}
        lam, b_true = float(s.get("true", math.nan)), float(b.get("true_m", math.nan))
        t = rec["time_usec"] * 1e-6
        t_map = float(s.get("initialised_at_s", math.nan))
        t0 = t_map - 3.0 if math.isfinite(t_map) else float(t[0])
        end = float((rep.get("hover_phase_s") or [0, t[-1]])[1])
        m = (t >= t0) & (t <= end)
        h_true = -np.interp(t, tt, pt[:, 2])
        ax = axs[0][j]
        ax.plot(t[m], (rec["h_v"] / rec["scale"])[m], label="filter (h_v / scale)")
        ax.plot(t[m], rec["h_v"][m], label="VSLAM raw [map units]", alpha=0.7)
        ax.plot(t[m], (rec["baro_alt_m"] - b_true)[m], label="pressure − true bias", alpha=0.6)
        ax.plot(t[m], h_true[m], "k--", lw=0.8, label="truth")
        ax.set_title(f"take-off to {r.spec.label}" + ("" if r.ok else f" ({r.status})"))
        ax.set_ylabel("height above ground [m]")
        ax = axs[1][j]
        ax.plot(t[m], rec["scale"][m], label="estimate")
        inst = rec["h_v"] / np.where(h_true > 0.2, h_true, np.nan)
        ax.plot(t[m], inst[m], ".", ms=2, alpha=0.4, label="h_v / true height")
        ax.axhline(lam, color="k", ls="--", lw=0.8, label="true (median)")
        if math.isfinite(lam):
            ax.set_ylim(lam * 0.8, lam * 1.2)
        ax.set_ylabel("scale [map units / m]")
        ax = axs[2][j]
        bt = rec["baro_alt_m"] - h_true
        k = max(1, int(round(1.0 / max(float(np.median(np.diff(t))), 1e-3))))
        smooth = np.convolve(bt, np.ones(k) / k, mode="same")
        ax.plot(t[m], (rec["bias_m"] - b_true)[m], label="estimate")
        ax.plot(t[m], (smooth - b_true)[m], "k--", lw=0.8, label="truth (1 s mean)")
        ax.set_ylabel("pressure bias − mean truth [m]")
        ax.set_xlabel("sim time [s]")
        for row in range(3):
            a = axs[row][j]
            a.grid(alpha=0.3)
            if math.isfinite(t_map):
                a.axvline(t_map, color="grey", lw=0.8)
            if j == 0:
                a.legend(fontsize=7, loc="best")
    fig.suptitle("Fig. 7: scale filter started at different heights (grey: map made)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True


def disturbance_trace(r: RunResult) -> tuple[np.ndarray, np.ndarray] | None:
    """Time since the hover start [s] and the deviation [m] (N, 3, true position in the VSLAM
    frame minus the command) of a run, as its report measured them; None without records."""
    from sitl.report import read_setpoints

    tru = read_truth(Path(r.out_dir) / "truth.npz")
    tlog = Path(r.out_dir) / "flight.tlog"
    if tru is None or not tlog.exists() or r.report is None:
        return None
    t, p = tru
    sp = read_setpoints(tlog)
    if not sp.t_s.size:
        return None
    off = np.asarray(r.report.get("frame_offset_m") or [0.0, 0.0, 0.0])
    err = p - off - sp.at(t)
    h0, h1 = (r.report.get("hover_phase_s") or [t[0], t[-1]])
    m = (t >= h0) & (t <= h1)
    return t[m] - h0, err[m]


def plot_fig10(results: Sequence[RunResult], path: Path) -> bool:
    """The pushed axis' deviation over the hover of each disturbance run."""
    rs = [r for r in results if r.spec.group == "fig10"]
    traces: list[tuple[RunResult, tuple[np.ndarray, np.ndarray]]] = []
    for r in rs:
        tr = disturbance_trace(r)
        if tr is not None:
            traces.append((r, tr))
    if not traces:
        return False
    plt = _plt()
    fig, axs = plt.subplots(1, len(traces), figsize=(4.6 * len(traces), 3.6), squeeze=False)
    for j, (r, (t, err)) in enumerate(traces):
        ax = axs[0][j]
        dist = (r.report or {}).get("disturbances") or []
        axis = dist[0]["axis"] if dist else "y"
        k = "xyz".index(axis)
        for i, a in enumerate("xyz"):
            ax.plot(t, err[:, i], lw=1.2 if i == k else 0.6, alpha=1.0 if i == k else 0.5,
                    label=a)
        for d in dist:
            ax.axvspan(d["t_s"], d["t_s"] + max(d["duration_s"], 0.05), color="orange",
                       alpha=0.3)
        ax.set_title(f"{r.spec.label}" + ("" if r.ok else f" ({r.status})"))
        ax.set_xlabel("time in the hover [s]")
        ax.set_ylabel("deviation from the setpoint [m]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Fig. 10: pushes along y, a held pull, pushes along z (orange: applied)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True


# --------------------------------------------------------------------------- the command
def add_experiments_parser(sub: Any) -> None:
    """Register ``sitl experiments`` on the launcher's subparsers."""
    e = sub.add_parser("experiments", help="regenerate the paper's evaluation (Sec. V): "
                       "Table I, Fig. 6, 7, 10 and the fusion-off / ratio-scale comparison")
    e.add_argument("--out", required=True, help="output directory (results.md, results.json, "
                   "figures, runs/)")
    e.add_argument("--seeds", type=int, default=3,
                   help="seeds 1..N for Table I and the comparison rows (default 3)")
    e.add_argument("--quick", action="store_true",
                   help="smoke test: one seed, short hovers, the first disturbance only")
    e.add_argument("--jobs", type=int, default=2,
                   help="flights at a time (each takes about 1.5 cores; default 2)")
    e.add_argument("--only", default=",".join(GROUPS),
                   help=f"comma-separated experiments to run (default all: {','.join(GROUPS)})")
    e.add_argument("--timeout", type=float, default=RUN_TIMEOUT_S,
                   help="stop a flight after this long [s]")


def _children_cpu_s() -> float:
    """User + system CPU time of the finished child processes (the flights) [s]."""
    import resource

    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return float(ru.ru_utime + ru.ru_stime)


def _commit() -> str:
    try:
        r = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO,
                           capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=REPO, capture_output=True, text=True, timeout=10).stdout
        return r.stdout.strip() + ("+uncommitted" if dirty.strip() else "") if r.returncode == 0 \
            else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def run_experiments(args: argparse.Namespace, runner: Runner | None = None) -> int:
    """``sitl experiments``: plan, fly, aggregate, write. Exit 0 when everything was written
    (failed flights are results too), 2 on a usage error."""
    groups = [g.strip() for g in str(args.only).split(",") if g.strip()]
    bad = [g for g in groups if g not in GROUPS]
    if bad or not groups:
        print(f"sitl: error: --only: unknown experiment {', '.join(bad) or '(none)'}; "
              f"choose from {', '.join(GROUPS)}", file=sys.stderr)
        return 2
    if args.seeds < 1 or args.jobs < 1:
        print("sitl: error: --seeds and --jobs must be at least 1", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs_dir = (out / "runs").resolve()
    t0 = time.monotonic()
    load0 = os.getloadavg()[0]
    cpu0 = _children_cpu_s()
    specs = plan(out, args.seeds, args.quick, groups)
    fig6 = reference_step() if "fig6" in groups else None
    print(f"sitl experiments: {len(specs)} flights, {args.jobs} at a time; runs in {runs_dir}",
          file=sys.stderr, flush=True)

    def progress(r: RunResult, k: int, n: int) -> None:
        print(f"sitl experiments: [{k}/{n}] {r.spec.run_id}: {r.status}"
              + (f" ({r.reason})" if r.reason else "") + f", {r.wall_s:.0f} s",
              file=sys.stderr, flush=True)

    go = runner if runner is not None else (
        lambda s, d: fly(s, d, timeout_s=float(args.timeout)))
    results = run_all(specs, runs_dir, args.jobs, go, progress)
    wall = time.monotonic() - t0
    meta = {
        "command": "sitl experiments --out " + _rel(out)
                   + ("" if args.seeds == 3 else f" --seeds {args.seeds}")
                   + (" --quick" if args.quick else "")
                   + ("" if groups == list(GROUPS) else f" --only {','.join(groups)}"),
        "commit": _commit(), "date": time.strftime("%Y-%m-%d %H:%M %Z"),
        "wall_s": wall, "jobs": args.jobs, "seeds": 1 if args.quick else args.seeds,
        "quick": bool(args.quick), "groups": groups, "flights": len(specs),
        "flights_ok": sum(r.ok for r in results), "cpus": os.cpu_count(),
        # the machine is shared: its load says how much of the wall time was ours
        "load_average_1min": [load0, os.getloadavg()[0]],
        "flights_cpu_s": _children_cpu_s() - cpu0,
    }
    summary = summarise(results, fig6)
    figures = []
    if fig6 is not None:
        plot_fig6(fig6, out / "fig6_reference_model.png")
        figures.append("fig6_reference_model.png")
    if plot_fig7(results, out / "fig7_scale_filter.png"):
        figures.append("fig7_scale_filter.png")
    if plot_fig10(results, out / "fig10_disturbances.png"):
        figures.append("fig10_disturbances.png")
    meta["figures"] = figures
    (out / "results.json").write_text(json.dumps(
        results_json(summary, results, meta, runs_dir), indent=1, allow_nan=False) + "\n")
    (out / "results.md").write_text(results_markdown(summary, results, meta, runs_dir))
    print(f"sitl experiments: {meta['flights_ok']} of {len(specs)} flights ok, "
          f"{wall:.0f} s; wrote {out / 'results.md'}", file=sys.stderr)
    return 0


__all__ = ["PAPER_TABLE1", "RunResult", "RunSpec", "add_experiments_parser", "classify",
           "compare", "hover_rows", "plan", "reference_step", "results_markdown",
           "run_all", "run_experiments", "scenario_ref", "scale_track", "stats", "summarise"]
