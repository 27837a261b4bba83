"""`sitl sweep` (issue 17, Sweeps) without flights: the spec and its validation (a bad
field is named), the grid expansion (cells x seeds), the resumable state (a fake flight
function injected: interrupted after k flights, the rerun flies only the rest), the seeded
bootstrap interval, and results.md / results.json."""

from __future__ import annotations

import argparse
import json
import math
import os
import threading
from pathlib import Path

import numpy as np
import pytest

from sitl.experiments import RunResult, plan
from sitl.experiments.runner import default_jobs
from sitl.launcher import build_parser
from sitl.sweep import (
    LocalExecutor,
    SweepSpecError,
    add_sweep_parser,
    bootstrap_ci,
    dry_run_flight,
    expand,
    load,
    read_marker,
    run_sweep,
    run_sweep_cli,
)
from sitl.sweep.runner import MARKER


def parse(argv: list[str]) -> argparse.Namespace:
    """``sitl sweep`` arguments (the subcommand's own parser)."""
    p = argparse.ArgumentParser(prog="sitl")
    add_sweep_parser(p.add_subparsers(dest="cmd"))
    return p.parse_args(argv)


BASE = {"name": "t", "scenarios": [{"name": "indoor", "file": "scenarios/hover_indoor.json"}],
        "seeds": [1, 2]}


def spec_file(tmp_path: Path, **changes) -> Path:
    doc = {**BASE, **changes}
    p = tmp_path / "spec.json"
    p.write_text(json.dumps(doc))
    return p


# --------------------------------------------------------------------------- the spec
@pytest.mark.parametrize("changes, field", [
    ({"seedz": [1]}, "<root>: Additional properties"),
    ({"seeds": [-1]}, "seeds"),
    ({"seeds": {"first": 1}}, "seeds"),
    ({"grid": {"autopilot.MPC_XY_P": [1, 2]}}, "grid: 'autopilot.MPC_XY_P' does not match"),
    ({"grid": {"params.MPC_XY_P": []}}, "grid.params.MPC_XY_P"),
    ({"grid": {"run.no-such-option": [1]}}, "grid.run.no-such-option: sitl run has no option"),
    ({"grid": {"run.seed": [1, 2]}}, "grid.run.seed: --seed is set by the sweep"),
    ({"vision": "mocap", "fixed": {"companion.scale-mode": "ratio"}},
     "fixed.companion.scale-mode: companion options need vision camera"),
    ({"grid": {"params.A": [1]}, "fixed": {"params.A": 2}}, "fixed.params.A: also a grid key"),
    ({"scenarios": [{"name": "a", "file": "scenarios/hover_indoor.json"},
                    {"name": "a", "file": "scenarios/push_y.json"}]},
     "scenarios[1].name: 'a' is used twice"),
    ({"scenarios": [{"name": "a", "file": "scenarios/hover_indoor.json",
                     "overrides": {"seed": 3}}]}, "scenarios[0].overrides"),
    ({"timeout_s": 0}, "timeout_s"),
])
def test_an_invalid_spec_names_its_field(tmp_path, changes, field):
    p = spec_file(tmp_path, **changes)
    with pytest.raises(SweepSpecError) as e:
        load(p)
    assert str(e.value).startswith(f"{p}: "), e.value
    assert field in str(e.value), e.value


def test_a_missing_scenario_file_is_named(tmp_path):
    p = spec_file(tmp_path, scenarios=[{"name": "a", "file": "scenarios/nope.json"}])
    with pytest.raises(SweepSpecError, match=r"scenarios\[0\]\.file: scenarios/nope.json"):
        expand(load(p), tmp_path / "out")


def test_the_cli_refuses_an_invalid_spec_with_the_field(tmp_path, capsys):
    p = spec_file(tmp_path, grid={"run.bogus": [1]})
    args = parse(["sweep", str(p), "--out", str(tmp_path / "o")])
    assert run_sweep_cli(args) == 2
    assert "grid.run.bogus: sitl run has no option --bogus" in capsys.readouterr().err


