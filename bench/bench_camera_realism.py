"""The realistic camera against the ideal one (issue 14): the tracker on rendered frames,
and the camera flight's real-time factor.

**Rendered** (:func:`run`): bench_tracker's scripted outdoor flight (hover, translations
up to 1 m/s, a climb and a yaw turn, 3 m high), rendered twice from the same poses: by the
ideal camera (``CameraRenderer``: the calibration's lens, 2 DN i.i.d. noise) and by
``RealisticCamera`` with ``worlds/pelican_real.json``'s camera and ground sections (the true
lens, mounting, exposure, motion blur from the scripted velocity and rates, the sensor's
noise), over ``seeds`` seeds of the realism draws; the realistic camera first takes
``AE_WARMUP_FRAMES`` frames at the first pose (its AEC settles, as on the ground before a
flight). The tracker (``vision.tracker.Tracker``,
mapper in line, as the lockstep companion runs it) is given the nominal calibration both
times. Figures per camera: tracked share after the initialisation, ATE (Umeyama similarity
alignment) as a share of the path flown, tracker CPU time per frame (median), render time
per frame (median); for the realistic camera the median and worst over the seeds, and the
ratios to the ideal.

**Flights** (:func:`run_flights`, ``--flights``): bench/short_hover.json on the camera in
lockstep, ``--realism pelican_real`` beside ``--realism ideal`` and beside the profile
without its camera and ground sections, each flown ``repeats`` times alternating (the best
real-time factor of each kept, and the median beside it: the CPU is shared). Issue 14 asks
the realistic world's camera flight to keep at least 80 % of the ideal's real-time factor.
The realistic IMU and rotors run compiled (:mod:`sim.realism_kernels`) for that.

``python -m bench.bench_camera_realism [--seeds N] [--flights [--repeats N]]`` prints the
figures.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.bench_flights import sitl_run
from bench.bench_tracker import FINISH_INIT_S, RATE_HZ, _flight
from sim.camera import CameraRenderer, scripted_flight
from sim.camera_effects import RealisticCamera
from sim.realism import load_realism, profile_path
from sim.world import WorldConfig, make_world
from vision.camera import CameraModel, default_calibration_path
from vision.evaluation import absolute_trajectory_error, path_length
from vision.tracker import Tracker, TrackingQuality

ROOT = Path(__file__).resolve().parent.parent
HOVER = ROOT / "bench" / "short_hover.json"
#: frames the realistic camera takes at the first pose before the flight (its AEC settles;
#: in the sim the camera runs from the start, on the ground)
AE_WARMUP_FRAMES = 30


def track(cam: CameraModel, frames: list[np.ndarray], times_usec: list[int],
          truth: np.ndarray) -> dict[str, float]:
    """Run the tracker on ``frames``; tracked share, ATE share of path, CPU ms per frame."""
    tracker = Tracker(cam, threaded_mapper=False)
    tracker.start_initialisation()
    est, gt, cpu = [], [], []
    i0 = None
    try:
        for i, (img, t_us) in enumerate(zip(frames, times_usec, strict=True)):
            c0 = time.thread_time()
            r = tracker.process(img, t_us)
            if i0 is not None:
                cpu.append(time.thread_time() - c0)
            if i0 is None and t_us >= FINISH_INIT_S * 1e6:
                res = tracker.finish_initialisation()
                if not res.success:
                    return {"tracked_share": 0.0, "ate_pct_of_path": float("nan"),
                            "track_ms_median": float("nan")}
                i0 = i
            if i0 is not None and r.quality is not TrackingQuality.LOST:
                est.append(r.position_map)
                gt.append(truth[i])
    finally:
        tracker.close()
    assert i0 is not None
    n_after = len(frames) - i0
    share = len(est) / max(1, n_after)
    if len(est) > 3:
        ate = absolute_trajectory_error(np.array(est), np.array(gt)).rmse
        ate_pct = 100.0 * ate / max(path_length(np.array(gt)), 1e-9)
    else:
        ate_pct = float("nan")
    return {"tracked_share": share, "ate_pct_of_path": ate_pct,
            "track_ms_median": 1e3 * statistics.median(cpu) if cpu else float("nan")}


def run(seeds: int = 3, duration_scale: float = 1.0) -> dict[str, float]:
    """The rendered comparison (module docstring); the figures by name."""
    nominal = CameraModel.load(default_calibration_path())
    prof = load_realism("pelican_real")
    if prof is None or prof.camera is None or prof.ground is None:
        raise RuntimeError("bench: worlds/pelican_real.json has no camera section")
    world = make_world(WorldConfig(kind="outdoor", seed=11))
    samples = scripted_flight(_flight(), RATE_HZ)
    samples = samples[: int(len(samples) * duration_scale)]
    truth = np.array([s.pos_ned_m for s in samples])
    times = [s.time_usec for s in samples]

    ideal = CameraRenderer(nominal, world, seed=12)
    r_ms = []
    frames = []
    for s in samples:
        t0 = time.thread_time()
        frames.append(ideal.render(s.pos_ned_m, s.q_wxyz))
        r_ms.append(1e3 * (time.thread_time() - t0))
    out: dict[str, float] = {}
    base = track(nominal, frames, times, truth)
    out.update({f"ideal_{k}": v for k, v in base.items()})
    out["ideal_render_ms_median"] = statistics.median(r_ms)

    per_seed: dict[str, list[float]] = {}
    for seed in range(1, seeds + 1):
        rc = RealisticCamera(nominal, world, "outdoor", prof.camera, prof.ground, seed)
        s0 = samples[0]
        for _ in range(AE_WARMUP_FRAMES):  # the camera runs before the flight: AEC settled
            rc.frame(s0.pos_ned_m, s0.q_wxyz, s0.vel_ned_mps, s0.omega_body_rps, 0.0)
        frames, r_ms, samples_n = [], [], []
        for s in samples:
            t0 = time.thread_time()
            frames.append(rc.frame(s.pos_ned_m, s.q_wxyz, s.vel_ned_mps, s.omega_body_rps,
                                   s.time_usec * 1e-6))
            r_ms.append(1e3 * (time.thread_time() - t0))
            samples_n.append(rc.last_samples)
        fig = track(nominal, frames, times, truth)
        fig["render_ms_median"] = statistics.median(r_ms)
        fig["blur_samples_mean"] = float(np.mean(samples_n))
        fig["exposure_ms_last"] = 1e3 * rc.last_exposure_s
        for k, v in fig.items():
            per_seed.setdefault(k, []).append(v)
    for k, vals in per_seed.items():
        worst = min(vals) if k == "tracked_share" else max(vals)
        out[f"real_{k}_median"] = float(np.median(vals))
        out[f"real_{k}_worst"] = float(worst)
    out["real_over_ideal_tracked_share"] = out["real_tracked_share_median"] / max(
        out["ideal_tracked_share"], 1e-9)
    out["real_over_ideal_ate"] = out["real_ate_pct_of_path_median"] / out[
        "ideal_ate_pct_of_path"]
    out["real_over_ideal_render_ms"] = out["real_render_ms_median_median"] / out[
        "ideal_render_ms_median"]
    out["seeds"] = float(seeds)
    return out


def run_ablation(duration_scale: float = 1.0, seed: int = 1) -> dict[str, float]:
    """Each camera effect of the profile alone (the others off), one seed: ATE share of the
    path, tracked share and the ATE over the ideal camera's."""
    from dataclasses import replace

    from sim.camera_realism import CAMERA_EFFECTS, camera_all_off

    nominal = CameraModel.load(default_calibration_path())
    prof = load_realism("pelican_real")
    assert prof is not None and prof.camera is not None and prof.ground is not None
    world = make_world(WorldConfig(kind="outdoor", seed=11))
    samples = scripted_flight(_flight(), RATE_HZ)
    samples = samples[: int(len(samples) * duration_scale)]
    truth = np.array([s.pos_ned_m for s in samples])
    times = [s.time_usec for s in samples]
    ideal = CameraRenderer(nominal, world, seed=12)
    base = track(nominal, [ideal.render(s.pos_ned_m, s.q_wxyz) for s in samples], times,
                 truth)
    out = {"ideal_ate_pct_of_path": base["ate_pct_of_path"]}
    none = camera_all_off(prof.camera)
    for name, flag in CAMERA_EFFECTS.items():
        value = getattr(prof.camera, flag)
        if not (value if isinstance(value, bool) else value.enabled):
            continue
        cam = replace(none, **{flag: value})
        rc = RealisticCamera(nominal, world, "outdoor", cam, prof.ground, seed)
        s0 = samples[0]
        for _ in range(AE_WARMUP_FRAMES):
            rc.frame(s0.pos_ned_m, s0.q_wxyz, s0.vel_ned_mps, s0.omega_body_rps, 0.0)
        frames = [rc.frame(s.pos_ned_m, s.q_wxyz, s.vel_ned_mps, s.omega_body_rps,
                           s.time_usec * 1e-6) for s in samples]
        fig = track(nominal, frames, times, truth)
        out[f"only_{name}_ate_pct_of_path"] = fig["ate_pct_of_path"]
        out[f"only_{name}_tracked_share"] = fig["tracked_share"]
        out[f"only_{name}_ate_over_ideal"] = fig["ate_pct_of_path"] / base["ate_pct_of_path"]
    return out


