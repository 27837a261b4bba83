"""`docker compose up` for real (issue 18): the stack in containers, flown from the host.

GIVEN a Docker engine (CI's .ci/run installs and starts Debian's; without one the test
     skips only with the reason .ci/run printed, MONOFLIGHT_DOCKER_UNAVAILABLE, and fails
     otherwise), Compose v2 (scripts/compose-v2: Debian trixie's, pinned) and Debian's
     Compose 1.29 (`docker-compose`)
WHEN the image is built (scripts/docker-build: python:3.11-slim when Docker Hub answers,
     else the Debian base made from the Debian mirror; in CI the build .ci/run started in
     the background), compose.yaml is brought up with Compose v2 under a project name of
     its own with the host's ports on free loopback ports, and `gcs` on the host flies mode
     ALTCTL, arm, takeoff 1.4 m, vslam init, a waypoint and land
THEN the vehicle takes off, the map is made and the scale converges as in the Table I
     flights (within 2 % 2 s after the map), the waypoint's displacement is flown (the
     sim's truth record, in the volume), the landing is seen and the vehicle disarmed
     within 20 s of `gcs land`, the dashboard (the host's view through the router, and the
     dashboard service's own terminal) shows vehicle 1, the autopilot's `.tlog` in the
     volume holds the flight, and `down -v` leaves no container, network or volume.
     Both Composes accept compose.yaml (alone and with docker/compose.eclipse-zenoh.yaml),
     and Compose 1.29 brings the same stack up until the lockstep runs and down again,
     leaving nothing behind.

Deselect with `-m "not docker"`; `make docker-test` runs it alone.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gcs_cli.metrics import at_or_after, scale_convergence, true_scale
from sitl.ports import free_port
from wire.tlog import read_tlog

pytestmark = pytest.mark.docker

ROOT = Path(__file__).resolve().parents[2]
PY = sys.executable
LAND_BOUND_S = 20.0  # the landing seen and the vehicle disarmed after `gcs land` [s, wall]
# gcs's own wait for a manoeuvre [s, wall]: room for the lockstep at a twentieth of real
# time (two cores under a load average of 20 gave 0.05 x); the bounds are asserted apart
MOTION_TIMEOUT_S = 400.0
SCALE_BOUND_PCT = 2.0  # Table I: the scale within 2 % 2 s after the map
WAYPOINT_BOUND_M = 0.20  # the true displacement against the commanded one [m]


@dataclass
class Flight:
    """What the flight gave: gcs answers, files from the volume, times, leftovers."""

    answers: dict[str, dict[str, Any]] = field(default_factory=dict)
    dashboard: dict[str, Any] = field(default_factory=dict)
    dashboard_log: str = ""
    data: Path = Path()
    build_s: float = float("nan")
    up_s: float = float("nan")
    left: dict[str, list[str]] = field(default_factory=dict)
    compose: list[str] = field(default_factory=list)
    phases_s: dict[str, float] = field(default_factory=dict)  # wall time per phase [s]


def _run(argv: list[str], timeout_s: float, env: dict[str, str] | None = None,
         check: bool = True) -> subprocess.CompletedProcess[str]:
    r = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=timeout_s)
    if check and r.returncode != 0:
        pytest.fail(f"{' '.join(argv)}: exit {r.returncode}\n{r.stdout[-3000:]}\n"
                    f"{r.stderr[-3000:]}")
    return r


def _engine() -> None:
    reason = os.environ.get("MONOFLIGHT_DOCKER_UNAVAILABLE")
    if reason:
        pytest.skip(f"this machine cannot run a Docker engine: {reason}")
    if shutil.which("docker") is None:
        pytest.fail("no docker command: run scripts/docker-engine (or .ci/run), or "
                    "deselect with -m 'not docker'")
    r = subprocess.run(["docker", "info"], capture_output=True, text=True, timeout=60)
    if r.returncode != 0:
        # the engine went away since .ci/run started it (or was never started here): start
        # it as .ci/run does; a machine that cannot run one is told apart by the exit 3
        up = subprocess.run([str(ROOT / "scripts" / "docker-engine")], capture_output=True,
                            text=True, timeout=900)
        if up.returncode == 3:
            pytest.skip(f"this machine cannot run a Docker engine: {up.stderr.strip()}")
        r = subprocess.run(["docker", "info"], capture_output=True, text=True, timeout=60)
    if r.returncode != 0:
        pytest.fail("no Docker engine answers: run scripts/docker-engine (or .ci/run), or "
                    f"deselect with -m 'not docker' ({r.stderr.strip()[-300:]})")


def _compose_v2() -> list[str]:
    """Compose v2, standalone: the binary scripts/compose-v2 fetches (pinned), else the
    `docker compose` plug-in when that is v2."""
    r = subprocess.run([str(ROOT / "scripts" / "compose-v2")], capture_output=True, text=True,
                       timeout=600)
    if r.returncode == 0:
        argv = [r.stdout.strip().splitlines()[-1]]
    else:
        argv = ["docker", "compose"]
    v = subprocess.run([*argv, "version", "--short"], capture_output=True, text=True,
                       timeout=60)
    if v.returncode != 0 or not v.stdout.strip().lstrip("v").startswith("2."):
        pytest.fail(f"no Compose v2: scripts/compose-v2 said {r.stderr.strip()[-500:]!r} and "
                    f"`docker compose version` {(v.stdout + v.stderr).strip()[-200:]!r}")
    return argv


def _compose_1_29() -> list[str]:
    """Debian bookworm's Compose 1.29 (`docker-compose`, scripts/docker-engine installs it)."""
    if shutil.which("docker-compose") is None:
        pytest.fail("no docker-compose (Debian's Compose 1.29): run scripts/docker-engine")
    v = _run(["docker-compose", "version", "--short"], 60).stdout.strip()
    if not v.startswith("1."):
        pytest.fail(f"docker-compose is {v}, not Debian's Compose 1.29")
    return ["docker-compose"]