@pytest.mark.parametrize("scenarios, grid, seeds, cells, ids", [
    (["indoor"], {}, [1, 2, 3], 1, ["t-indoor-s1", "t-indoor-s2", "t-indoor-s3"]),
    (["indoor", "outdoor"], {}, {"first": 5, "count": 2}, 2,
     ["t-indoor-s5", "t-indoor-s6", "t-outdoor-s5", "t-outdoor-s6"]),
    (["indoor"], {"params.OBS_FUSION": [1, 0]}, [1], 2,
     ["t-indoor-OBS_FUSION=1-s1", "t-indoor-OBS_FUSION=0-s1"]),
    (["indoor"], {"params.MPC_XY_P": [0.9, 1.1], "companion.scale-mode": ["ekf", "ratio"]},
     [1, 2], 4, None),
    (["indoor", "outdoor"], {"run.camera-rate-hz": [10, 20, 30]}, [7], 6, None),
])
def test_the_grid_expands_to_cells_times_seeds(tmp_path, scenarios, grid, seeds, cells, ids):
    files = {"indoor": "scenarios/hover_indoor.json", "outdoor": "scenarios/hover_outdoor.json"}
    p = spec_file(tmp_path, scenarios=[{"name": n, "file": files[n]} for n in scenarios],
                  grid=grid, seeds=seeds)
    flights = expand(load(p), tmp_path / "out")
    n_seeds = len(seeds) if isinstance(seeds, list) else seeds["count"]
    assert len({f.cell for f in flights}) == cells
    assert len(flights) == cells * n_seeds
    assert len({f.run_id for f in flights}) == len(flights)
    assert len({f.spec_hash for f in flights}) == len(flights)
    if ids is not None:
        assert [f.run_id for f in flights] == ids
    for f in flights:  # each key reaches the flight as what it names
        argv = f.run_spec().argv(tmp_path / "run")
        assert argv[argv.index("--seed") + 1] == str(f.seed)
        for k, v in f.values.items():
            kind, name = k.split(".", 1)
            if kind == "params":
                assert json.loads(Path(f.params_file).read_text())[name] == v
                assert argv[argv.index("--params") + 1] == f.params_file
            elif kind == "companion":
                assert f"--companion-arg=--{name}={v}" in argv
            else:
                assert f"--{name}={v}" in argv
        args = build_parser().parse_args(argv)  # sitl run takes the command as it stands
        assert args.cmd == "run" and args.isolated and args.seed == f.seed


def test_fixed_values_reach_every_cell_and_booleans_are_flags(tmp_path):
    p = spec_file(tmp_path, fixed={"params.OBS_FUSION": 0, "run.mcap": True,
                                   "run.no-pin": False, "companion.scale-mode": "ratio"},
                  grid={"params.MPC_XY_P": [1.0, 2.0]}, seeds=[1])
    for f in expand(load(p), tmp_path / "out"):
        argv = f.run_spec().argv(tmp_path)
        assert "--mcap" in argv and "--no-pin" not in argv
        assert "--companion-arg=--scale-mode=ratio" in argv
        assert json.loads(Path(f.params_file).read_text())["OBS_FUSION"] == 0


def test_the_spec_hash_follows_the_contents_not_the_paths(tmp_path):
    s = load(spec_file(tmp_path))
    a, b = expand(s, tmp_path / "a"), expand(s, tmp_path / "b")
    assert [f.spec_hash for f in a] == [f.spec_hash for f in b]
    over = load(spec_file(tmp_path, scenarios=[{"name": "indoor",
                                                "file": "scenarios/hover_indoor.json",
                                                "overrides": {"hover_s": 9.0}}]))
    c = expand(over, tmp_path / "c")
    assert c[0].run_id == a[0].run_id and c[0].spec_hash != a[0].spec_hash


def test_table1_spec_is_the_experiments_table1(tmp_path):
    """The shipped spec flies what `sitl experiments --only table1` flies: the same ids,
    seeds and scenarios (the same fields; --quick: seed 1, 8 s hovers)."""
    for quick, seeds in ((False, 3), (True, 1)):
        ex = plan(tmp_path / f"ex{quick}", seeds=seeds, quick=quick, groups=["table1"])
        sw = expand(load("table1"), tmp_path / f"sw{quick}", quick=quick)
        assert [f.run_id for f in sw] == [r.run_id for r in ex]
        for f, r in zip(sw, ex, strict=True):
            assert f.seed == r.seed and f.run_spec().params_file == r.params_file
            strip = ("name", "description")
            want = {k: v for k, v in json.loads(Path(r.scenario).read_text()).items()
                    if k not in strip}
            got = {k: v for k, v in f.scenario.items() if k not in strip}
            assert got == want
            assert f.run_spec().argv(Path("o"))[3:] == r.argv(Path("o"))[3:]