def run_flights(out_dir: str | Path = ROOT / "out" / "bench" / "camera_realism",
                repeats: int = 3) -> dict[str, float]:
    """The lockstep camera flight's real-time factor with each realism (module docs)."""
    out = Path(out_dir)
    doc = json.loads(profile_path("pelican_real").read_text())
    doc.pop("camera", None)
    doc.pop("ground", None)
    doc["name"] = "pelican_real_without_camera"
    with tempfile.TemporaryDirectory() as tmp:
        nocam = Path(tmp) / "pelican_real_without_camera.json"
        nocam.write_text(json.dumps(doc))
        rtf: dict[str, list[float]] = {"ideal": [], "real": [], "real_nocam": []}
        refs = {"ideal": "ideal", "real": "pelican_real", "real_nocam": str(nocam)}
        for k in range(repeats):
            for name, ref in refs.items():
                rep = sitl_run(HOVER, "camera", 0.0, out / f"{name}_{k + 1}",
                               extra=["--realism", ref])
                rtf[name].append(float(rep["real_time_factor"]))
    best = {k: max(v) for k, v in rtf.items()}
    med = {k: statistics.median(v) for k, v in rtf.items()}
    return {
        "ideal_camera_rtf": best["ideal"],
        "real_camera_rtf": best["real"],
        "real_without_camera_effects_rtf": best["real_nocam"],
        "real_over_ideal_rtf": best["real"] / best["ideal"],
        "camera_effects_rtf_share": best["real"] / best["real_nocam"],
        # the medians: one slow flight (the CPU is shared) moves a best-of less than it
        # moves a mean, but a lucky one moves it; the median ratio shows both are near
        "ideal_camera_rtf_median": med["ideal"],
        "real_camera_rtf_median": med["real"],
        "real_over_ideal_rtf_median": med["real"] / med["ideal"],
        "flights_per_world": float(repeats),
    }


def main(argv: list[str] | None = None) -> int:
    """Print the figures."""
    p = argparse.ArgumentParser(prog="python -m bench.bench_camera_realism")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--flights", action="store_true", help="also fly the RTF comparison")
    p.add_argument("--repeats", type=int, default=3,
                   help="flights per world for the RTF comparison (default 3)")
    p.add_argument("--ablation", action="store_true", help="also each effect alone (seed 1)")
    p.add_argument("--duration-scale", type=float, default=1.0,
                   help="fly this share of the scripted flight (default all)")
    a = p.parse_args(argv)
    figs = run(a.seeds, a.duration_scale)
    if a.ablation:
        figs.update(run_ablation(a.duration_scale))
    if a.flights:
        figs.update(run_flights(repeats=max(1, a.repeats)))
    for k, v in figs.items():
        print(f"{k:40s} {v:12.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
