"""The world's data files as package data: a wheel finds airframes and scenarios from any
directory, a scenario's own relative references resolve next to it, and the source
checkout's repository-relative paths keep working.

GIVEN the repository's airframes/ and scenarios/, a wheel built from pyproject.toml, and
      scenarios written in temporary directories
WHEN data files are resolved (sim.airframe.resolve_data_file) and loaded
THEN the wheel holds every file and a working directory outside the repository finds the
     packaged copy; a reference next to the scenario wins; the repository's scenarios keep
     their airframe reference as written (the report's ``airframe`` field); a missing file
     fails naming it.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

from sim.airframe import PACKAGED_DATA_DIRS, load_airframe, packaged_data_file, resolve_data_file
from sim.scenario import load_scenario
from wire.config import ConfigError

ROOT = Path(__file__).resolve().parents[2]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def test_pyproject_ships_each_packaged_data_directory_from_the_top_level():
    for d in PACKAGED_DATA_DIRS:
        pkg = f"sim.{d}"
        assert pkg in PYPROJECT["packages"]
        assert PYPROJECT["package-dir"][pkg] == d and (ROOT / d).is_dir()
        assert PYPROJECT["package-data"][pkg] == ["*.json"]
    # what other library code reads as package data stays shipped
    assert PYPROJECT["package-data"]["wire"] == ["schemas/*.json"]
    assert PYPROJECT["package-data"]["vision"] == ["data/*.json"]


def test_a_reference_next_to_the_scenario_wins_from_any_directory(tmp_path, monkeypatch):
    d = tmp_path / "mine"
    d.mkdir()
    shutil.copy(ROOT / "airframes/pelican.json", d / "my_frame.json")
    doc = json.loads((ROOT / "scenarios/hover_indoor.json").read_text())
    (d / "s.json").write_text(json.dumps({**doc, "airframe": "my_frame.json"}))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    sc = load_scenario(d / "s.json")
    assert Path(sc.airframe) == (d / "my_frame.json").resolve()
    assert load_airframe(sc.airframe).mass_kg > 0
    assert resolve_data_file("my_frame.json", d) == d / "my_frame.json"


def test_repository_paths_from_the_root_are_unchanged(monkeypatch):
    monkeypatch.chdir(ROOT)
    sc = load_scenario("scenarios/hover_indoor.json")
    assert sc.airframe == "airframes/pelican.json"  # as written: the report's airframe
    assert resolve_data_file(sc.airframe) == Path("airframes/pelican.json")
    assert resolve_data_file(ROOT / "airframes/pelican.json") == ROOT / "airframes/pelican.json"
    # a source checkout installs no copy inside sim/: its top-level files are the ones found
    assert packaged_data_file("airframes/pelican.json") == ROOT / "airframes/pelican.json"
    assert packaged_data_file("cameras/downward_fov150.json") is None  # vision ships that


def test_a_source_checkout_finds_its_data_from_any_directory(tmp_path, monkeypatch):
    """An editable install (`make`'s .venv) run from elsewhere: `sitl experiments` and a
    scenario's `airframes/...` reference resolve to the checkout's files, as before the
    data became package data."""
    monkeypatch.chdir(tmp_path)
    assert resolve_data_file("scenarios/hover_indoor.json") == ROOT / "scenarios/hover_indoor.json"
    sc = load_scenario("scenarios/hover_indoor.json")
    assert load_airframe(sc.airframe).mass_kg > 0


def test_a_missing_file_fails_naming_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError, match=r"airframes/nope\.json: cannot read"):
        load_airframe("airframes/nope.json")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    """The project's wheel (no dependencies, the venv's setuptools) and its unpacked tree."""
    out = tmp_path_factory.mktemp("wheel")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps",
                        "--no-build-isolation", "-q", "-w", str(out), str(ROOT)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    whl = next(out.glob("monoflight-*.whl"))
    tree = out / "tree"
    with zipfile.ZipFile(whl) as z:
        z.extractall(tree)
        names = set(z.namelist())
    return names, tree


def test_the_wheel_holds_the_airframes_and_scenarios(wheel):
    names, _ = wheel
    for d in PACKAGED_DATA_DIRS:
        for f in (ROOT / d).glob("*.json"):
            assert f"sim/{d}/{f.name}" in names
    assert "wire/schemas/scenario.schema.json" in names
    assert "vision/data/downward_fov150.json" in names


def test_the_installed_package_finds_its_data_outside_the_repository(wheel, tmp_path):
    _, tree = wheel
    code = ("import sim.airframe as a, sim.scenario as s;"
            "sc = s.load_scenario('scenarios/hover_indoor.json');"
            "p = a.resolve_data_file(sc.airframe);"
            "print(a.__file__); print(p); print(a.load_airframe(sc.airframe).mass_kg)")
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                       text=True, timeout=120, env={"PYTHONPATH": str(tree), "PATH": ""})
    assert r.returncode == 0, r.stderr[-2000:]
    module, found, mass = r.stdout.split()
    assert Path(module).is_relative_to(tree)  # the wheel's sim, not the checkout's
    assert Path(found) == tree / "sim/airframes/pelican.json"
    assert float(mass) > 0
