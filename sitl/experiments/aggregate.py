"""The aggregation of ``sitl experiments``: per experiment, the flights that counted summed
up over the seeds (mean and spread, median / interquartile range / worst, the share within
the scale's bar), the comparison rows against the full system, and :func:`summarise`, what
``results.json`` holds."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from sitl.experiments.planning import ABLATION_GROUPS, PAPER_TABLE1
from sitl.experiments.runner import RunResult

SCALE_CONVERGED_WITHIN_S = 2.0  # Table I's bar: within 2 % this soon after the map [s]


def stats(values: Iterable[float]) -> dict[str, float]:
    """Mean, sample standard deviation (0 for one value), min, max and count of the finite
    values (NaN figures without any)."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return {"mean": math.nan, "std": math.nan, "min": math.nan, "max": math.nan, "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0,
            "min": float(v.min()), "max": float(v.max()), "n": int(v.size)}


def _rms(r: RunResult, axis: str, key: str = "hover_rms_m") -> float:
    h = (r.report or {}).get(key) or {}
    return float(h.get(axis, math.nan))


def _scale_err(r: RunResult) -> float:
    return float(((r.report or {}).get("scale") or {}).get("error_pct", math.nan))


def _scale_conv(r: RunResult) -> float:
    return float(((r.report or {}).get("scale") or {}).get("converged_after_s", math.nan))