def _split_eq(argv: list[str]) -> list[str]:
    return [p for a in argv for p in (a.split("=", 1) if a.startswith("--") else [a])]


def test_real_hover_spec_extends_the_experiments_real_rows(tmp_path):
    """The shipped ``real_hover`` spec flies seeds 1-20 of the realistic-world hovers, and
    its seeds 1-10 are the flights `sitl experiments --only real` flies for this design
    (same scenario file, seed and options)."""
    sw = expand(load("real_hover"), tmp_path / "sw")
    assert sorted({f.seed for f in sw}) == list(range(1, 21))
    assert sorted({f.scenario_name for f in sw}) == ["indoor", "outdoor"]
    ex = {(r.env, r.seed): r for r in plan(tmp_path / "ex", seeds=10, groups=["real"])
          if r.group == "real_full"}
    assert len(ex) == 20
    for f in sw:
        argv = _split_eq(f.run_spec().argv(Path("o")))
        assert "ideal" not in argv and argv[argv.index("--realism") + 1] == "pelican_real"
        r = ex.get((f.scenario_name, f.seed))
        if r is None:
            continue
        assert f.run_spec().scenario == r.scenario
        assert sorted(argv[3:]) == sorted(_split_eq(r.argv(Path("o")))[3:])


def test_preset_ablation_spec_flies_the_experiments_ablation_rows_with_the_preset(tmp_path):
    """The shipped ``preset_ablation`` spec: each realism group alone, flown by the paper
    preset, seeds 1-5 indoors: the experiments' ablation flights of those seeds with
    ``--preset paper`` added, and nothing else different."""
    sw = expand(load("preset_ablation"), tmp_path / "sw")
    assert len(sw) == 25 and sorted({f.seed for f in sw}) == [1, 2, 3, 4, 5]
    ex = {(r.group, r.seed): r for r in plan(tmp_path / "ex", seeds=5, groups=["ablation"])
          if r.env == "indoor"}
    seen = set()
    for f in sw:
        argv = _split_eq(f.run_spec().argv(Path("o")))
        assert argv[argv.index("--preset") + 1] == "paper"
        group = argv[argv.index("--realism-only") + 1]
        seen.add(group)
        r = ex[(f"ablation_{group}", f.seed)]
        assert f.run_spec().scenario == r.scenario
        want = _split_eq(r.argv(Path("o")))[3:] + ["--preset", "paper"]
        assert sorted(argv[3:]) == sorted(want)
    assert seen == {"imu", "baro", "mag", "camera", "vehicle"}


# --------------------------------------------------------------------------- resuming
class Recorder:
    """A fake flight function: records the flights it flew, each one ok (dry-run report),
    and raises KeyboardInterrupt on call ``interrupt_at`` (an interrupt after k flights)."""

    def __init__(self, interrupt_at: int | None = None, fail: set[str] = frozenset()):
        self.flown: list[str] = []
        self.interrupt_at = interrupt_at
        self.fail = fail
        self.lock = threading.Lock()

    def __call__(self, spec, runs_dir):
        with self.lock:
            if self.interrupt_at is not None and len(self.flown) == self.interrupt_at:
                raise KeyboardInterrupt
            self.flown.append(spec.run_id)
        if spec.run_id in self.fail:
            return RunResult(spec, "crashed", "hit the ground at 3.1 m/s", 1.0,
                             str(runs_dir / spec.run_id))
        r = dry_run_flight(spec, runs_dir)
        r.report.pop("dry_run")  # a stand-in for a real flight, not a dry run's
        return r


def _flights(tmp_path, seeds=4, grid=None):
    p = spec_file(tmp_path, seeds={"count": seeds},
                  grid=grid or {"params.OBS_FUSION": [1, 0]})
    return expand(load(p), tmp_path / "out")


@pytest.mark.parametrize("k", [0, 3, 7])
def test_an_interrupted_sweep_reruns_only_the_rest(tmp_path, k):
    flights = _flights(tmp_path)
    out = tmp_path / "out"
    first = Recorder(interrupt_at=k)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(flights, out, LocalExecutor(1), first)
    assert len(first.flown) == k
    marked = {f.run_id for f in flights if (out / "runs" / f.run_id / MARKER).exists()}
    assert marked == set(first.flown)
    again = Recorder()
    state = run_sweep(flights, out, LocalExecutor(1), again)
    assert sorted(again.flown) == sorted({f.run_id for f in flights} - set(first.flown))
    assert all(o.done and o.result.ok for o in state.outcomes)
    assert {o.flight.run_id for o in state.outcomes if o.skipped} == set(first.flown)
    third = Recorder()
    state = run_sweep(flights, out, LocalExecutor(2), third)
    assert third.flown == [] and all(o.skipped for o in state.outcomes)


