"""Expected flight figures recomputed from a SITL run's own records with a few lines of
numpy, independently of gcs_cli.metrics (the code under test): the sim's truth record
(``truth.npz``: t_s, n_m, e_m, d_m, ...), the autopilot's commands and the vision
positions read from the tlog with pymavlink, the companion's record (``companion.npz``).

Where the definition is a choice (gcs_cli/metrics.py's docstring), the choice is restated
here, not imported: the truth is interpolated at the vision stamps (the metrics take the
sample at or after), which differs by well under a millimetre at 200 Hz.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pymavlink import mavutil


def _truth(run: Path) -> tuple[np.ndarray, np.ndarray]:
    z = np.load(run / "truth.npz")
    cols = [str(c) for c in z["columns"]]
    d = z["data"]
    return d[:, cols.index("t_s")], d[:, [cols.index(c) for c in ("n_m", "e_m", "d_m")]]


def _tlog(run: Path, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """(times [s], xyz [m]) of one message type in the tlog: POSITION_TARGET_LOCAL_NED from
    the autopilot (time_boot_ms), VISION_POSITION_ESTIMATE (its own usec stamp)."""
    log = mavutil.mavlink_connection(str(run / "flight.tlog"), dialect="common",
                                     robust_parsing=True)
    rows: dict[float, tuple[float, float, float]] = {}
    while (m := log.recv_match(type=kind)) is not None:
        if kind == "POSITION_TARGET_LOCAL_NED" and m.get_srcComponent() == 1:
            rows[m.time_boot_ms * 1e-3] = (m.x, m.y, m.z)
        elif kind == "VISION_POSITION_ESTIMATE":
            rows[m.usec * 1e-6] = (m.x, m.y, m.z)
    t = np.array(sorted(rows))
    return t, np.array([rows[k] for k in t]).reshape(-1, 3)


def expected_registration_m(run: Path, a_s: float, b_s: float) -> np.ndarray:
    """Mean of truth minus vision position over the vision positions stamped in [a, b)."""
    tt, pt = _truth(run)
    tv, pv = _tlog(run, "VISION_POSITION_ESTIMATE")
    m = (tv >= a_s) & (tv < b_s)
    truth = np.stack([np.interp(tv[m], tt, pt[:, i]) for i in range(3)], axis=1)
    return (truth - pv[m]).mean(axis=0)


def expected_hover_rms_m(run: Path, a_s: float, b_s: float,
                         registration_m: np.ndarray | None = None,
                         about_mean: bool = False) -> dict[str, float]:
    """RMS over the truth samples in [a, b) of (truth - registration) minus the command held
    since its last sample: x, y, z and xy [m]; ``about_mean``: of that error less its mean
    over the samples (the paper's outdoor figure)."""
    tt, pt = _truth(run)
    ts, ps = _tlog(run, "POSITION_TARGET_LOCAL_NED")
    k = np.searchsorted(ts, tt, side="right") - 1
    m = (tt >= a_s) & (tt < b_s) & (k >= 0)
    e = pt[m] - (0.0 if registration_m is None else registration_m) - ps[k[m]]
    if about_mean:
        e = e - e.mean(axis=0)
    r = np.sqrt(np.mean(e ** 2, axis=0))
    return {"x": float(r[0]), "y": float(r[1]), "z": float(r[2]),
            "xy": float(np.sqrt(np.mean(e[:, :2] ** 2)))}


def _camera_height_m(run: Path, t: np.ndarray, tt: np.ndarray, pt: np.ndarray) -> np.ndarray:
    """The camera's true height [m, up] at ``t``: the body's truth plus the camera's drawn
    lever arm (truth.npz ``camera_lever_arm_frd_m``, FRD) rotated into NED by the truth's
    attitude (scipy's rotation, scalar-last; a record without the arm: the body's height)."""
    z = np.load(run / "truth.npz")
    h = -np.interp(t, tt, pt[:, 2])
    if "camera_lever_arm_frd_m" not in z.files or not np.any(z["camera_lever_arm_frd_m"]):
        return h
    from scipy.spatial.transform import Rotation
    cols = [str(c) for c in z["columns"]]
    q = z["data"][:, [cols.index(c) for c in ("qx", "qy", "qz", "qw")]]
    k = np.clip(np.searchsorted(tt, t), 0, len(tt) - 1)
    arm_ned = Rotation.from_quat(q[k]).apply(np.asarray(z["camera_lever_arm_frd_m"], float))
    return h - arm_ned[:, 2]


def _companion_record(run: Path) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
    """The companion's record: frame times [s], its columns by name, and the camera's true
    height at each frame [m]."""
    tt, pt = _truth(run)
    z = np.load(run / "companion.npz")
    d = z["data"]
    col = {str(c): d[:, i] for i, c in enumerate(z["columns"])}
    t = col["time_usec"] * 1e-6
    return t, col, _camera_height_m(run, t, tt, pt)


def expected_scale_error_pct(run: Path, a_s: float, b_s: float) -> float:
    """From the companion's record: true scale the median over the frames in [a, b) more
    than 0.2 m up of the map height h_v over the true height; the estimate the last finite
    scale in [a, b); the error 100 |estimate / true - 1|."""
    t, col, h = _companion_record(run)
    hv, lam = col["h_v"], col["scale"]
    hover = (t >= a_s) & (t < b_s)
    ok = hover & np.isfinite(hv) & (h > 0.2)
    lam_true = np.median(hv[ok] / h[ok])
    est = lam[hover & np.isfinite(lam)][-1]
    return float(100.0 * abs(est / lam_true - 1.0))


def expected_height_slope(run: Path, land_at_s: float) -> float:
    """From the companion's record: the slope of a straight line (numpy's polyfit, not the
    code under test) through the map height h_v against the camera's true height, over the
    tracking frames from the map to ``land_at_s`` more than 0.2 m up."""
    t, col, h = _companion_record(run)
    hv, state = col["h_v"], col["vs_state"]
    t_map = t[state == 2][0]
    ok = (state == 2) & (t >= t_map) & (t < land_at_s) & np.isfinite(hv) & (h > 0.2)
    return float(np.polyfit(h[ok], hv[ok], 1)[0])


def expected_bias_convergence(run: Path, b_s: float, band_m: float,
                              half_window_s: float) -> tuple[float, float]:
    """From the companion's record: the true pressure bias at each frame the mean, over the
    frames within ``half_window_s`` of it, of the pressure altitude minus the camera's true
    height; the time from the map (the first tracking frame) after which the EKF's bias stays
    within ``band_m`` of it until ``b_s`` (0: always; NaN: never), and its error [m] at the
    first frame 2 s after the map with a finite estimate (a loop written out here, not the
    code under test)."""
    t, col, h = _companion_record(run)
    baro, bias, state = col["baro_alt_m"], col["bias_m"], col["vs_state"]
    e = baro - h
    truth = np.array([np.nanmean(np.where(np.abs(t - ti) <= half_window_s, e, np.nan))
                      for ti in t])
    t_map = float(t[state == 2][0])
    err = np.abs(bias - truth)
    after = (t >= t_map) & (t < b_s)
    outside = [i for i in np.flatnonzero(after) if not err[i] < band_m]
    if not outside:
        conv = 0.0
    elif outside[-1] + 1 < len(t) and after[outside[-1] + 1]:
        conv = float(t[outside[-1] + 1] - t_map)
    else:
        conv = float("nan")
    at2 = [i for i in range(len(t)) if t[i] >= t_map + 2.0 and np.isfinite(bias[i])]
    return conv, float(err[at2[0]])
