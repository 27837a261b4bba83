"""The ``sitl experiments`` command: its arguments, and :func:`run_experiments` (plan, fly,
aggregate, write)."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from sitl.experiments.aggregate import summarise
from sitl.experiments.planning import ENVS, GROUPS, REPO, _rel, plan
from sitl.experiments.plots import plot_fig6, plot_fig7, plot_fig10
from sitl.experiments.reference import reference_step
from sitl.experiments.render import results_json, results_markdown
from sitl.experiments.runner import (
    JOBS_HELP,
    RUN_TIMEOUT_S,
    Runner,
    RunResult,
    default_jobs,
    fly,
    run_all,
)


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
    e.add_argument("--jobs", type=int, default=default_jobs(), help=JOBS_HELP)
    e.add_argument("--only", default=",".join(GROUPS),
                   help=f"comma-separated experiments to run (default all: {','.join(GROUPS)})")
    e.add_argument("--env", default="indoor,outdoor",
                   help="comma-separated environments of Table I and the comparison, realistic "
                        "and ablation rows (default both: indoor,outdoor); the other "
                        "experiments fly regardless")
    e.add_argument("--timeout", type=float, default=RUN_TIMEOUT_S,
                   help="stop a flight after this long [s]")
    e.add_argument("--fresh", action="store_true",
                   help="fly every flight again (by default a rerun into the same --out "
                        "takes the flights that finished there: each run dir's "
                        "experiments_done.json holds its spec's hash and result)")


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
    envs = [v.strip() for v in str(getattr(args, "env", "indoor,outdoor")).split(",")
            if v.strip()]
    bad_env = [v for v in envs if v not in ENVS]
    if bad_env or not envs:
        print(f"sitl: error: --env: unknown environment {', '.join(bad_env) or '(none)'}; "
              f"choose from {', '.join(ENVS)}", file=sys.stderr)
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
    # rows of an environment not asked for are left out (their tables say "not run")
    specs = [sp for sp in plan(out, args.seeds, args.quick, groups)
             if not sp.env or sp.env in envs]
    fig6 = reference_step() if "fig6" in groups else None
    print(f"sitl experiments: {len(specs)} flights, {args.jobs} at a time; runs in {runs_dir}",
          file=sys.stderr, flush=True)

    def progress(r: RunResult, k: int, n: int) -> None:
        print(f"sitl experiments: [{k}/{n}] {r.spec.run_id}: {r.status}"
              + (f" ({r.reason})" if r.reason else "") + f", {r.wall_s:.0f} s"
              + (" (finished before)" if r.extra.get("resumed") else ""),
              file=sys.stderr, flush=True)

    go = runner if runner is not None else (
        lambda s, d: fly(s, d, timeout_s=float(args.timeout)))
    results = run_all(specs, runs_dir, args.jobs, go, progress,
                      resume=not getattr(args, "fresh", False))
    wall = time.monotonic() - t0
    meta = {
        "command": "sitl experiments --out " + _rel(out)
                   + ("" if args.seeds == 3 else f" --seeds {args.seeds}")
                   + (" --quick" if args.quick else "")
                   + ("" if groups == list(GROUPS) else f" --only {','.join(groups)}")
                   + ("" if sorted(envs) == sorted(ENVS) else f" --env {','.join(envs)}"),
        "commit": _commit(), "date": time.strftime("%Y-%m-%d %H:%M %Z"),
        "wall_s": wall, "jobs": args.jobs, "seeds": 1 if args.quick else args.seeds,
        "quick": bool(args.quick), "groups": groups, "envs": envs, "flights": len(specs),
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
