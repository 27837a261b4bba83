"""Malformed input files: every CLI that reads one exits non-zero with ONE line on stderr
that names the file and the field (or what is wrong with the file), and no traceback.

Each case runs the real entry point in a subprocess (all cases at once, a few in
parallel, so the table stays quick); the table covers the airframe, scenario, calibration,
parameter, signing-key, ``.plan``/CSV and tlog files.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PY = sys.executable
BIN = Path(PY).parent
AIRFRAME = json.loads((ROOT / "airframes" / "pelican.json").read_text())
SCENARIO = json.loads((ROOT / "scenarios" / "hover_indoor.json").read_text())
CALIB = json.loads((ROOT / "cameras" / "downward_fov150.json").read_text())
PLAN_ITEM = {"type": "SimpleItem", "command": 16, "frame": 3, "autoContinue": True,
             "doJumpId": 1, "params": [0, 0, 0, None, 47.3977, 8.5456, 2.0]}


def _json(obj: object) -> bytes:
    return json.dumps(obj).encode()  # writes NaN/Infinity for float nan/inf (not JSON)


def _with(base: dict, **changes: object) -> bytes:
    d = dict(base)
    for k, v in changes.items():
        if v is ...:
            d.pop(k, None)
        else:
            d[k] = v
    return _json(d)


def _plan(item: dict) -> bytes:
    return _json({"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
                  "mission": {"version": 2, "firmwareType": 12, "vehicleType": 2,
                              "cruiseSpeed": 1, "hoverSpeed": 1, "items": [item],
                              "plannedHomePosition": [47.3977, 8.5456, 488.0]},
                  "geoFence": {}, "rallyPoints": {}})


def _free_udp() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass(frozen=True)
class Case:
    """One malformed file: the command (``{f}`` is the file), its content, and what the
    error line must name besides the file."""

    id: str
    argv: tuple[str, ...]
    name: str
    content: bytes | None  # None: the file does not exist; b"<dir>": a directory
    field: str


GCS = (str(BIN / "gcs"),)
SITL = (str(BIN / "sitl"), "run")
CASES = [
    # airframe (sim, and sitl run --airframe)
    Case("airframe not JSON", (PY, "-m", "sim", "--airframe", "{f}"), "af.json",
         b'{"mass_kg": 1.3,', "line 1"),
    Case("airframe field type", (PY, "-m", "sim", "--airframe", "{f}"), "af.json",
         _with(AIRFRAME, mass_kg="heavy"), "mass_kg"),
    Case("airframe NaN", (PY, "-m", "sim", "--airframe", "{f}"), "af.json",
         _with(AIRFRAME, mass_kg=float("nan")), "mass_kg"),
    Case("airframe missing field", SITL + ("--scenario", "scenarios/hover_indoor.json",
                                            "--airframe", "{f}", "--out", "{d}"), "af.json",
         _with(AIRFRAME, mass_kg=...), "mass_kg"),
    Case("airframe not UTF-8", (PY, "-m", "sim", "--airframe", "{f}"), "af.json",
         b"\xff\xfe\x00{", "UTF-8"),
    # scenario (sim --scenario, sitl run --scenario)
    Case("scenario field type", SITL + ("--scenario", "{f}", "--out", "{d}"), "sc.json",
         _with(SCENARIO, hover_s="long"), "hover_s"),
    Case("scenario NaN", SITL + ("--scenario", "{f}", "--out", "{d}"), "sc.json",
         _with(SCENARIO, hover_s=float("inf")), "hover_s"),
    Case("scenario missing", (PY, "-m", "sim", "--scenario", "{f}"), "sc.json", None,
         "cannot read"),
    # calibration (companion)
    Case("calibration NaN", (PY, "-m", "companion", "--calib", "{f}"), "cal.json",
         _with(CALIB, fx=float("nan")), "fx"),
    Case("calibration range", (PY, "-m", "companion", "--calib", "{f}"), "cal.json",
         _with(CALIB, width=-5), "width"),
    Case("calibration is a directory", (PY, "-m", "companion", "--calib", "{f}"), "cal.json",
         b"<dir>", "cannot read"),
    # autopilot parameters (autopilot_shim, sitl run --params)
    Case("params unknown", (PY, "-m", "autopilot_shim", "--params", "{f}"), "p.json",
         _json({"MPC_XY_P": 6.0, "NO_SUCH_PARAM": 1}), "NO_SUCH_PARAM"),
    Case("params range", (PY, "-m", "autopilot_shim", "--params", "{f}"), "p.json",
         _json({"MPC_XY_P": 1e6}), "MPC_XY_P"),
    Case("params NaN", (PY, "-m", "autopilot_shim", "--params", "{f}"), "p.json",
         _json({"MPC_XY_P": float("nan")}), "MPC_XY_P"),
    Case("params not UTF-8", (PY, "-m", "autopilot_shim", "--params", "{f}"), "p.json",
         b'{"MPC_XY_P": \xff}', "UTF-8"),
    Case("params NaN via sitl", SITL + ("--scenario", "scenarios/hover_indoor.json",
                                         "--params", "{f}", "--out", "{d}"), "p.json",
         _json({"GF_MAX_HOR_DIST": float("nan")}), "GF_MAX_HOR_DIST"),
    # signing key (autopilot_shim, gcs)
    Case("signing key short", (PY, "-m", "autopilot_shim", "--signing-key-file", "{f}"),
         "k.key", b"00" * 31, "32-byte"),
    Case("signing key gcs", GCS + ("status", "--signing-key-file", "{f}"), "k.key",
         b"not a key", "32-byte"),
    # missions (gcs waypoints upload)
    Case("plan item command", GCS + ("waypoints", "upload", "{f}", "--connect", "{url}"),
         "m.plan", _plan({**PLAN_ITEM, "command": "takeoff"}), "items[0].command"),
    Case("plan NaN", GCS + ("waypoints", "upload", "{f}", "--connect", "{url}"), "m.plan",
         _plan({**PLAN_ITEM, "params": [0, 0, 0, None, 47.3, 8.5, float("nan")]}),
         "params[6]"),
    Case("plan not JSON", GCS + ("waypoints", "upload", "{f}", "--connect", "{url}"),
         "m.plan", b"{mission}", "not JSON"),
    Case("csv column", GCS + ("waypoints", "upload", "{f}", "--connect", "{url}"), "m.csv",
         b"1.0,2.0,-1.5\n3.0,east,-1.5\n", "column"),
    # tlogs (gcs log analyze)
    Case("tlog garbage", GCS + ("log", "analyze", "{f}"), "f.tlog", bytes(range(256)) * 8,
         "no MAVLink packets"),
    Case("tlog empty", GCS + ("log", "analyze", "{f}"), "f.tlog", b"", "no MAVLink packets"),
    Case("tlog missing", GCS + ("log", "analyze", "{f}"), "f.tlog", None, "no such file"),
]


def _run(case: Case, tmp: Path) -> subprocess.CompletedProcess[str]:
    d = tmp / case.id.replace(" ", "_")
    d.mkdir()
    f = d / case.name
    if case.content == b"<dir>":
        f.mkdir()
    elif case.content is not None:
        f.write_bytes(case.content)
    argv = [a.format(f=f, d=d / "out", url=f"udpin://127.0.0.1:{_free_udp()}")
            for a in case.argv]
    env = {k: v for k, v in os.environ.items() if k != "MONOFLIGHT_SIGNING_KEY"}
    env["PYTHONPATH"] = str(ROOT)
    return subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=120, stdin=subprocess.DEVNULL)


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bad_files")
    with ThreadPoolExecutor(max_workers=3) as pool:
        done = dict(zip([c.id for c in CASES], pool.map(lambda c: _run(c, tmp), CASES),
                        strict=True))
    return done


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_a_malformed_file_gives_one_clear_error_line(results, fuzz_record, case):
    r = results[case.id]
    fuzz_record("malformed files (CLIs)")
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode != 0, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr, r.stderr
    assert len(lines) == 1, r.stderr
    assert case.name in lines[0] and case.field in lines[0], lines[0]
