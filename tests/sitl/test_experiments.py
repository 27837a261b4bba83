"""`sitl experiments` (issue 7): the paper's evaluation regenerated with one command.

Pure parts without flights: the plan and its reproducing commands, Fig. 6 (the reference
model's step response), the classification of a flight's outcome, the statistics and the
comparison rule, and results.md / results.json written from fake reports (a crashed
flight is reported with its reason, not dropped). The flights themselves: one smoke run of
``sitl experiments --quick --only table1`` (one seed, short hovers, indoor and outdoor).
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from sim.realism import resolve_world
from sitl import experiments as ex
from sitl.experiments.runner import DONE_MARKER
from sitl.launcher import build_parser

# The paper's Table I (RMS of the hover, Achtelik et al. 2011), the smoke flights' bounds
PAPER_XY_INDOOR, PAPER_Z_INDOOR = 0.069, 0.009
PAPER_XY_OUTDOOR, PAPER_Z_OUTDOOR = 0.44, 0.11
#: Flights of the smoke run allowed not to count, each with why and its own bound: none.
#: (An entry is {"table1-outdoor-s1": ("reason the failure is expected", check)}, where
#: check(run) -> bool bounds what the failed flight still did.)
EXPECTED_FAILURES: dict[str, tuple[str, object]] = {}


def test_fig6_step_uses_the_limit_and_arrives_without_overshoot():
    f = ex.reference_step()
    assert f["acc_limit_mps2"] == 4.0
    assert 0.99 * 4.0 <= f["peak_acc_mps2"] <= 4.0 + 1e-9
    assert f["peak_vel_mps"] <= f["vel_limit_mps"] + 1e-9
    assert f["overshoot_m"] <= 1e-9
    assert 0.5 < f["braking_from_s"] < f["t95_s"] < f["t99_s"] < 5.0
    assert abs(f["final_error_m"]) < 1e-3
    # it slows down in advance (the paper's negative acceleration), within the limit
    assert -4.0 - 1e-9 <= min(f["acc_mps2"]) < -1.0


def test_fig6_small_step_is_the_linear_eq15_response():
    # |S| <= A / omega0^2 never touches the limits: p(t) = S (1 - (1 + w t) e^{-w t})
    f = ex.reference_step(step_m=0.5, t_step_s=0.0, t_end_s=1.0)
    w, t = f["omega0_rad_s"], 1.0
    assert f["pos_m"][-1] == pytest.approx(0.5 * (1 - (1 + w * t) * math.exp(-w * t)), abs=1e-4)


def test_plan_flies_every_experiment_with_the_camera_and_fixed_seeds(tmp_path):
    specs = ex.plan(tmp_path, seeds=3)
    ids = [s.run_id for s in specs]
    assert len(ids) == len(set(ids))
    groups = {s.group for s in specs}
    count = {g: sum(s.group == g for s in specs) for g in groups}
    assert count == {"table1": 6, "fig7": 3, "fig10": 3, "fusion_off": 6, "ratio_scale": 6,
                     "real_full": 6, "real_paper": 6, "ablation_imu": 6, "ablation_baro": 6,
                     "ablation_mag": 6, "ablation_camera": 6, "ablation_vehicle": 6}
    assert sorted(s.seed for s in specs if s.group == "table1" and s.env == "outdoor") == [1, 2, 3]
    parser = build_parser()
    for s in specs:
        argv = shlex.split(s.command(tmp_path / "runs" / s.run_id))
        assert argv[0] == "sitl"
        a = parser.parse_args(argv[1:])  # the shown command is one the launcher accepts
        assert (a.cmd, a.vision, a.seed, a.isolated) == ("run", "camera", s.seed, True)
        if s.group == "fusion_off":
            assert json.loads(Path(a.extra_params).read_text()) == {"OBS_FUSION": 0}
        else:
            assert a.extra_params is None
        assert a.companion_arg == (["--scale-mode=ratio"] if s.group == "ratio_scale" else [])
        # the realistic world: the same seeds, the paper preset or one group of effects alone;
        # every other row asks for the ideal world (`sitl run`'s default is the realistic one)
        real = s.group.startswith(("real_", "ablation_"))
        assert resolve_world(a.world, a.realism) == ("pelican_real" if real else "ideal")
        assert (a.world, a.realism) == ((None, "pelican_real") if real else ("ideal", None))
        assert a.preset == ("paper" if s.group == "real_paper" else "none")
        assert a.realism_only == ([s.group.removeprefix("ablation_")]
                                  if s.group.startswith("ablation_") else [])
    heights = sorted(json.loads(Path(s.scenario).read_text())["takeoff_alt_m"]
                     for s in specs if s.group == "fig7")
    assert heights == [1.0, 1.4, 2.0]
    t1 = [s for s in specs if s.group == "table1"]
    assert {s.scenario for s in t1} == {"scenarios/hover_indoor.json",
                                       "scenarios/hover_outdoor.json"}
    # the comparison rows fly the same hovers, only their landing window is shorter
    for s in specs:
        if s.group in ("fusion_off", "ratio_scale"):
            d = json.loads(Path(s.scenario).read_text())
            base = json.loads((ex.REPO / ex.SCENARIOS[s.env]).read_text())
            assert d.pop("land_timeout_s") == ex.COMPARISON_LAND_TIMEOUT_S
            assert {k: v for k, v in d.items() if k not in ("name", "description")} == \
                {k: v for k, v in base.items() if k not in ("name", "description")}


def test_quick_plan_is_one_seed_with_short_hovers(tmp_path):
    specs = ex.plan(tmp_path, seeds=5, quick=True)
    assert {s.seed for s in specs} == {1}
    for s in specs:
        d = json.loads(Path(s.scenario).read_text())
        assert d["hover_s"] <= 15.0
        assert len(d.get("timeline", [])) <= (2 if s.env == "outdoor" else 1)


REPORT_OK = {"crashed": False, "crash_reason": "", "stop_reason": "stopped by scenario: landed "
             "and disarmed", "hover_phase_s": [16.5, 46.5],
             "hover_rms_m": {"x": 0.01, "y": 0.02, "z": 0.003, "xy": 0.016},
             "scale": {"true": 0.64, "estimate": 0.65, "error_pct": 1.5,
                       "converged_after_s": 0.5, "error_pct_2s_after_init": 1.2,
                       "initialised_at_s": 13.2},
             "pressure_bias": {"true_m": 488.04, "estimate_m": 488.06, "error_m": 0.02},
             "vslam": {"lost_s": 0.0, "vision_sent": 300}, "disturbances": []}


@pytest.mark.parametrize("rc, report, stderr, timed_out, status, words", [
    (None, None, "", True, "timeout", "no result within"),
    (1, None, "sitl: flying x\nsitl: error: VSLAM init refused by the companion (result 2)\n",
     False, "failed", "VSLAM init refused"),
    (1, None, "sitl: error: sim exited with code 1:\n    Traceback (most recent call last):\n"
     "    File \"sim/daemon.py\", line 504, in main\n    ValueError: camera below the ground\n",
     False, "failed", "sim exited with code 1: ... ValueError: camera below the ground"),
    (0, {**REPORT_OK, "crashed": True, "crash_reason": "ground contact at t=45.47 s"}, "",
     False, "crashed", "ground contact at t=45.47 s"),
    (0, {**REPORT_OK, "scale": {**REPORT_OK["scale"], "initialised_at_s": math.nan}}, "",
     False, "failed", "VSLAM never initialised"),
    (0, {**REPORT_OK, "stop_reason": "stopped by scenario: the vehicle had landed and disarmed "
         "before the land command (failsafe)"}, "", False, "failed", "failsafe"),
    (0, {**REPORT_OK, "vslam": {"lost_s": 20.0}}, "", False, "failed", "tracking lost 20.0 s"),
    (0, {**REPORT_OK, "vslam": {"lost_s": 3.5}}, "", False, "failed", "not a vision hover"),
    (0, {**REPORT_OK, "vslam": {"lost_s": 2.5}}, "", False, "ok", ""),  # under 10 % of 30 s
    (0, {**REPORT_OK, "stop_reason": "time limit reached"}, "", False, "failed",
     "time limit reached"),  # no land command: the hover did not end as planned
    (0, {**REPORT_OK, "stop_reason": "time limit reached",
         "commands": [{"t_s": 46.5, "command": 21, "result": 0}]}, "", False, "ok", ""),
    (0, REPORT_OK, "", False, "ok", ""),
    # a mocap flight has no VSLAM (no scale in its report): its landing decides
    (0, {**{k: v for k, v in REPORT_OK.items() if k not in ("scale", "vslam")},
         "vision": "mocap"}, "", False, "ok", ""),
    (0, {**REPORT_OK, "vision": "camera", "scale": {}}, "", False, "failed",
     "VSLAM never initialised"),
])
def test_classify_names_why_a_flight_does_not_count(rc, report, stderr, timed_out, status,
                                                    words):
    got, reason, _ = ex.classify(rc, report, stderr, timed_out)
    assert got == status
    assert words in reason


def test_stats_ignore_missing_values():
    s = ex.stats([0.1, 0.3, math.nan, None])
    assert (s["n"], s["mean"], s["min"], s["max"]) == (2, pytest.approx(0.2), 0.1, 0.3)
    assert s["std"] == pytest.approx(math.sqrt(0.02))
    assert ex.stats([0.5])["std"] == 0.0
    assert ex.stats([])["n"] == 0 and math.isnan(ex.stats([])["mean"])


def _row(vals, runs=None):
    return {"xy": ex.stats(vals), "runs": runs if runs is not None else len(vals),
            "ok": len(vals)}


@pytest.mark.parametrize("full, other, worse", [
    ([0.010, 0.011, 0.012], [0.030, 0.032, 0.031], True),
    ([0.010, 0.011, 0.012], [0.0105, 0.0115, 0.0112], False),  # within the spread
    ([0.010, 0.030, 0.050], [0.012, 0.040, 0.060], False),  # 20 % higher, but noisy
    ([0.010], [0.0125], True),  # one seed each: the 10 % rule alone
    ([0.010, 0.011], [0.010, 0.011], False),
])
def test_compare_calls_worse_only_beyond_the_spread(full, other, worse):
    assert ex.compare(_row(full), _row(other), "xy")["worse"] is worse


def test_compare_counts_lost_flights_as_worse():
    c = ex.compare(_row([0.01, 0.01, 0.01]), _row([0.01], runs=3), "xy")
    assert c["worse"] and "2 of 3 flights did not count" in c["why"]
    assert c["lost"] and not c["worse_by_value"]


def fake_runner(spec, runs_dir):
    """A flight without flying: numbers from the spec (fusion off 3x worse, ratio equal),
    the outdoor full system crashed for seed 2."""
    rep = json.loads(json.dumps(REPORT_OK))
    k = {"table1": 1.0, "fusion_off": 3.0, "ratio_scale": 1.0, "real_full": 2.0,
         "real_paper": 5.0, "ablation_imu": math.sqrt(2.5)}.get(spec.group, 1.0)
    k *= 10.0 if spec.env == "outdoor" else 1.0
    rep["hover_rms_m"] = {a: v * k * (1 + 0.01 * spec.seed)
                          for a, v in REPORT_OK["hover_rms_m"].items()}
    # a steady offset of 0.8 of the RMS: about the hover's mean 0.6 of it is left
    rep["hover_rms_about_mean_m"] = {a: 0.6 * v for a, v in rep["hover_rms_m"].items()}
    if spec.group == "fig10":
        rep["disturbances"] = [{"t_s": 6.0, "type": "impulse", "axis": "z", "force_n": 15.0,
                                "duration_s": 0.15, "peak_deviation_m": 0.12,
                                "settle_time_s": 1.1, "overshoot_m": 0.01,
                                "overshoot_ratio": 0.08}]
    if spec.group == "table1" and spec.env == "outdoor" and spec.seed == 2:
        rep.update(crashed=True, crash_reason="ground contact at t=45.47 s")
    status, reason, notes = ex.classify(0, rep, "", False)
    return ex.RunResult(spec, status, reason, 1.0, str(runs_dir / spec.run_id), rep, notes,
                        {"scale": {"rms_error_pct": 1.0, "within_band_after_s": 0.4}})


def test_results_written_from_fake_reports(tmp_path):
    args = argparse.Namespace(out=str(tmp_path), seeds=3, quick=False, jobs=2,
                              only=",".join(ex.GROUPS), timeout=10.0)
    assert ex.run_experiments(args, runner=fake_runner) == 0
    md = (tmp_path / "results.md").read_text()
    res = json.loads((tmp_path / "results.json").read_text())  # strict JSON: no NaN
    assert (tmp_path / "fig6_reference_model.png").stat().st_size > 10_000
    # Table I beside the paper, the crashed flight named with its reason, not in the mean
    assert "| indoor x/y | 0.069 |" in md and "| outdoor z | 0.11 |" in md
    assert "outdoor, seed 2: crashed** — ground contact at t=45.47 s" in md
    out = res["table1"]["outdoor"]
    assert (out["runs"], out["ok"], out["xy"]["n"]) == (3, 2, 2)
    assert out["xy"]["mean"] == pytest.approx(0.16 * (1.01 + 1.03) / 2)
    # comparison: fusion off worse, ratio scale said to be not measurably worse, with numbers
    cmp_ = res["comparison"]
    assert cmp_["fusion_off"]["indoor"]["vs_full"]["xy"]["worse"] is True
    assert cmp_["ratio_scale"]["indoor"]["vs_full"]["xy"]["worse"] is False
    assert "ratio scale, indoor, xy RMS: **not measurably worse**" in md
    # the realistic world: the paper preset beside the paper, the full system beside it
    assert "## Table I in the realistic world" in md
    real = res["real"]
    assert real["paper"]["indoor"]["xy"]["mean"] == pytest.approx(
        2.5 * real["full"]["indoor"]["xy"]["mean"])
    assert "| indoor x/y | 0.069 | 0.0816 / 0.0824 (1.18x) | 0.0326 / 0.0330 | 0.40 |" in md
    # about the hover's mean (the paper's outdoor figure), beside the preset's ratio to it
    assert "| outdoor x/y | 0.44 | 0.8160 / 0.8240 (1.85x) | 0.3264 / 0.3296 | 0.40 | " \
        "3 of 3, 3 of 3 | 0.4896 / 0.1958 (1.11x) |" in md
    assert real["paper"]["outdoor"]["about_mean"]["xy"]["median"] == pytest.approx(0.4896)
    # ablation: imu alone adds (2.5 - 1) / (4 - 1) = 0.5 of the realistic world's variance
    assert res["ablation"]["imu"]["indoor"]["share"]["xy"] == pytest.approx(0.5, rel=1e-6)
    assert res["ablation"]["baro"]["indoor"]["share"]["xy"] == pytest.approx(0.0, abs=1e-9)
    assert "## Ablation: each group of realism effects alone" in md
    # every flight with its seed and the command that reproduces it
    assert len(res["runs"]) == 66  # the plan above: 66 flights (five ablation groups)
    for r in res["runs"]:
        assert r["command"].startswith("sitl run --scenario ") and f"--seed {r['seed']}" in \
            r["command"]
        assert f"`{r['command']}`" in md or r["group"] == "fig7" and r["command"] in md
    assert "(< 20 cm)" in md  # the z push against the paper's claim
    assert res["meta"]["flights"] == 66 and res["meta"]["wall_s"] >= 0


def test_a_runner_exception_is_a_failed_flight(tmp_path):
    def broken(spec, runs_dir):
        raise OSError("no such file")

    specs = ex.plan(tmp_path, seeds=1, groups=("table1",))
    rs = ex.run_all(specs, tmp_path / "runs", jobs=2, runner=broken)
    assert [r.status for r in rs] == ["failed", "failed"]
    assert "no such file" in rs[0].reason


def test_a_rerun_takes_the_finished_flights_and_flies_the_rest(tmp_path):
    # GIVEN the two Table I flights (on copies of their scenario files: one is changed
    #       below), one flown, the other ended by a runner error
    from dataclasses import replace

    specs = []
    for s in ex.plan(tmp_path, seeds=1, groups=("table1",)):
        copy = tmp_path / f"{s.run_id}.json"
        copy.write_text(Path(s.scenario).read_text())
        specs.append(replace(s, scenario=str(copy)))
    calls, killed = [], []

    def counting(spec, runs_dir):
        calls.append(spec.run_id)
        if spec.env == "indoor" and not killed:
            killed.append(spec.run_id)
            raise OSError("killed")
        return ex.RunResult(spec, "ok", "", 12.5, str(runs_dir / spec.run_id),
                            {"hover_rms_m": {"xy": 0.01 * spec.seed}}, ("a note",),
                            {"scale": {"rms_pct": float("nan")}})

    first = ex.run_all(specs, tmp_path / "runs", jobs=1, runner=counting, resume=True)
    assert sorted(r.status for r in first) == ["failed", "ok"]
    # a flight a signal stopped (the run's own Ctrl-C) leaves no marker either
    stopped = ex.RunResult(specs[0], "failed", "sitl run exit 130: stopped", 3.0,
                           str(tmp_path / "runs" / specs[0].run_id),
                           extra={"interrupted": True})
    again = ex.run_all(specs[:1], tmp_path / "runs2", jobs=1,
                       runner=lambda spec, d: stopped, resume=True)
    assert again[0].status == "failed"
    assert not (tmp_path / "runs2" / specs[0].run_id / DONE_MARKER).exists()
    # WHEN the same plan runs again into the same DIR
    calls.clear()
    again = ex.run_all(specs, tmp_path / "runs", jobs=1, runner=counting, resume=True)
    # THEN only the flight without a finished result flies; the other's result is kept
    assert calls == [s.run_id for s in specs if s.env == "indoor"]
    kept = next(r for r in again if r.spec.env == "outdoor")
    assert kept.status == "ok" and kept.wall_s == 12.5 and kept.notes == ("a note",)
    assert kept.report == {"hover_rms_m": {"xy": 0.01}}
    assert math.isnan(kept.extra["scale"]["rms_pct"]) and kept.extra["resumed"] is True
    # a changed scenario file is another flight, and without resume everything flies
    calls.clear()
    sc = next(s for s in specs if s.env == "outdoor").scenario
    Path(sc).write_text(Path(sc).read_text().replace('"seed"', '"seed" ', 1))
    ex.run_all(specs, tmp_path / "runs", jobs=1, runner=counting, resume=True)
    assert calls == [s.run_id for s in specs if s.env == "outdoor"]
    calls.clear()
    ex.run_all(specs, tmp_path / "runs", jobs=1, runner=counting)
    assert sorted(calls) == sorted(s.run_id for s in specs)


def test_env_flies_one_environments_rows_and_names_the_other_not_run(tmp_path):
    """GIVEN --env indoor WHEN the experiments run THEN no outdoor flight flies, the
    outdoor rows read "not run", and the command recorded says --env indoor."""
    flown: list[str] = []

    def runner(spec, runs_dir):
        flown.append(spec.run_id)
        return fake_runner(spec, runs_dir)

    args = argparse.Namespace(out=str(tmp_path), seeds=2, quick=False, jobs=2,
                              only="table1,real,fig7", timeout=10.0, env="indoor")
    assert ex.run_experiments(args, runner=runner) == 0
    assert flown and not [f for f in flown if "outdoor" in f]
    assert {f for f in flown if f.startswith("table1-")} == {"table1-indoor-s1",
                                                             "table1-indoor-s2"}
    assert any(f.startswith("fig7-") for f in flown)  # not an environment's row: flies
    res = json.loads((tmp_path / "results.json").read_text())
    assert res["meta"]["envs"] == ["indoor"] and "--env indoor" in res["meta"]["command"]
    assert "| outdoor x/y | 0.44 | not run |" in (tmp_path / "results.md").read_text()


@pytest.mark.parametrize("env", ["attic", ","])
def test_unknown_env_is_a_usage_error(tmp_path, env, capsys):
    args = argparse.Namespace(out=str(tmp_path), seeds=1, quick=False, jobs=1,
                              only="table1", timeout=10.0, env=env)
    assert ex.run_experiments(args, runner=fake_runner) == 2
    err = capsys.readouterr().err
    assert "--env: unknown environment" in err and "choose from indoor, outdoor" in err
    assert not (tmp_path / "results.md").exists()


def test_unknown_experiment_is_a_usage_error(tmp_path):
    r = subprocess.run([sys.executable, "-m", "sitl.launcher", "experiments", "--out",
                        str(tmp_path), "--only", "table9"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "sitl: error: --only: unknown experiment table9; choose from "
        "table1, fig6, fig7, fig10, fusion_off, ratio_scale, real, ablation"]


def test_quick_flights_fill_table1(tmp_path):
    """The flight part, smoke-sized: `sitl experiments --quick --only table1,fig6` (two
    short camera hovers side by side, about 1.5 min on two cores)."""
    r = subprocess.run([sys.executable, "-m", "sitl.launcher", "experiments", "--out",
                        str(tmp_path), "--quick", "--only", "table1,fig6"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads((tmp_path / "results.json").read_text())
    md = (tmp_path / "results.md").read_text()
    assert {r_["id"] for r_ in res["runs"]} == {"table1-indoor-s1", "table1-outdoor-s1"}
    # every flight counts: a failed one fails this test unless it is an expected failure
    # stated above with its own bound
    for run in res["runs"]:
        if run["id"] in EXPECTED_FAILURES and run["status"] != "ok":
            why, check = EXPECTED_FAILURES[run["id"]]
            assert callable(check) and check(run), (run["id"], why, run["reason"])
        else:
            assert run["status"] == "ok", f"{run['id']}: {run['status']}: {run['reason']}"
    indoor = res["table1"]["indoor"]
    assert indoor["ok"] == 1, indoor["not_counted"]
    assert 0.0 < indoor["xy"]["mean"] < PAPER_XY_INDOOR and 0.0 < indoor["z"]["mean"] < 0.02
    out = res["table1"]["outdoor"]
    if "table1-outdoor-s1" not in EXPECTED_FAILURES:
        assert out["ok"] == 1, out["not_counted"]
        assert 0.0 < out["xy"]["mean"] < PAPER_XY_OUTDOOR
        assert 0.0 < out["z"]["mean"] < PAPER_Z_OUTDOOR
    for run in res["runs"]:
        assert (tmp_path / "runs" / run["id"] / "report.json").exists()
        assert run["command"] in md
    assert res["meta"]["quick"] and res["meta"]["wall_s"] > 0  # (timing: in results.md)
    assert (tmp_path / "fig6_reference_model.png").exists()


def test_the_papers_table_is_what_the_experiments_compare_with():
    assert ex.PAPER_TABLE1["indoor"]["xy"] == PAPER_XY_INDOOR
    assert ex.PAPER_TABLE1["outdoor"]["xy"] == PAPER_XY_OUTDOOR
    assert ex.PAPER_TABLE1["outdoor"]["z"] == PAPER_Z_OUTDOOR


def test_flights_in_parallel_never_get_the_same_port(tmp_path, monkeypatch):
    """GIVEN a kernel that hands the same free port to two probes in a row (as it may to
    two flights started side by side, each probing before its children bind) WHEN two
    flights take their ports THEN the second gets another one: free_port claims what it
    hands out, machine-wide (a file per port), until the child has bound it."""
    import tempfile

    from sitl import launcher

    monkeypatch.setattr(tempfile, "gettempdir", lambda: str(tmp_path))
    given = iter([45001, 45001, 45001, 45002, 45001, 45003])

    class FakeSocket:
        def __init__(self, *a):
            self.port = next(given)

        def __enter__(self):
            return self

        def __exit__(self, *a):
            return False

        def bind(self, addr):
            assert addr == ("127.0.0.1", 0)

        def getsockname(self):
            return ("127.0.0.1", self.port)

    monkeypatch.setattr(launcher.socket, "socket", FakeSocket)
    assert [launcher.free_port(), launcher.free_port(), launcher.free_port()] == [
        45001, 45002, 45003]


def test_a_failed_vslam_init_says_what_the_companion_said(tmp_path):
    log = tmp_path / "companion.log"
    log.write_text("2026 companion INFO VSLAM init accepted\n"
                   "2026 companion INFO VSLAM init: two-view map failed (too few points)\n"
                   "2026 companion INFO VSLAM init: two-view map failed (no geometry)\n")
    assert ex._vslam_init_detail(log) == ("; the companion: VSLAM init: two-view map failed "
                                          "(no geometry) (2 attempts)")
    assert ex._vslam_init_detail(tmp_path / "missing.log") == ""


def _scale_run(seed, conv_s, err_pct, ok=True, xy=0.05):
    spec = ex.RunSpec(f"table1-indoor-s{seed}", "table1", "indoor", "s.json", seed, env="indoor")
    rep = {"scale": {"converged_after_s": conv_s, "error_pct": err_pct},
           "hover_rms_m": {"x": xy, "y": xy, "z": 0.01, "xy": xy}}
    return ex.RunResult(spec, "ok" if ok else "crashed", "" if ok else "ground contact", 1.0,
                        "out", rep)


def test_the_scale_is_reported_as_a_distribution_over_the_seeds():
    # GIVEN five seeds: three converge within 2 s, one late, one never; one more crashed
    runs = [_scale_run(1, 0.4, 0.5), _scale_run(2, 1.9, 1.0), _scale_run(3, 0.3, 0.2),
            _scale_run(4, 6.5, 1.5), _scale_run(5, math.nan, 6.6),
            _scale_run(6, 0.3, 0.1, ok=False)]
    ok = [r for r in runs if r.ok]
    d = ex.scale_distribution(ok, len(runs))
    # THEN the share is over every flight (the crashed one misses too), the misses are named
    assert (d["within_2pct_in_2s"], d["of"]) == (3, 6)
    assert d["share_within_2pct_in_2s"] == pytest.approx(0.5)
    assert [m["seed"] for m in d["misses"]] == [4, 5]
    assert d["converged_2pct_after_s"]["never"] == 1
    assert d["converged_2pct_after_s"]["worst"] == pytest.approx(6.5)
    assert d["error_end_pct"]["median"] == pytest.approx(1.0)
    assert d["error_end_pct"]["worst"] == pytest.approx(6.6)


@pytest.mark.parametrize("values, median, iqr, worst, n", [
    ([1.0, 2.0, 3.0, 4.0, 5.0], 3.0, 2.0, 5.0, 5),
    ([0.5], 0.5, 0.0, 0.5, 1),
    ([math.nan, 2.0, math.inf, 4.0], 3.0, 1.0, 4.0, 2),
])
def test_distribution_median_spread_worst(values, median, iqr, worst, n):
    d = ex.distribution(values)
    assert (d["median"], d["iqr"], d["worst"], d["n"]) == pytest.approx((median, iqr, worst, n))


def test_results_md_has_the_seed_distribution_and_names_the_misses(tmp_path):
    runs = [_scale_run(s, 0.4 if s != 3 else 5.0, 0.5, xy=0.05 if s != 2 else 0.2)
            for s in (1, 2, 3)]
    summary = ex.summarise(runs, None)
    md = ex.results_markdown(summary, runs, {"command": "sitl experiments"}, tmp_path)
    assert "| indoor | 3 | 0.50 / 0.00 / 0.50 | 0.40 / 2.30 / 5.00 | 2 of 3 (67 %) |" in md
    assert "| 4.00 |" in md  # worst x/y over the median's
    assert "- indoor, seed 3: scale within 2 % only after 5.00 s" in md
