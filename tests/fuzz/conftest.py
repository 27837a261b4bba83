"""Fuzz-test plumbing: inputs tried per target, summed over the session, printed at the end
and written to ``out/fuzz_summary.json``.

The example counts are sized for CI (the whole directory well under a minute);
``MONOFLIGHT_FUZZ_SCALE=N`` multiplies them for a longer local run. Hypothesis runs
derandomized (the same inputs every run) unless ``MONOFLIGHT_FUZZ_RANDOM=1`` (new inputs
each run, for a longer local hunt), and without shrinking (a failure is reported as found,
at once) unless ``MONOFLIGHT_FUZZ_SHRINK=1``.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, Phase, settings

SCALE = max(1, int(os.environ.get("MONOFLIGHT_FUZZ_SCALE", "1")))
RANDOM = os.environ.get("MONOFLIGHT_FUZZ_RANDOM", "") not in ("", "0")
SHRINK = os.environ.get("MONOFLIGHT_FUZZ_SHRINK", "") not in ("", "0")
SUMMARY_PATH = Path(__file__).resolve().parents[2] / "out" / "fuzz_summary.json"

_counts: dict[str, dict[str, float]] = {}


def examples(n: int) -> int:
    """``n`` scaled by MONOFLIGHT_FUZZ_SCALE."""
    return n * SCALE


def fuzz_settings(n: int) -> settings:
    """Hypothesis settings of a fuzz test: ``n`` (scaled) examples, no deadline, no example
    database, derandomized unless MONOFLIGHT_FUZZ_RANDOM is set."""
    phases = [Phase.explicit, Phase.reuse, Phase.generate] + ([Phase.shrink] if SHRINK else [])
    return settings(max_examples=examples(n), deadline=None, database=None,
                    derandomize=not RANDOM, print_blob=True, phases=phases,
                    # fuzz_record is meant to add up over the examples; the rigs are slow
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow, HealthCheck.data_too_large])


def record(target: str, inputs: int = 1, **extra: float) -> None:
    """Count ``inputs`` tried on ``target`` (and add any further counters)."""
    row = _counts.setdefault(target, {"inputs": 0})
    row["inputs"] += inputs
    for k, v in extra.items():
        row[k] = row.get(k, 0) + v


@pytest.fixture
def fuzz_record():
    """The :func:`record` function, timed: the wall time of the test goes to its target
    rows as ``seconds``."""
    t0 = time.perf_counter()
    seen: set[str] = set()

    def rec(target: str, inputs: int = 1, **extra: float) -> None:
        seen.add(target)
        record(target, inputs, **extra)

    yield rec
    dt = time.perf_counter() - t0
    for t in seen:
        _counts[t]["seconds"] = round(_counts[t].get("seconds", 0.0) + dt / len(seen), 3)


def pytest_terminal_summary(terminalreporter, exitstatus, config) -> None:
    if not _counts:
        return
    tr = terminalreporter
    tr.section("fuzz: inputs tried per target")
    for target in sorted(_counts):
        row = _counts[target]
        extra = ", ".join(f"{k} {int(v) if float(v).is_integer() else v}"
                          for k, v in sorted(row.items()) if k != "inputs")
        tr.write_line(f"{target:42s} {int(row['inputs']):7d}  {extra}")
    SUMMARY_PATH.parent.mkdir(parents=True, exist_ok=True)
    SUMMARY_PATH.write_text(json.dumps({"scale": SCALE, "random": RANDOM, "targets": _counts},
                                       indent=2, sort_keys=True) + "\n")
    tr.write_line(f"written to {SUMMARY_PATH}")
