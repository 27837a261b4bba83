"""Trajectory evaluation: Umeyama similarity alignment and absolute trajectory error (ATE),
and TUM trajectory files (``t tx ty tz qx qy qz qw``, one pose per line)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Similarity:
    """``y = scale * rotation @ x + translation``."""

    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform (N, 3) points."""
        return self.scale * np.asarray(points, float) @ self.rotation.T + self.translation


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = True) -> Similarity:
    """Least-squares similarity (Umeyama 1991) taking ``src`` (N, 3) onto ``dst`` (N, 3)."""
    x = np.asarray(src, dtype=np.float64)
    y = np.asarray(dst, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 2 or x.shape[0] < 3:
        raise ValueError("umeyama: need two (N, 3) arrays with N >= 3")
    mx, my = x.mean(axis=0), y.mean(axis=0)
    xc, yc = x - mx, y - my
    cov = yc.T @ xc / len(x)
    u, d, vt = np.linalg.svd(cov)
    s = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        s[2, 2] = -1.0
    rot = u @ s @ vt
    var_x = float(np.mean(np.sum(xc**2, axis=1)))
    scale = float(np.trace(np.diag(d) @ s) / var_x) if with_scale and var_x > 0 else 1.0
    return Similarity(scale, rot, my - scale * rot @ mx)


@dataclass(frozen=True)
class AteResult:
    """ATE after alignment: RMSE, mean, median and max position error (ground-truth units)."""

    rmse: float
    mean: float
    median: float
    max: float
    n: int
    alignment: Similarity
    errors: np.ndarray


def absolute_trajectory_error(estimate: np.ndarray, truth: np.ndarray,
                              with_scale: bool = True) -> AteResult:
    """Align ``estimate`` (N, 3) to ``truth`` (N, 3) (same times) and measure the errors."""
    al = umeyama(estimate, truth, with_scale)
    err = np.linalg.norm(al.apply(estimate) - np.asarray(truth, float), axis=1)
    return AteResult(float(np.sqrt(np.mean(err**2))), float(err.mean()), float(np.median(err)),
                     float(err.max()), len(err), al, err)


def path_length(points: np.ndarray) -> float:
    """Length of a polyline (N, 3)."""
    p = np.asarray(points, dtype=np.float64)
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))) if len(p) > 1 else 0.0


def write_tum(path: str | Path, times_s: np.ndarray, positions: np.ndarray,
              quats_wxyz: np.ndarray) -> None:
    """Write a TUM trajectory; quaternions given [w, x, y, z], written ``qx qy qz qw``."""
    lines = []
    for t, p, q in zip(times_s, positions, quats_wxyz, strict=True):
        lines.append(f"{t:.9f} {p[0]:.9f} {p[1]:.9f} {p[2]:.9f} "
                     f"{q[1]:.9f} {q[2]:.9f} {q[3]:.9f} {q[0]:.9f}")
    Path(path).write_text("\n".join(lines) + ("\n" if lines else ""))


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a TUM trajectory: times (N,), positions (N, 3), quaternions [w, x, y, z] (N, 4)."""
    rows = [ln.split() for ln in Path(path).read_text().splitlines()
            if ln.strip() and not ln.lstrip().startswith("#")]
    if not rows:
        return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 4))
    a = np.array(rows, dtype=np.float64)
    if a.shape[1] != 8:
        raise ValueError(f"{path}: TUM lines need 8 columns, found {a.shape[1]}")
    return a[:, 0], a[:, 1:4], a[:, [7, 4, 5, 6]]


def associate(t_est: np.ndarray, t_ref: np.ndarray, max_dt_s: float = 0.02) -> tuple[np.ndarray,
                                                                                    np.ndarray]:
    """Index pairs (i_est, i_ref) matching each estimate time to the nearest reference time."""
    t_ref = np.asarray(t_ref, float)
    order = np.argsort(t_ref)
    ts = t_ref[order]
    j = np.clip(np.searchsorted(ts, t_est), 1, len(ts) - 1)
    left, right = ts[j - 1], ts[j]
    pick = np.where(np.abs(t_est - left) <= np.abs(t_est - right), j - 1, j)
    ok = np.abs(ts[pick] - t_est) <= max_dt_s
    return np.flatnonzero(ok), order[pick[ok]]
