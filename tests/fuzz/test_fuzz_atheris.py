"""The coverage-guided fuzzer (tests/fuzz/atheris_autopilot.py) for a bounded number of
runs. atheris is in the lock (the ``dev`` extra), so the test runs wherever the suite
does (its wheels cover Python 3.11 on x86-64 Linux); without it, it fails. A crash, an
uncaught exception or a broken invariant makes libFuzzer stop with a non-zero status and
the input that did it."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

from tests.fuzz.conftest import examples

ROOT = Path(__file__).resolve().parents[2]


def test_atheris_coverage_guided_autopilot_links(tmp_path, fuzz_record):
    runs = examples(1000)
    r = subprocess.run(
        [sys.executable, str(ROOT / "tests" / "fuzz" / "atheris_autopilot.py"),
         f"-runs={runs}", "-seed=1", "-max_len=300", "-len_control=0",
         "-max_total_time=60", f"-artifact_prefix={tmp_path}/"],
        cwd=ROOT, capture_output=True, text=True, timeout=300)
    out = r.stdout + r.stderr
    done = re.search(r"Done (\d+) runs", out)
    cov = re.search(r"DONE\s+cov: (\d+)", out)
    fuzz_record("autopilot udp (atheris, coverage-guided)", int(done.group(1)) if done else 0,
                coverage_edges=int(cov.group(1)) if cov else 0)
    assert r.returncode == 0 and done, out[-3000:]
    assert "Traceback" not in out
