"""The plan of ``sitl experiments``: which flights (scenarios, seeds, switches) make each
experiment, the paper's values they are compared with, and :class:`RunSpec`, one flight
with the ``sitl run`` command that flies it. Pure: writes the derived scenario and parameter
files under the output directory, flies nothing."""

from __future__ import annotations

import json
import shlex
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sim.airframe import resolve_data_file

# The source checkout, when this runs from one: commands in results.md are shown relative to
# it and the commit is read from it. No data is read through it: the scenarios are found by
# sim.airframe.resolve_data_file (the working directory, then the packaged copies).
REPO = Path(__file__).resolve().parents[2]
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
#: the environments of Table I (and of the rows flown beside it)
ENVS = ("indoor", "outdoor")
GROUPS = ("table1", "fig6", "fig7", "fig10", "fusion_off", "ratio_scale", "real", "ablation")
#: the realistic world of the ``real`` and ``ablation`` groups (issue 14)
REAL_PROFILE = "pelican_real"
#: the ideal world, which ``sitl run`` no longer flies by default: the ideal-world rows
#: (Table I's ``table1``, the comparison rows, Fig. 7, Fig. 10) ask for it explicitly
IDEAL_WORLD = ("--world=ideal",)  # as a sweep spec's run.world writes it
#: the ablation's rows: one group of the profile's effects alone (``--realism-only``)
ABLATION_GROUPS = ("imu", "baro", "mag", "camera", "vehicle")
QUICK_HOVER_S = 8.0
QUICK_EVENT_AT_S = 3.0
QUICK_RECOVERY_S = 7.0
COMPARISON_LAND_TIMEOUT_S = 15.0  # the scenarios' default is 30 s
FIG7_SCALE_BAND = 0.05  # Fig. 7's own convergence band (the report's converged_after_s uses 2 %)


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
    run_args: tuple[str, ...] = ()  # more ``sitl run`` options (--realism, --preset, ...)

    def argv(self, out_dir: Path) -> list[str]:
        """The ``sitl run`` arguments that fly this run into ``out_dir``."""
        a = ["run", "--scenario", self.scenario, "--vision", "camera", "--seed",
             str(self.seed), "--isolated", "--out", str(out_dir)]
        if self.params_file:
            a += ["--params", self.params_file]
        a += [f"--companion-arg={c}" for c in self.companion_args]
        return a + list(self.run_args)

    def command(self, out_dir: Path) -> str:
        """The shell command that reproduces this run (from the repository root)."""
        return "sitl " + " ".join(shlex.quote(_rel(x)) for x in self.argv(out_dir))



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
        runs += [RunSpec(f"table1-{env}-s{s}", "table1", env, hover[env], s, env=env,
                         run_args=IDEAL_WORLD)
                 for env in ("indoor", "outdoor") for s in range(1, n + 1)]
    if "fusion_off" in groups:
        par_dir.mkdir(parents=True, exist_ok=True)
        pf = par_dir / "fusion_off.json"
        pf.write_text(json.dumps({"OBS_FUSION": 0}) + "\n")
        runs += [RunSpec(f"fusion_off-{env}-s{s}", "fusion_off", env, cmp_hover[env], s,
                         params_file=str(pf), env=env, run_args=IDEAL_WORLD)
                 for env in envs for s in range(1, n + 1)]
    if "ratio_scale" in groups:
        runs += [RunSpec(f"ratio_scale-{env}-s{s}", "ratio_scale", env, cmp_hover[env], s,
                         companion_args=("--scale-mode=ratio",), env=env,
                         run_args=IDEAL_WORLD)
                 for env in envs for s in range(1, n + 1)]
    real = ("--realism", REAL_PROFILE)
    if "real" in groups:
        # Table I in the realistic world: this project's design and the paper's (--preset
        # paper), on the same seeds
        for env in envs:
            for s in range(1, n + 1):
                runs.append(RunSpec(f"real-full-{env}-s{s}", "real_full", env, hover[env], s,
                                    env=env, run_args=real))
                runs.append(RunSpec(f"real-paper-{env}-s{s}", "real_paper", env, hover[env], s,
                                    env=env, run_args=(*real, "--preset", "paper")))
    if "ablation" in groups:
        # each group of effects alone, the full system flying: its share of the error
        runs += [RunSpec(f"ablation-{g}-{env}-s{s}", f"ablation_{g}", g, hover[env], s, env=env,
                         run_args=(*real, "--realism-only", g))
                 for g in ABLATION_GROUPS for env in envs for s in range(1, n + 1)]
    if "fig7" in groups:
        hs = QUICK_HOVER_S if quick else FIG7_HOVER_S
        for h in FIG7_HEIGHTS_M:
            cm = int(round(h * 100))
            sc = _write_scenario(SCENARIOS["indoor"], sc_dir, f"fig7_h{cm}cm",
                                 takeoff_alt_m=h, hover_s=hs)
            runs.append(RunSpec(f"fig7-h{cm}cm-s1", "fig7", f"{h:.1f} m", sc, 1,
                                run_args=IDEAL_WORLD))
    if "fig10" in groups:
        for name in ("push_y", "pull_hold", "push_z"):
            sc = (_quick_disturbance(SCENARIOS[name], sc_dir, f"quick_{name}") if quick
                  else scenario_ref(SCENARIOS[name]))
            runs.append(RunSpec(f"fig10-{name}-s1", "fig10", name, sc, 1,
                                run_args=IDEAL_WORLD))
    return runs

