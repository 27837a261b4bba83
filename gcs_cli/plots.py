"""Figures of a flight log, drawn like the paper's (matplotlib, Agg backend, no pyplot).

Each ``fig_*`` function builds and returns a :class:`matplotlib.figure.Figure` (None when
the log lacks the data), so tests can inspect the drawn series; :func:`write_plots`
saves them as PNG and returns the paths written.

- :func:`fig_hover`: Fig. 8/9, hovering: north-east scatter and per-axis error vs time;
- :func:`fig_height`: height over the flight with setpoint, hover phases, take-off/landing;
- :func:`fig_scale_ekf`: Fig. 7, scale EKF: heights, scale, pressure bias;
- :func:`fig_disturbances`: Fig. 10, the responses to each disturbance;
- :func:`fig_reference_step`: Fig. 6, the reference model's answer to setpoint steps.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from gcs_cli.log_analysis import (  # noqa: E402
    AXES,
    SETTLE_BAND_M,
    Analysis,
    FlightLog,
    Series,
)

__all__ = ["FIGSIZE_IN", "DPI", "fig_hover", "fig_height", "fig_scale_ekf",
           "fig_disturbances", "fig_reference_step", "write_plots"]

FIGSIZE_IN = (10.0, 7.0)
DPI = 100  # a figure is FIGSIZE_IN * DPI pixels: 1000 x 700
STEP_BEFORE_S = 1.0
STEP_AFTER_S = 6.0
MAX_STEPS = 3
PRESSURE_EXP = 1.0 / 5.255876  # international barometric formula
PRESSURE_H_M = 44330.77


def _new() -> Figure:
    fig = Figure(figsize=FIGSIZE_IN, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _position(log: FlightLog, an: Analysis) -> Series | None:
    return log.truth if an.position_source == "truth" else log.position


def _pos_label(an: Analysis) -> str:
    return "truth" if an.position_source == "truth" else "estimate"


def fig_hover(log: FlightLog, an: Analysis) -> Figure | None:
    """Fig. 8/9: north-east trajectory while hovering and the error of each axis [m]."""
    pos = _position(log, an)
    if pos is None or not an.hover_mask.any():
        return None
    fig = _new()
    gs = fig.add_gridspec(3, 2, width_ratios=(1.0, 1.6))
    ax_xy = fig.add_subplot(gs[:, 0])
    m = an.hover_mask
    p = pos.v[m]
    ax_xy.plot(p[:, 1], p[:, 0], ".", ms=2, alpha=0.5, color="tab:blue",
               label=f"position ({_pos_label(an)})")
    if an.reference == "setpoint" and log.setpoint is not None:
        sp = log.setpoint.at(pos.t_s[m])
        ok = np.isfinite(sp).all(axis=1)
        if ok.any():
            u = np.unique(np.round(sp[ok, :2], 4), axis=0)
            ax_xy.plot(u[:, 1], u[:, 0], "r+", ms=14, mew=2, label="setpoint")
    else:
        for ph in an.phases:
            ax_xy.plot([ph.mean_pos_m[1]], [ph.mean_pos_m[0]], "r+", ms=14, mew=2,
                       label="hover mean")
    ax_xy.set_xlabel("east [m]")
    ax_xy.set_ylabel("north [m]")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.set_title(f"hovering at {an.height_m:.2f} m")
    ax_xy.legend(loc="best", fontsize=8)
    t = an.err_t_s
    for i, name in enumerate(AXES):
        ax = fig.add_subplot(gs[i, 1])
        e = np.where(m, an.err_m[:, i], np.nan)
        ax.plot(t, e, lw=0.8, label=f"{name}: RMS {an.hover_rms_m[name]:.3f} m")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylabel(f"{name} error [m]")
        ax.legend(loc="upper right", fontsize=8)
        if i == 2:
            ax.set_xlabel("time [s]")
    ref = "setpoint" if an.reference == "setpoint" else "hover mean"
    fig.suptitle(f"Hovering: {_pos_label(an)} vs {ref}, xy RMS {an.hover_rms_m['xy']:.3f} m")
    return fig


def fig_height(log: FlightLog, an: Analysis) -> Figure | None:
    """Height [m, up] over the whole flight: position, setpoint, hover phases, events."""
    pos = _position(log, an)
    if pos is None:
        return None
    fig = _new()
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(pos.t_s, -pos.v[:, 2], lw=1.0, label=f"height ({_pos_label(an)})")
    if log.truth is not None and log.position is not None and an.position_source == "truth":
        ax.plot(log.position.t_s, -log.position.v[:, 2], lw=0.8, alpha=0.7,
                label="height (estimate)")
    if log.setpoint is not None:
        ax.step(log.setpoint.t_s, -log.setpoint.v[:, 2], where="post", color="r", lw=0.8,
                label="setpoint")
    for k, ph in enumerate(an.phases):
        ax.axvspan(ph.start_s, ph.end_s, color="g", alpha=0.1,
                   label="hover phase" if k == 0 else None)
    for k, tk in enumerate(an.takeoffs_s):
        ax.axvline(tk, color="k", ls="--", lw=0.8, label="take-off" if k == 0 else None)
    for k, tl in enumerate(an.landings_s):
        ax.axvline(tl, color="k", ls=":", lw=0.8, label="landing" if k == 0 else None)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("height above the local origin [m]")
    ax.legend(loc="best", fontsize=8)
    fig.suptitle("Height")
    return fig


def _pressure_height(log: FlightLog) -> Series | None:
    p = log.pressure_hpa
    if p is None or len(p) < 2:
        return None
    first = p.t_s < p.t_s[0] + 1.0
    p0 = float(np.median(p.v[first, 0]))
    h = PRESSURE_H_M * (1.0 - (p.v[:, 0] / p0) ** PRESSURE_EXP)
    return Series(p.t_s, h[:, None])


def fig_scale_ekf(log: FlightLog, an: Analysis) -> Figure | None:
    """Fig. 7: filter height vs raw VSLAM and pressure heights; scale; pressure bias."""
    nv = log.named
    if not any(k in nv for k in ("EKF_SCALE", "EKF_HGT", "EKF_BIAS")):
        return None
    fig = _new()
    ax_h, ax_s, ax_b = (fig.add_subplot(3, 1, i + 1) for i in range(3))
    if "EKF_HGT" in nv:
        s = nv["EKF_HGT"]
        ax_h.plot(s.t_s, s.v[:, 0], color="tab:blue", label="filter height [m]")
    ph = _pressure_height(log)
    if ph is not None:
        ax_h.plot(ph.t_s, ph.v[:, 0], color="tab:red", lw=0.7, label="pressure height [m]")
    if log.vision is not None and "EKF_SCALE" in nv:
        v = log.vision
        lam = nv["EKF_SCALE"].at(v.stamp_s)[:, 0]
        raw = -v.pos_m[:, 2] * lam
        ax_h.plot(v.t_s, raw, color="tab:green", lw=0.8, label="VSLAM height [map units]")
    ax_h.set_ylabel("height")
    ax_h.legend(loc="best", fontsize=8)
    if "EKF_SCALE" in nv:
        s = nv["EKF_SCALE"]
        ax_s.plot(s.t_s, s.v[:, 0], color="tab:blue", label="estimated scale")
        if "EKF_SVAR" in nv:
            var = nv["EKF_SVAR"].at(s.t_s)[:, 0]
            sd = np.sqrt(np.clip(var, 0.0, None))
            ax_s.fill_between(s.t_s, s.v[:, 0] - sd, s.v[:, 0] + sd, color="tab:blue",
                              alpha=0.2, label="1 sigma")
        ts = an.ekf.get("true_scale")
        if ts is not None and math.isfinite(ts):
            ax_s.axhline(ts, color="k", ls="--", label=f"true scale {ts:.3f}")
    conv = an.ekf.get("convergence", [])
    for k, run in enumerate(conv):
        if math.isfinite(run["converged_at_s"]):
            ax_s.axvline(run["converged_at_s"], color="g", ls=":",
                         label="converged" if k == 0 else None)
    ax_s.set_ylabel("scale [map units / m]")
    ax_s.legend(loc="best", fontsize=8)
    if "EKF_BIAS" in nv:
        s = nv["EKF_BIAS"]
        ax_b.plot(s.t_s, s.v[:, 0], color="tab:blue", label="pressure bias [m]")
        ax_b.legend(loc="best", fontsize=8)
    ax_b.set_ylabel("bias [m]")
    ax_b.set_xlabel("time [s]")
    fig.suptitle("Scale EKF")
    return fig


def fig_disturbances(log: FlightLog, an: Analysis) -> Figure | None:
    """Fig. 10: the error after each disturbance, on its axis (others dashed) [m]."""
    ds = an.disturbances
    if not ds:
        return None
    fig = _new()
    n = len(ds)
    cols = min(3, n)
    rows = math.ceil(n / cols)
    t = an.err_t_s
    for k, d in enumerate(ds):
        ax = fig.add_subplot(rows, cols, k + 1)
        a, b = d.t_s - 1.0, d.window_s[1]
        m = (t >= a) & (t < b)
        pre = (t >= d.t_s - 1.0) & (t < d.t_s)
        for i, name in enumerate(AXES):
            base = float(np.nanmean(an.err_m[pre, i])) if pre.any() else 0.0
            main = name == d.axis
            ax.plot(t[m] - d.t_s, an.err_m[m, i] - base, lw=1.2 if main else 0.7,
                    ls="-" if main else "--", label=f"{name}")
        band = max(SETTLE_BAND_M, 0.1 * d.peak_deviation_m)
        ax.axhspan(-band, band, color="g", alpha=0.1, label="settle band")
        ax.set_title(f"{d.axis} at t={d.t_s:.1f} s: peak {d.peak_deviation_m:.2f} m, "
                     f"settles in {d.settle_time_s:.1f} s", fontsize=9)
        ax.set_xlabel("time since onset [s]")
        ax.set_ylabel("error [m]")
        ax.legend(loc="upper right", fontsize=7)
    fig.suptitle("Disturbance responses")
    return fig


def fig_reference_step(log: FlightLog, an: Analysis) -> Figure | None:
    """Fig. 6: command, position, reference velocity and acceleration around steps."""
    sp = log.setpoint
    if sp is None or not an.steps_s:
        return None
    pos = _position(log, an)
    vel = log.truth_vel if an.position_source == "truth" else log.velocity
    steps = list(an.steps_s)[:MAX_STEPS]
    fig = _new()
    for c, ts in enumerate(steps):
        a, b = ts - STEP_BEFORE_S, ts + STEP_AFTER_S
        before = sp.at(np.array([ts - 1e-3]))[0]
        after = sp.at(np.array([ts + 1e-3]))[0]
        axis = int(np.nanargmax(np.abs(after - before)))
        sign = -1.0 if axis == 2 else 1.0  # z shown as height
        name = "height" if axis == 2 else AXES[axis]
        axs = [fig.add_subplot(3, len(steps), r * len(steps) + c + 1) for r in range(3)]
        w = sp.between(a, b)
        axs[0].step(w.t_s - ts, sign * w.v[:, axis], where="post", color="r",
                    label="command")
        if pos is not None:
            pw = pos.between(a, b)
            axs[0].plot(pw.t_s - ts, sign * pw.v[:, axis], label=f"position ({_pos_label(an)})")
        axs[0].set_ylabel(f"{name} [m]")
        axs[0].set_title(f"step at t={ts:.1f} s", fontsize=9)
        if log.ref_vel is not None:
            rv = log.ref_vel.between(a, b)
            axs[1].plot(rv.t_s - ts, sign * rv.v[:, axis], color="r", label="reference")
        if vel is not None:
            vw = vel.between(a, b)
            axs[1].plot(vw.t_s - ts, sign * vw.v[:, axis], lw=0.8, label="vehicle")
        axs[1].set_ylabel("velocity [m/s]")
        if log.ref_acc is not None:
            ra = log.ref_acc.between(a, b)
            axs[2].plot(ra.t_s - ts, sign * ra.v[:, axis], color="r", label="reference")
        axs[2].set_ylabel("acceleration [m/s^2]")
        axs[2].set_xlabel("time since step [s]")
        for ax in axs:
            ax.legend(loc="best", fontsize=7)
    fig.suptitle("Reference model: setpoint steps")
    return fig


PLOTS = (
    ("hover", fig_hover),
    ("height", fig_height),
    ("scale_ekf", fig_scale_ekf),
    ("disturbances", fig_disturbances),
    ("reference_step", fig_reference_step),
)


def write_plots(log: FlightLog, an: Analysis, out_dir: str | Path) -> list[Path]:
    """Draw every figure the log has data for into ``out_dir`` (created); PNG paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for name, fn in PLOTS:
        fig = fn(log, an)
        if fig is None:
            continue
        path = out / f"{name}.png"
        fig.savefig(path, dpi=DPI)
        written.append(path)
    return written