def _gcs(port: int, *args: str, timeout_s: float = 60.0, check: bool = True) -> dict[str, Any]:
    """`gcs --json ... ARGS` against the stack; its answer. ``timeout_s``: gcs's own
    ``--timeout`` (a loaded machine slows the sim: the commands' defaults are for an idle
    one); the land's 20 s bound is asserted on its ``elapsed_s``."""
    r = _run([PY, "-m", "gcs_cli", "--json", "--timeout", str(timeout_s), "--connect",
              f"udpout://127.0.0.1:{port}", *args], timeout_s + 60, check=False)
    try:
        out = json.loads(r.stdout.strip().splitlines()[-1])
    except (IndexError, json.JSONDecodeError):
        pytest.fail(f"gcs {' '.join(args)}: exit {r.returncode}, no JSON answer\n"
                    f"{r.stdout[-2000:]}\n{r.stderr[-2000:]}")
    if check and (r.returncode != 0 or not out.get("ok")):
        pytest.fail(f"gcs {' '.join(args)}: {out}\n{r.stderr[-2000:]}")
    return out


def _wait_ready(port: int, deadline_s: float) -> dict[str, Any]:
    """Until `gcs status` says the lockstep runs: the autopilot's attitude is good (the sim
    steps it) and the companion reports (its sync client is in)."""
    last = ""
    while time.monotonic() < deadline_s:
        r = _run([PY, "-m", "gcs_cli", "--json", "--timeout", "10", "--connect",
                  f"udpout://127.0.0.1:{port}", "status"], 60, check=False)
        if r.returncode == 0:
            st = json.loads(r.stdout.strip().splitlines()[-1])
            if (st.get("health") or {}).get("attitude_ok") and st.get("vslam"):
                return st
            last = r.stdout.strip()[-300:]
        else:
            last = r.stderr.strip()[-300:]
    pytest.fail(f"the containerised stack did not get ready: {last}")