def test_a_stopped_sweep_leaves_no_marker_for_what_it_did_not_finish(tmp_path):
    flights = _flights(tmp_path)
    stop = threading.Event()
    flown = []

    def fake(spec, runs_dir):
        flown.append(spec.run_id)
        r = dry_run_flight(spec, runs_dir)
        r.report.pop("dry_run")  # a stand-in for a real flight
        if len(flown) == 2:
            stop.set()  # as the SIGINT handler does, while this flight is running
        return r

    state = run_sweep(flights, tmp_path / "out", LocalExecutor(1), fake, stop=stop)
    assert state.interrupted and len(flown) == 2
    done = [o for o in state.outcomes if o.done]
    assert len(done) == 1  # the flight under way when stopped does not count as finished
    assert all(o.result.reason.startswith("runner error") for o in state.outcomes if not o.done)
    rec = Recorder()
    run_sweep(flights, tmp_path / "out", LocalExecutor(1), rec)
    assert len(rec.flown) == len(flights) - 1


def test_a_real_sweep_flies_what_a_dry_run_of_the_same_dir_only_pretended(tmp_path):
    out = tmp_path / "out"
    flights = _flights(tmp_path, seeds=2)
    run_sweep(flights, out, LocalExecutor(1), dry_run_flight)
    again = run_sweep(flights, out, LocalExecutor(1), dry_run_flight)
    assert all(o.skipped for o in again.outcomes)  # a dry rerun takes its own markers
    assert read_marker(out / "runs" / flights[0].run_id, flights[0]) is None
    rec = Recorder()
    run_sweep(flights, out, LocalExecutor(1), rec)
    assert sorted(rec.flown) == sorted(f.run_id for f in flights)


def test_a_changed_flight_is_flown_again_and_failed_ones_only_when_asked(tmp_path):
    out = tmp_path / "out"
    flights = _flights(tmp_path, seeds=2)
    bad = {flights[0].run_id}
    run_sweep(flights, out, LocalExecutor(1), Recorder(fail=bad))
    rec = Recorder()
    state = run_sweep(flights, out, LocalExecutor(1), rec)
    assert rec.flown == [] and state.outcomes[0].result.status == "crashed"
    rec = Recorder()
    run_sweep(flights, out, LocalExecutor(1), rec, rerun_failed=True)
    assert rec.flown == [flights[0].run_id]
    # the same ids with another value of a fixed parameter: every flight changed
    changed = expand(load(spec_file(tmp_path, seeds={"count": 2},
                                    grid={"params.OBS_FUSION": [1, 0]},
                                    fixed={"params.MPC_XY_P": 1.2})), out)
    assert [f.run_id for f in changed] == [f.run_id for f in flights]
    assert read_marker(out / "runs" / flights[1].run_id, changed[1]) is None
    rec = Recorder()
    run_sweep(changed, out, LocalExecutor(2), rec)
    assert sorted(rec.flown) == sorted(f.run_id for f in changed)


def test_a_runner_error_is_not_finished(tmp_path):
    flights = _flights(tmp_path, seeds=1)

    def broken(spec, runs_dir):
        if spec.run_id == flights[0].run_id:
            raise RuntimeError("no ports left")
        return dry_run_flight(spec, runs_dir)

    state = run_sweep(flights, tmp_path / "out", LocalExecutor(2), broken)
    o = state.outcomes[0]
    assert not o.done and "no ports left" in o.result.reason
    assert state.outcomes[1].done


# --------------------------------------------------------------------------- statistics
@pytest.mark.parametrize("values", [
    [0.05], [0.03, 0.05], [0.02, 0.05, 0.04, 0.09, 0.031],
    list(np.random.default_rng(3).lognormal(-3, 0.5, 20)),
])
def test_the_bootstrap_interval_is_deterministic_and_holds_the_median(values):
    lo, hi = bootstrap_ci(values)
    assert (lo, hi) == bootstrap_ci(list(values))
    assert lo <= float(np.median(values)) <= hi
    assert min(values) <= lo and hi <= max(values)
    if len(values) >= 5:
        assert lo < hi


