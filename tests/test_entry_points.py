"""Every command runs as a module too, from any directory (issue 13: `python -m <package>`).

GIVEN the packages that have a command, and the console scripts pyproject.toml declares
WHEN each is run as ``python -m <package> --help`` (and each script as ``<script> --help``)
     from a directory outside the repository
THEN it prints its usage and exits 0: no module is found by walking up to the repository.
"""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]


@pytest.mark.parametrize(("package", "usage"), [
    ("sim", "python -m sim"),
    ("companion", "python -m companion"),
    ("autopilot_shim", "python -m autopilot_shim"),
    ("gcs_cli", "gcs"),
    ("vision", "python -m vision.run"),
    ("sitl", "sitl"),
])
def test_python_m_package_prints_its_usage_from_any_directory(tmp_path, package, usage):
    r = subprocess.run([sys.executable, "-m", package, "--help"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.startswith(f"usage: {usage}")


@pytest.mark.parametrize("script", sorted(SCRIPTS))
def test_console_script_and_its_module_are_one_command(tmp_path, script):
    exe = Path(sys.executable).with_name(script)
    if not exe.exists():
        pytest.fail(f"{script}: not installed beside {sys.executable} (pip install -e .)")
    r = subprocess.run([str(exe), "--help"], cwd=tmp_path, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0 and r.stdout.startswith(f"usage: {script}"), r.stderr[-2000:]