def _wait_tracking(port: int, deadline_s: float) -> dict[str, Any]:
    last: dict[str, Any] = {}
    while time.monotonic() < deadline_s:
        last = _gcs(port, "vslam", "status")
        if last.get("state") == "tracking":
            return last
    pytest.fail(f"VSLAM not tracking: {last}")


def _leftovers(project: str) -> dict[str, list[str]]:
    label = f"label=com.docker.compose.project={project}"
    out = {}
    for kind, argv in (("containers", ["docker", "ps", "-a", "-q", "--filter", label]),
                       ("networks", ["docker", "network", "ls", "-q", "--filter", label]),
                       ("volumes", ["docker", "volume", "ls", "-q", "--filter", label])):
        out[kind] = _run(argv, 60).stdout.split()
    return out


def _report_phases(phases: dict[str, Any]) -> None:
    """Append the wall time of each phase [s] (and which Compose) as one JSON line to the
    file named by MONOFLIGHT_DOCKER_TIMES (CI's per-phase figures), when it is set."""
    path = os.environ.get("MONOFLIGHT_DOCKER_TIMES")
    if path:
        with open(path, "a") as out:
            out.write(json.dumps({k: round(v, 2) if isinstance(v, float) else v
                                  for k, v in phases.items()}) + "\n")


@pytest.fixture(scope="module")
def image() -> float:
    """The image built (or the background build of .ci/run waited for); its wall time [s]."""
    _engine()
    t0 = time.monotonic()
    _run([str(ROOT / "scripts" / "docker-build")], 1500)
    return time.monotonic() - t0


def _stack_env() -> tuple[int, dict[str, str]]:
    """The host's ports on free loopback ports: (gcs UDP port, the compose environment)."""
    gcs_port, zenoh_port = free_port(socket.SOCK_DGRAM), free_port()
    return gcs_port, {**os.environ, "MONOFLIGHT_GCS_PORT": str(gcs_port),
                      "MONOFLIGHT_ZENOH_PORT": str(zenoh_port)}


@pytest.fixture(scope="module")
def flight(image: float, tmp_path_factory: pytest.TempPathFactory) -> Flight:
    f = Flight(compose=_compose_v2())
    f.build_s = f.phases_s["image"] = image
    gcs_port, zenoh_port = free_port(socket.SOCK_DGRAM), free_port()
    project = f"mftest{os.getpid()}"
    # the ideal world (the stack's default is the realistic one, MONOFLIGHT_WORLD=real):
    # the scale's 2 % bound is the ideal world's Table I figure
    env = {**os.environ, "MONOFLIGHT_GCS_PORT": str(gcs_port),
           "MONOFLIGHT_ZENOH_PORT": str(zenoh_port), "MONOFLIGHT_WORLD": "ideal"}
    compose = [*f.compose, "-p", project, "-f", str(ROOT / "compose.yaml")]
    data = tmp_path_factory.mktemp("volume")
    try:
        t0 = time.monotonic()
        _run([*compose, "up", "-d", "--no-build"], 300, env)
        _wait_ready(gcs_port, time.monotonic() + 300)
        f.up_s = f.phases_s["up"] = time.monotonic() - t0
        t0 = time.monotonic()
        g = f.answers
        g["mode"] = _gcs(gcs_port, "mode", "ALTCTL")
        g["arm"] = _gcs(gcs_port, "arm")
        g["takeoff"] = _gcs(gcs_port, "takeoff", "--alt", "1.4", timeout_s=MOTION_TIMEOUT_S)
        g["vslam_init"] = _gcs(gcs_port, "vslam", "init", timeout_s=MOTION_TIMEOUT_S)
        g["tracking"] = _wait_tracking(gcs_port, time.monotonic() + MOTION_TIMEOUT_S)
        g["before_goto"] = _gcs(gcs_port, "status")
        g["goto"] = _gcs(gcs_port, "goto", "1", "0.5", "-1.4", timeout_s=MOTION_TIMEOUT_S)
        r = _run([PY, "-m", "gcs_cli", "dashboard", "--once", "--json", "--wait", "2",
                  "--zenoh-mode", "client", "--zenoh-connect",
                  f"tcp/127.0.0.1:{zenoh_port}"], 120)
        f.dashboard = json.loads(r.stdout)
        g["land"] = _gcs(gcs_port, "land", timeout_s=MOTION_TIMEOUT_S,
                         check=False)  # asserted by the tests
        g["after"] = _gcs(gcs_port, "status", check=False)
        dash_id = _run([*compose, "ps", "-q", "dashboard"], 60, env).stdout.strip()
        f.dashboard_log = _run(["docker", "logs", dash_id], 60).stdout
        f.phases_s["flight"] = time.monotonic() - t0
    finally:
        t0 = time.monotonic()
        # stop (SIGTERM): the sim writes its truth record, the companion its record; the
        # volume's files are copied out however far the flight got
        _run([*compose, "stop", "-t", "60"], 300, env, check=False)
        ap_id = _run([*compose, "ps", "-a", "-q", "autopilot_shim"], 60, env,
                     check=False).stdout.strip()
        if ap_id:
            _run(["docker", "cp", f"{ap_id}:/data/.", str(data)], 120, check=False)
        f.data = data
        r = _run([*compose, "logs", "--no-color"], 120, env, check=False)
        (data / "compose.log").write_text(r.stdout + r.stderr)
        _run([*compose, "down", "-v", "--remove-orphans", "-t", "30"], 300, env, check=False)
        f.left = _leftovers(project)
        f.phases_s["down"] = time.monotonic() - t0
        _report_phases({"compose": f.compose[0], **f.phases_s, **_flight_figures(f)})
    return f