def test_the_bootstrap_interval_of_nothing_is_nan():
    lo, hi = bootstrap_ci([math.nan, None])
    assert math.isnan(lo) and math.isnan(hi)


# --------------------------------------------------------------------------- results
def test_results_name_distributions_failures_and_commands(tmp_path, capsys):
    p = spec_file(tmp_path, seeds={"count": 5}, grid={"params.OBS_FUSION": [1, 0]})
    out = tmp_path / "out"
    rec = Recorder(fail={"t-indoor-OBS_FUSION=0-s2", "t-indoor-OBS_FUSION=0-s4"})
    args = parse(["sweep", str(p), "--out", str(out), "--jobs", "2"])
    assert run_sweep_cli(args, flight_fn=rec) == 0
    err = capsys.readouterr().err
    assert "CPU share" in err and "10 of 10 flights finished" in err
    res = json.loads((out / "results.json").read_text())
    md = (out / "results.md").read_text()
    assert res["meta"]["flights"] == 10 and res["meta"]["flown"] == 10
    c1, c0 = res["cells"]
    assert c1["cell"] == "indoor-OBS_FUSION=1" and c1["ok"] == 5 and c1["values"] == {
        "params.OBS_FUSION": 1}
    assert c0["ok"] == 3 and c0["failures"]["by_status"] == {"crashed": 2}
    assert c0["failures"]["by_reason"] == {"hit the ground at 3.1 m/s": 2}
    for c in (c0, c1):
        for name in ("hover_rms_x_m", "hover_rms_y_m", "hover_rms_z_m", "scale_error_pct"):
            d = c["figures"][name]
            assert set(d) >= {"median", "iqr", "worst", "n", "ci95"}
            assert d["ci95"][0] <= d["median"] <= d["ci95"][1] <= d["worst"]
    xs = [f["figures"]["hover_rms_x_m"] for f in res["flights"]
          if f["cell"] == "indoor-OBS_FUSION=1"]
    assert c1["figures"]["hover_rms_x_m"]["median"] == pytest.approx(float(np.median(xs)))
    assert c1["figures"]["hover_rms_x_m"]["worst"] == pytest.approx(max(xs))
    for f in res["flights"]:
        assert f["command"].startswith("sitl run --scenario ") and f["command"] in md
        assert f"--seed {f['seed']}" in f["command"]
    assert "**t-indoor-OBS_FUSION=0-s2** (seed 2): crashed — hit the ground" in md
    assert "## indoor-OBS_FUSION=0" in md and "median [95 % CI]" in md
    # a rerun flies nothing and writes the same figures
    rec2 = Recorder()
    assert run_sweep_cli(args, flight_fn=rec2) == 0 and rec2.flown == []
    res2 = json.loads((out / "results.json").read_text())
    assert res2["cells"] == res["cells"] and res2["meta"]["resumed"] == 10


def test_dry_run_through_the_launcher(tmp_path):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "sitl.launcher", "sweep", "table1", "--out",
                        str(tmp_path), "--dry-run", "--seeds", "2"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "results.json").read_text())
    assert [f["id"] for f in res["flights"]] == ["table1-indoor-s1", "table1-indoor-s2",
                                                 "table1-outdoor-s1", "table1-outdoor-s2"]
    assert "CPU share" in r.stderr


def test_args_namespace_defaults():
    a = parse(["sweep", "table1", "--out", "x"])
    assert isinstance(a, argparse.Namespace) and a.jobs == default_jobs() and a.ray is None
    assert build_parser().parse_args(["experiments", "--out", "x"]).jobs == default_jobs()
    assert a.cpus_per_flight == 1.5 and not a.quick and a.seeds is None


@pytest.mark.parametrize(("cores", "memory_gib", "jobs"), [
    (2, 24, 3),     # this machine: one lane more than the cores
    (1, 4, 2),
    (8, 64, 9),
    (64, 16, 16),   # memory-bound: one flight per GiB
    (4, 0.5, 1),    # never fewer than one
    (4, 0, 5),      # memory unknown: the cores decide
])
def test_default_jobs_is_cores_plus_one_within_memory(cores, memory_gib, jobs):
    assert default_jobs(cores, int(memory_gib * 2**30)) == jobs


def test_default_jobs_reads_this_machine():
    assert 1 <= default_jobs() <= (os.cpu_count() or 1) + 1