def distribution(values: Iterable[float]) -> dict[str, float]:
    """Median, spread (interquartile range) and worst (largest) of the finite values, with
    their count; NaN figures without any."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return {"median": math.nan, "iqr": math.nan, "worst": math.nan, "n": 0}
    q1, q3 = np.percentile(v, [25, 75])
    return {"median": float(np.median(v)), "iqr": float(q3 - q1), "worst": float(v.max()),
            "n": int(v.size)}


def scale_distribution(ok: Sequence[RunResult], n_runs: int) -> dict[str, Any]:
    """The scale over the seeds (issue 12.4's criterion): error at the end of the hover [%],
    time from the map to staying within 2 % [s] (never: infinite), and the share of the
    flights (all of them: one that did not count, or never converged, misses) within 2 %
    within ``SCALE_CONVERGED_WITHIN_S`` of the map."""
    conv = [_scale_conv(r) for r in ok]
    conv_inf = [c if math.isfinite(c) else math.inf for c in conv]
    hits = sum(c <= SCALE_CONVERGED_WITHIN_S for c in conv_inf)
    return {"error_end_pct": distribution(_scale_err(r) for r in ok),
            "converged_2pct_after_s": {**distribution(conv),
                                       "never": sum(not math.isfinite(c) for c in conv)},
            "within_2pct_in_2s": hits, "of": n_runs,
            "share_within_2pct_in_2s": hits / n_runs if n_runs else math.nan,
            "misses": [{"seed": r.spec.seed, "converged_after_s": c,
                        "error_end_pct": _scale_err(r)}
                       for r, c in zip(ok, conv_inf, strict=True)
                       if not c <= SCALE_CONVERGED_WITHIN_S]}


def _scale_rms(r: RunResult) -> float:
    return float((r.extra.get("scale") or {}).get("rms_error_pct", math.nan))


def hover_rows(results: Sequence[RunResult], group: str) -> dict[str, dict[str, Any]]:
    """Per environment: hover RMS statistics over the ok runs of ``group`` (x, y, z, xy [m]),
    the scale errors [%], and the runs that did not count with their reasons."""
    rows: dict[str, dict[str, Any]] = {}
    for env in ("indoor", "outdoor"):
        rs = [r for r in results if r.spec.group == group and r.spec.env == env]
        if not rs:
            continue
        ok = [r for r in rs if r.ok]
        rows[env] = {
            "runs": len(rs), "ok": len(ok),
            "seeds": [r.spec.seed for r in rs],
            **{a: stats(_rms(r, a) for r in ok) for a in ("x", "y", "z", "xy")},
            "scale_error_pct": stats(_scale_err(r) for r in ok),
            "scale_rms_error_pct": stats(_scale_rms(r) for r in ok),
            "xy_distribution": distribution(_rms(r, "xy") for r in ok),
            # about the hover's mean: the paper's outdoor figure (a report from before it:
            # no values)
            "about_mean": {a: distribution(_rms(r, a, "hover_rms_about_mean_m") for r in ok)
                           for a in ("xy", "z")},
            "scale_distribution": scale_distribution(ok, len(rs)),
            "landing_timed_out": sum(any(n.startswith("did not land") for n in r.notes)
                                     for r in ok),
            "not_counted": [{"run": r.spec.run_id, "seed": r.spec.seed, "status": r.status,
                             "reason": r.reason} for r in rs if not r.ok],
        }
    return rows


def compare(full: dict[str, Any], other: dict[str, Any], axis: str, unit: str = "m"
            ) -> dict[str, Any]:
    """Is ``other`` (a comparison row) measurably worse than ``full`` on ``axis``? Worse
    when its mean is more than 10 % higher and above the full system's by more than twice
    the combined standard error (with one seed each: the 10 % alone), or when it lost
    flights the full system did not."""
    f, o = full[axis], other[axis]
    lost = other["runs"] - other["ok"] > full["runs"] - full["ok"]
    if o["n"] == 0 or f["n"] == 0:
        return {"ratio": math.nan, "worse": lost, "worse_by_value": False, "lost": lost,
                "why": "no flight counted" + ("; more flights lost" if lost else "")}
    ratio = o["mean"] / f["mean"] if f["mean"] > 0 else math.inf
    se = math.sqrt(o["std"] ** 2 / o["n"] + f["std"] ** 2 / f["n"])
    diff = o["mean"] - f["mean"]
    by_value = ratio > 1.1 and diff > 2.0 * se
    why = (f"{o['mean']:.4f} vs {f['mean']:.4f} {unit} ({ratio:.2f}x, difference "
           f"{diff:+.4f} {unit}, 2 SE {2 * se:.4f} {unit})")
    if lost:
        why += f"; {other['runs'] - other['ok']} of {other['runs']} flights did not count"
    return {"ratio": ratio, "worse": bool(by_value or lost), "worse_by_value": bool(by_value),
            "lost": bool(lost), "why": why}


def variance_share(ideal_m: float, alone_m: float, full_m: float) -> float:
    """The share of the realistic world's added error that one effect alone adds, in
    variance (independent errors add as squares): ``(alone^2 - ideal^2) / (full^2 -
    ideal^2)`` [-]; NaN when the realistic world adds nothing or a figure is missing."""
    added = full_m ** 2 - ideal_m ** 2
    if not (math.isfinite(added) and math.isfinite(alone_m)) or added <= 0.0:
        return math.nan
    return (alone_m ** 2 - ideal_m ** 2) / added


def ablation_rows(results: Sequence[RunResult], ideal: dict[str, Any],
                  full: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Per ablation group (one group of realism effects alone) and environment: its hover
    rows, and its share of the realistic world's added error (:func:`variance_share`, on
    the means over the seeds) on x/y and z."""
    out: dict[str, dict[str, Any]] = {}
    for g in ABLATION_GROUPS:
        rows = hover_rows(results, f"ablation_{g}")
        for env, row in rows.items():
            i, f = ideal.get(env), full.get(env)
            row["share"] = {a: variance_share(i[a]["mean"] if i else math.nan,
                                              row[a]["mean"],
                                              f[a]["mean"] if f else math.nan)
                            for a in ("xy", "z")}
        if rows:
            out[g] = rows
    return out


def fig7_rows(results: Sequence[RunResult]) -> list[dict[str, Any]]:
    """Fig. 7 figures per height: scale truth/estimate, errors, convergence, bias."""
    out = []
    for r in results:
        if r.spec.group != "fig7":
            continue
        rep = r.report or {}
        s, b = rep.get("scale") or {}, rep.get("pressure_bias") or {}
        out.append({
            "run": r.spec.run_id, "label": r.spec.label, "seed": r.spec.seed,
            "status": r.status, "reason": r.reason,
            "scale_true": s.get("true", math.nan), "scale_estimate": s.get("estimate", math.nan),
            "error_pct_end": s.get("error_pct", math.nan),
            "error_pct_2s_after_init": s.get("error_pct_2s_after_init", math.nan),
            "converged_2pct_after_s": s.get("converged_after_s", math.nan),
            "within_5pct_after_s": (r.extra.get("scale") or {}).get("within_band_after_s",
                                                                     math.nan),
            "bias_error_m": b.get("error_m", math.nan),
        })
    return out


def fig10_rows(results: Sequence[RunResult]) -> list[dict[str, Any]]:
    """Fig. 10 figures: one row per disturbance of each disturbance run."""
    out = []
    for r in results:
        if r.spec.group != "fig10":
            continue
        dist = (r.report or {}).get("disturbances") or []
        if not dist:
            out.append({"run": r.spec.run_id, "label": r.spec.label, "seed": r.spec.seed,
                        "status": r.status, "reason": r.reason or "no disturbance measured"})
        for d in dist:
            out.append({"run": r.spec.run_id, "label": r.spec.label, "seed": r.spec.seed,
                        "status": r.status, "reason": r.reason, **d})
    return out


def summarise(results: Sequence[RunResult], fig6: dict[str, Any] | None) -> dict[str, Any]:
    """Everything ``results.json`` holds but the metadata."""
    table1 = hover_rows(results, "table1")
    comparison: dict[str, Any] = {}
    for g in ("fusion_off", "ratio_scale"):
        rows = hover_rows(results, g)
        for env, row in rows.items():
            if env in table1:
                row["vs_full"] = {a: compare(table1[env], row, a) for a in ("xy", "z")}
                if g == "ratio_scale":  # the fusion does not touch the scale
                    row["vs_full"]["scale_rms_error_pct"] = compare(
                        table1[env], row, "scale_rms_error_pct", "%")
        comparison[g] = rows
    real = {"full": hover_rows(results, "real_full"), "paper": hover_rows(results, "real_paper")}
    return {
        "table1": table1,
        "paper_table1": PAPER_TABLE1,
        "real": real,
        "ablation": ablation_rows(results, table1, real["full"]),
        "comparison": comparison,
        "fig6": {k: v for k, v in (fig6 or {}).items() if not isinstance(v, np.ndarray)},
        "fig7": fig7_rows(results),
        "fig10": fig10_rows(results),
    }