def _truth(f: Flight) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    z = np.load(f.data / "truth.npz")
    cols = [str(c) for c in z["columns"]]
    d = z["data"]
    pos = d[:, [cols.index("n_m"), cols.index("e_m"), cols.index("d_m")]]
    return d[:, 0], pos, d[:, cols.index("on_ground")]


def _tlog(f: Flight) -> list[Any]:
    return read_tlog(f.data / "flight.tlog").records


def _tlog_events(f: Flight) -> dict[str, float]:
    """Sim times [s] of the go-to, of the land command and of the first disarmed HEARTBEAT
    after it. The tlog's record times are a fixed base plus sim time: the base is read off
    the autopilot's first ATTITUDE (its time_boot_ms is the autopilot's clock, the sim's,
    when sent; SCALED_PRESSURE carries its sample's time)."""
    base_us, ev = None, {}
    for rec in _tlog(f):
        m = rec.msg
        kind = m.get_type()
        if kind == "ATTITUDE" and m.get_srcComponent() == 1 and base_us is None:
            base_us = rec.time_usec - 1000 * int(m.time_boot_ms)
        if base_us is None:
            continue
        t_s = (rec.time_usec - base_us) * 1e-6
        if kind in ("COMMAND_LONG", "COMMAND_INT") and m.get_srcSystem() == 255:
            name = {192: "goto", 21: "land"}.get(int(m.command))
            if name and name not in ev:
                ev[name] = t_s
        elif (kind == "HEARTBEAT" and m.get_srcComponent() == 1 and "land" in ev
              and m.autopilot != 8 and not m.base_mode & 128 and "disarmed" not in ev):
            ev["disarmed"] = t_s
    return ev


def _estimate_at(f: Flight, t_s: float) -> np.ndarray:
    """The autopilot's LOCAL_POSITION_NED [m] last sent at or before sim time ``t_s``."""
    base_us, last = None, None
    for rec in _tlog(f):
        m = rec.msg
        if m.get_type() == "ATTITUDE" and m.get_srcComponent() == 1 and base_us is None:
            base_us = rec.time_usec - 1000 * int(m.time_boot_ms)
        if base_us is None or (rec.time_usec - base_us) * 1e-6 > t_s:
            continue
        if m.get_type() == "LOCAL_POSITION_NED" and m.get_srcComponent() == 1:
            last = np.array([m.x, m.y, m.z])
    assert last is not None, f"no LOCAL_POSITION_NED before {t_s} s"
    return last


