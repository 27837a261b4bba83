"""Flying the fault cases: one case's stack, driver and link proxy (:func:`fly_case`), its
checks (:func:`evaluate`), and every case in turn (:func:`run_cases`)."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from sim.airframe import autopilot_params, load_airframe
from sim.realism import IDEAL
from sim.scenario import load_scenario
from sitl.faults.case import CaseResult, Check, FaultCase, holds
from sitl.faults.driver import FaultDriver, ProcessControl
from sitl.faults.flight import Flight, common_checks, load_flight
from sitl.faults.table import write_table
from sitl.launcher import (
    CAMERA_INIT_S,
    TLOG_BASE_USEC,
    Child,
    LaunchError,
    Ports,
    StackOptions,
    free_port,
    home_params,
    start_stack,
)
from sitl.report import build_report


def _scan_tracebacks(out: Path) -> list[str]:
    bad = []
    for p in sorted(out.glob("*.log")):
        try:
            if "Traceback (most recent call last)" in p.read_text(errors="replace"):
                bad.append(p.name)
        except OSError:
            pass
    return bad


def fly_case(case: FaultCase, out: Path, sampler_period_s: float = 0.0,
             on_sample: Callable[[float, list[Child]], None] | None = None) -> Flight:
    """Fly one case into ``out`` and load what it left behind (no checks yet)."""
    out.mkdir(parents=True, exist_ok=True)
    scen = out / "scenario.json"
    scen.write_text(json.dumps(case.scenario, indent=1))
    sc = load_scenario(scen)
    camera = case.vision == "camera"
    if camera:
        sc = sc.with_overrides(init_s=CAMERA_INIT_S)
    af = load_airframe(sc.airframe)
    params = autopilot_params(af)
    params.update({"MIS_TAKEOFF_ALT": sc.takeoff_alt_m, **home_params(sc), **case.params})
    ports = Ports.isolated()
    proxy_port = free_port(socket.SOCK_DGRAM) if case.proxy else 0
    opt = StackOptions(
        # the fault cases' pass bounds were set in the ideal world (issue 14 moved every
        # `sitl run` to the realistic one): they fly it explicitly
        realism=IDEAL,
        speed=0.0, sync_clients=2 + (1 if case.proxy else 0),
        sim_extra=("--scenario", str(scen)) + (("--camera-rate-hz", "10") if camera else ())
        + case.sim_extra,
        autopilot_extra=("--tlog-base-usec", str(TLOG_BASE_USEC)),
        mocap_extra=("--rate-hz", "10", "--noise-m", "0.01", "--latency", "0.05")
        + (("--autopilot", f"127.0.0.1:{proxy_port}") if case.proxy else ()),
        vision=case.vision,
        companion_extra=("--latency", "0.05", "--rate-hz", "10") + case.companion_extra)
    children: list[Child] = []
    procs = ProcessControl(children, out)
    error = ""
    wall0 = time.monotonic()
    driver: FaultDriver | None = None
    exits: dict[str, int | None] = {}
    try:
        start_stack(sc, params, ports, out, opt, children)
        if case.proxy:
            loss, lat = case.proxy
            px = Child("link_proxy", [
                sys.executable, "-m", "sitl.link_proxy", "--listen", f"127.0.0.1:{proxy_port}",
                "--autopilot", f"127.0.0.1:{ports.onboard_bind}", "--sync",
                f"127.0.0.1:{ports.sync}", "--loss", str(loss), "--latency", str(lat),
                "--seed", str(sc.seed + 104729), "--stats-out", str(out / "link_proxy.json")],
                out / "link_proxy.log")
            children.append(px)
            px.wait_line("link_proxy: ready", 60)
        sampler = (lambda t: on_sample(t, children)) if on_sample is not None else None
        driver = FaultDriver(sc, ports, case.actions, camera, procs, sampler,
                             sampler_period_s or 10.0)
        print(f"sitl faults: {case.name}: flying (logs in {out})", file=sys.stderr, flush=True)
        driver.serve(ports.sync)
        children[0].proc.wait(timeout=120)
    except (LaunchError, OSError, subprocess.TimeoutExpired) as exc:
        failed = [c for c in children if c.proc.poll() not in (None, 0)
                  and c not in procs.killed]
        error = str(exc) + "".join(f"\n{c.name} failed (exit {c.proc.returncode}):\n{c.tail()}"
                                   for c in failed)
    except KeyboardInterrupt:
        for c in reversed(children):
            c.stop()
        raise
    except Exception as exc:  # noqa: BLE001 - a broken case fails its row, not the table
        error = f"{type(exc).__name__}: {exc}"
    finally:
        deadline = time.monotonic() + 15.0
        for c in children:
            if c in procs.killed:
                continue
            try:
                c.proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
            key = c.name if c.name not in exits else f"{c.name} (restarted)"
            exits[key] = c.proc.poll()
        for c in reversed(children):
            c.stop()
    wall = time.monotonic() - wall0
    report: dict[str, Any] = {}
    if (out / "truth.npz").exists() and (out / "flight.tlog").exists():
        try:
            report = build_report(sc, out / "truth.npz", out / "flight.tlog", case.vision, wall,
                                  out / "companion.npz" if camera else None)
        except (ValueError, KeyError, IndexError, OSError) as exc:
            error = error or f"report: {exc}"
    report["wall_time_s"] = wall
    (out / "report.json").write_text(json.dumps(report, indent=2, default=str))
    f = Flight(case, sc, params, out, report, error, driver.log if driver else [], exits,
               _scan_tracebacks(out))
    load_flight(f)
    return f



def evaluate(f: Flight) -> CaseResult:
    """The case's own checks, then the common ones."""
    checks: list[Check] = []
    if f.case.check is not None and f.t.size:
        try:
            checks += f.case.check(f)
        except (ValueError, IndexError, KeyError) as exc:
            checks.append(holds("case checks could run", False, f"{type(exc).__name__}: {exc}"))
    checks += common_checks(f)
    return CaseResult(f.case, tuple(checks), float(f.t[-1]) if f.t.size else 0.0,
                      float(f.report.get("wall_time_s", 0.0)))


def run_cases(cases: Sequence[FaultCase], out: Path) -> list[CaseResult]:
    """Fly and check each case in ``out/<name>``; writes the table after each one."""
    results: list[CaseResult] = []
    for case in cases:
        res = evaluate(fly_case(case, out / case.name))
        results.append(res)
        print(f"sitl faults: {case.name}: {'pass' if res.passed else 'FAIL'} "
              f"({res.sim_time_s:.0f} s sim, {res.wall_time_s:.0f} s wall)", file=sys.stderr,
              flush=True)
        write_table(results, out)
    return results