def _flight_figures(f: Flight) -> dict[str, float]:
    """For the phases' report: the sim's real-time factor and the vehicle's time [s, sim]
    from `gcs land` to the disarm (NaN for what the volume's files do not hold)."""
    out = {"real_time_factor": _real_time_factor(f), "land_to_disarm_sim_s": float("nan")}
    if (f.data / "flight.tlog").is_file():
        ev = _tlog_events(f)
        if {"land", "disarmed"} <= set(ev):
            out["land_to_disarm_sim_s"] = ev["disarmed"] - ev["land"]
    return {k: round(v, 2) for k, v in out.items()}


def _real_time_factor(f: Flight) -> float:
    """Sim time over wall time of the whole run (the sim's truth record; NaN without it)."""
    if not (f.data / "truth.npz").is_file():
        return float("nan")
    z = np.load(f.data / "truth.npz")
    return float(z["steps"]) * 1e-3 / float(z["wall_s"])


def test_the_stack_flies_from_the_host_and_the_landing_is_seen_within_20_s(flight):
    g = flight.answers
    assert g["arm"]["armed"] is True
    # 1.4 m over the ground the autopilot read when it armed (the barometer's height of
    # the ground is not exactly 0)
    # (a sample of a wandering barometer height: the arm's reported ground is another)
    ground_d = g["arm"]["position_ned_m"][2]
    target_d = g["takeoff"]["target_ned_m"][2]
    assert abs(g["takeoff"]["position_ned_m"][2] - target_d) < 0.08
    assert abs(target_d - (ground_d - 1.4)) < 0.12
    land = g["land"]
    why = (f"{land}; the sim ran at {_real_time_factor(flight):.2f} x real time, load "
           f"average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    assert land.get("ok") and land["summary"].startswith("landed and disarmed"), why
    # 20 s at real time: the lockstep sim on a loaded machine runs slower than real time
    # (never differently), which stretches gcs's wall-clock wait by 1 / its real-time
    # factor; the 20 s of the vehicle's own (sim) time are asserted on the tlog below
    rtf = _real_time_factor(flight)
    stretch = 1.0 / min(1.0, rtf) if np.isfinite(rtf) and rtf > 0 else 1.0
    assert land["elapsed_s"] <= LAND_BOUND_S * stretch, why
    assert g["after"]["armed"] is False


def test_the_truth_flew_the_waypoint_landed_and_disarmed(flight):
    t, pos, on_ground = _truth(flight)
    ev = _tlog_events(flight)
    assert {"goto", "land", "disarmed"} <= set(ev), ev
    # Where the vehicle's estimate was when the go-to came (the tlog's LOCAL_POSITION_NED),
    # not the `gcs status` answered before it: that one may come while the estimate is
    # still settling onto the first vision fixes (on one CI run it said (0.15, 0.10) at
    # 18.0 s, and (-0.01, -0.01) at the go-to, 19.0 s).
    est0 = _estimate_at(flight, ev["goto"])
    commanded = np.array([1.0, 0.5, -1.4]) - est0
    i_goto, i_land = np.searchsorted(t, [ev["goto"], ev["land"]])
    flown = pos[i_land] - pos[i_goto]
    assert np.linalg.norm(flown[:2] - commanded[:2]) < WAYPOINT_BOUND_M, (flown, commanded)
    # heights above the start: the truth's origin is the ground under the vehicle, whose
    # centre of gravity stands above it on its legs
    h_land_m, h_end_m = pos[0, 2] - pos[i_land, 2], pos[0, 2] - pos[-1, 2]
    assert abs(h_land_m - 1.4) < 0.25, h_land_m  # at the waypoint's height
    assert on_ground[-1] == 1 and abs(h_end_m) < 0.1, h_end_m  # on the ground at the end
    assert ev["disarmed"] - ev["land"] < LAND_BOUND_S


def test_the_scale_converges_as_in_the_table_i_flights(flight):
    z = np.load(flight.data / "companion.npz")
    cols = [str(c) for c in z["columns"]]
    d = z["data"]

    def col(name: str) -> np.ndarray:
        return d[:, cols.index(name)]

    tt, pos, _ = _truth(flight)
    t = col("time_usec") * 1e-6
    h_true = -at_or_after(tt, pos, t)[:, 2]
    t_map = float(t[col("vs_state") == 2][0])
    t_land = _tlog_events(flight)["land"]
    hover = (t >= t_map) & (t < t_land)
    lam = true_scale(col("h_v"), h_true, hover)
    _, err_2s = scale_convergence(t, col("scale"), lam, t_map, t_land)
    assert err_2s < SCALE_BOUND_PCT, (lam, err_2s)


def test_the_dashboard_shows_vehicle_1(flight):
    vehicles = flight.dashboard["vehicles"]
    assert [v["sysid"] for v in vehicles] == [1]
    v = vehicles[0]
    assert v["alive"] is True and not v["stale"]
    assert v["status"]["armed"] is True and v["vslam"]["state"] == "tracking"
    assert np.isfinite(v["ekf"]["scale"]) and v["pose"] is not None
    # the dashboard service's own live view (its terminal, in the container's log)
    log = flight.dashboard_log
    assert "fleet" in log and "tracking" in log, log[-3000:]


def test_the_tlog_in_the_volume_holds_the_flight(flight):
    msgs = [r.msg for r in _tlog(flight)]
    kinds = {m.get_type() for m in msgs}
    assert {"HEARTBEAT", "HIL_SENSOR", "VISION_POSITION_ESTIMATE", "COMMAND_LONG"} <= kinds
    cmds = {int(m.command) for m in msgs if m.get_type() in ("COMMAND_LONG", "COMMAND_INT")}
    assert {400, 22, 31010, 192, 21} <= cmds  # arm, take-off, VSLAM init, go-to, land


def test_down_leaves_no_container_network_or_volume(flight):
    assert flight.left == {"containers": [], "networks": [], "volumes": []}


@pytest.mark.parametrize("version", ["2", "1.29"])
def test_compose_accepts_the_files(version: str) -> None:
    _engine()
    compose = _compose_v2() if version == "2" else _compose_1_29()
    for files in (["compose.yaml"], ["compose.yaml", "docker/compose.eclipse-zenoh.yaml"]):
        argv = [*compose, "-p", "mfconfig"]
        for name in files:
            argv += ["-f", str(ROOT / name)]
        r = _run([*argv, "config"], 120)
        assert "autopilot_shim" in r.stdout and "companion" in r.stdout, r.stdout[-2000:]


def test_compose_1_29_brings_the_stack_up_until_the_lockstep_runs_and_down(image: float):
    """Debian's Compose 1.29 runs the same stack (the flight above is Compose v2's): up,
    the lockstep running (the autopilot's attitude good and the companion reporting, seen
    by `gcs status` from the host), down -v, and nothing left behind."""
    compose = _compose_1_29()
    gcs_port, env = _stack_env()
    project = f"mftest129x{os.getpid()}"
    argv = [*compose, "-p", project, "-f", str(ROOT / "compose.yaml")]
    phases: dict[str, Any] = {"compose": compose[0], "image": image}
    t0 = time.monotonic()
    try:
        _run([*argv, "up", "-d", "--no-build"], 300, env)
        status = _wait_ready(gcs_port, time.monotonic() + 300)
        phases["up"] = time.monotonic() - t0
    finally:
        t0 = time.monotonic()
        _run([*argv, "down", "-v", "--remove-orphans", "-t", "30"], 300, env, check=False)
        left = _leftovers(project)
        phases["down"] = time.monotonic() - t0
        _report_phases(phases)
    assert status["armed"] is False and status["vslam"]
    assert left == {"containers": [], "networks": [], "volumes": []}
