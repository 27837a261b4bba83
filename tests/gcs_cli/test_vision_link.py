"""The vision link figures: arrival delay and jitter, rate and gaps, resets, scale
observability.

GIVEN synthetic tlogs (pymavlink packets behind 8-byte big-endian record times) with known
arrival delays, dropped frames, reset-counter steps and stamps on the autopilot's boot
clock, on its Unix clock (with SYSTEM_TIME) or on an unknown clock; EKF telemetry and
vertical velocities with known observable spans; and the three real PX4 ULogs
WHEN the vision link is analysed
THEN the figures are the ones computed here with numpy (and pyulog), and a delay that
     cannot be measured says why.
"""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from gcs_cli.log_analysis import extract
from gcs_cli.log_cli import READ_TYPES, analyze_file
from gcs_cli.vision_link import (
    GAP_FACTOR,
    SCALE_MIN_VZ_STD_M_S,
    SCALE_WINDOW_S,
    link_from_tlog,
    link_from_ulog,
    scale_from_ekf,
    scale_from_excitation,
)
from tests.gcs_cli import tlog_fixtures as fx
from wire.tlog import parse_tlog

M = fx.mavlink
ULOG_DIR = Path(__file__).resolve().parents[3] / "shared" / "data" / "ulog"
if not ULOG_DIR.is_dir():
    ULOG_DIR = Path("/work/shared/data/ulog")
TRANSIT_S = 0.003  # autopilot -> logger
PERIOD_S = 0.05  # 20 Hz camera
UNIX_OFF_US = 1_700_000_000_000_000


def vision_tlog(clock: str = "boot", n: int = 400, seed: int = 1, drop=(100, 101, 250, 251,
                252, 253), resets_at=(150, 300), odometry: bool = False,
                autopilot_times: bool = True):
    """Returns (tlog bytes, capture times [s], delays [s] of the frames kept, resets)."""
    rng = np.random.default_rng(seed)
    b = fx.TlogBuilder()
    if autopilot_times:
        for k in range(int(n * PERIOD_S / 0.02) + 50):
            t = k * 0.02
            b.add(t + TRANSIT_S, M.MAVLink_local_position_ned_message(
                int(round(t * 1e3)), 0.0, 0.0, -1.0, 0.0, 0.0, 0.0))
            if k % 50 == 0:
                b.add(t + TRANSIT_S, M.MAVLink_system_time_message(
                    UNIX_OFF_US + int(round(t * 1e6)), int(round(t * 1e3))))
    fx.heartbeat(b, 0.0)
    caps, delays, rcs = [], [], []
    rc = 0
    for k in range(n):
        if k in resets_at:
            rc += 1
        if k in drop:
            continue
        cap = 1.0 + k * PERIOD_S
        d = 0.030 + rng.uniform(0.0, 0.02)
        stamp = {"boot": cap, "unix": cap + UNIX_OFF_US * 1e-6, "other": cap + 12345.0}[clock]
        if odometry:
            msg = M.MAVLink_odometry_message(
                int(round(stamp * 1e6)), 0, 0, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [math.nan] * 21, [math.nan] * 21, rc)
        else:
            msg = M.MAVLink_vision_position_estimate_message(
                int(round(stamp * 1e6)), 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, [math.nan] * 21, rc)
        b.add(cap + d, msg, compid=197)
        caps.append(cap)
        delays.append(d)
        rcs.append(rc)
    return b.data(), np.array(caps), np.array(delays), np.array(rcs)


def link_of(data: bytes):
    d = parse_tlog(data, READ_TYPES)
    log = extract(d.records)
    return link_from_tlog(d.records, log.sysid, log.compid)


@pytest.mark.parametrize("clock", ["boot", "unix"])
def test_arrival_delay_and_jitter_are_the_injected_ones(clock):
    data, caps, d, _ = vision_tlog(clock)
    link = link_of(data)
    ar = link.as_dict()["arrival"]
    assert ar["measurable"], ar
    # The logger's clock is mapped by the fastest autopilot transit: it is taken out.
    want = (d - TRANSIT_S) * 1e3
    got = ar["delay_ms"]
    assert got["median"] == pytest.approx(float(np.median(want)), abs=0.01)
    assert got["jitter_std"] == pytest.approx(float(np.std(want)), abs=0.01)
    assert got["max"] == pytest.approx(float(want.max()), abs=0.01)
    assert ("SYSTEM_TIME" in ar["clock"]) == (clock == "unix")
    assert link.count == caps.size


def test_rate_gaps_and_resets_are_counted_on_the_capture_stamps():
    data, caps, _, rcs = vision_tlog()
    doc = link_of(data).as_dict()
    dt = np.diff(caps)
    nominal = float(np.median(dt))
    gaps = dt > GAP_FACTOR * nominal
    r = doc["rate"]
    assert r["rate_hz"] == pytest.approx((caps.size - 1) / (caps[-1] - caps[0]), rel=1e-9)
    assert r["gaps"]["count"] == int(gaps.sum()) == 2
    assert r["longest_interval_s"] == pytest.approx(float(dt.max()), abs=1e-6)
    assert r["longest_interval_s"] == pytest.approx(5 * PERIOD_S, abs=1e-6)
    assert [g["t_s"] for g in r["gaps"]["list"]] == pytest.approx(list(caps[:-1][gaps]),
                                                                  abs=1e-6)
    steps = np.nonzero(np.diff(rcs))[0] + 1
    rs = doc["resets"]
    assert rs["count"] == steps.size == 2
    assert [e["t_s"] for e in rs["events"]] == pytest.approx(list(caps[steps]), abs=1e-6)
    assert [(e["from"], e["to"]) for e in rs["events"]] == [(0, 1), (1, 2)]


def test_odometry_is_used_without_vision_position_estimates():
    data, caps, d, _ = vision_tlog(odometry=True)
    doc = link_of(data).as_dict()
    assert doc["source"] == "ODOMETRY"
    assert doc["resets"]["count"] == 2
    assert doc["arrival"]["delay_ms"]["median"] == pytest.approx(
        float(np.median(d - TRANSIT_S)) * 1e3, abs=0.01)


def test_a_stamp_beyond_int64_is_no_time_and_the_rest_are_measured():
    # GIVEN the usual vision link and one more estimate stamped 2^64 - 1 us (a hostile or
    #       corrupt uint64; the fuzz test found it escaping as an OverflowError)
    data, caps, d, _ = vision_tlog()
    b = fx.TlogBuilder()
    b.add(30.0, M.MAVLink_vision_position_estimate_message(
        2**64 - 1, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, [math.nan] * 21, 2), compid=197)
    # WHEN it is analysed
    doc = link_of(data + b.data()).as_dict()
    # THEN that estimate is left out and the others give the injected delay
    assert doc["count"] == len(caps)
    assert doc["arrival"]["delay_ms"]["median"] == pytest.approx(
        float(np.median(d - TRANSIT_S)) * 1e3, abs=0.01)


def test_stamps_on_an_unknown_clock_give_the_jitter_but_no_delay():
    data, _, d, _ = vision_tlog("other")
    ar = link_of(data).as_dict()["arrival"]
    assert not ar["measurable"]
    assert "no clock this log maps" in ar["reason"]
    rel = (d - d.min()) * 1e3
    assert ar["jitter_ms"]["jitter_std"] == pytest.approx(float(np.std(rel)), abs=0.01)
    assert ar["jitter_ms"]["min"] == pytest.approx(0.0, abs=1e-6)


def test_without_autopilot_times_the_delay_is_not_measurable():
    data, *_ = vision_tlog(autopilot_times=False)
    ar = link_of(data).as_dict()["arrival"]
    assert not ar["measurable"] and "time_boot_ms" in ar["reason"]


def test_scale_observable_while_the_ekf_learns_and_held_in_hover():
    t = np.arange(0.0, 20.0 + 1e-9, 0.25)
    rel = np.where(t < 6.0, 0.05, np.where(t < 10.0, 0.05 - 0.0075 * (t - 6.0),
                                           0.02 * (1.0 + 0.001 * (t - 10.0))))
    lam = np.where(t < 2.0, np.nan, 0.7)
    s = scale_from_ekf(t, lam, (rel * 0.7) ** 2)
    assert s["method"] == "ekf_variance"
    assert s["windows"] == 10
    assert s["uninitialised_s"] == pytest.approx(2.0)
    assert s["observable_s"] == pytest.approx(4.0)
    assert s["held_s"] == pytest.approx(14.0)
    assert s["first_observable_s"] == pytest.approx(6.0)
    assert s["share_observable"] == pytest.approx(4.0 / 18.0)
    assert [(i["start_s"], i["end_s"], i["state"]) for i in s["intervals"]] == [
        (0.0, 2.0, "uninitialised"), (2.0, 6.0, "held"), (6.0, 10.0, "observable"),
        (10.0, 20.0, "held")]


def test_scale_from_vertical_excitation_over_the_flight():
    rng = np.random.default_rng(4)
    t = np.arange(0.0, 30.0, 0.02)
    vz = 0.01 * rng.standard_normal(t.size) + np.where(
        (t >= 12.0) & (t < 16.0), 0.3 * np.sin(2 * np.pi * t), 0.0)
    s = scale_from_excitation(t, vz, [(4.0, 24.0)])
    # Independently: the std of vz in each 2 s window from 4 s.
    wins = [(4.0 + 2 * k, 6.0 + 2 * k) for k in range(10)]
    obs = [np.std(vz[(t >= a) & (t < b)]) >= SCALE_MIN_VZ_STD_M_S for a, b in wins]
    assert sum(obs) == 2
    assert s["observable_s"] == pytest.approx(SCALE_WINDOW_S * sum(obs))
    assert s["held_s"] == pytest.approx(SCALE_WINDOW_S * (len(wins) - sum(obs)))
    assert s["first_observable_s"] == pytest.approx(12.0)
    assert s["threshold"] == SCALE_MIN_VZ_STD_M_S and s["unit"] == "m/s"


def test_ulog_visual_odometry_arrival_rate_and_resets():
    t0 = 5_000_000
    cap = np.arange(100) * 33_333 + 1_000_000 + t0
    arr = cap + 8_000 + (np.arange(100) % 3) * 1_000
    keep = np.ones(100, bool)
    keep[40:43] = False
    rc = (np.arange(100) >= 70).astype(np.uint8)
    d = {"timestamp": arr[keep], "timestamp_sample": cap[keep], "reset_counter": rc[keep]}
    ulog = SimpleNamespace(start_timestamp=t0, data_list=[
        SimpleNamespace(name="vehicle_visual_odometry", multi_id=0, data=d)])
    doc = link_from_ulog(ulog).as_dict()
    delay = (arr[keep] - cap[keep]) * 1e-3
    assert doc["arrival"]["delay_ms"]["median"] == pytest.approx(float(np.median(delay)))
    assert doc["arrival"]["delay_ms"]["jitter_std"] == pytest.approx(float(np.std(delay)))
    assert doc["rate"]["gaps"]["count"] == 1
    assert doc["rate"]["longest_interval_s"] == pytest.approx(4 * 0.033333, abs=1e-6)
    assert doc["resets"]["count"] == 1
    assert doc["resets"]["events"][0]["t_s"] == pytest.approx((cap[70] - t0) * 1e-6)


@pytest.mark.parametrize("name", ["sample.ulg", "sample_px4_events.ulg",
                                  "sample_logging_tagged_and_default_params.ulg"])
def test_real_ulogs_have_no_vision_and_the_excitation_matches_pyulog(name):
    from pyulog import ULog

    path = ULOG_DIR / name
    doc = analyze_file(path)
    vl = doc["vision_link"]
    assert vl["present"] is False and "vehicle_visual_odometry" in doc["missing_topics"]
    s = vl["scale"]
    u = ULog(str(path))
    lp = max((d for d in u.data_list if d.name == "vehicle_local_position"),
             key=lambda d: len(d.data["timestamp"]))
    t = (lp.data["timestamp"].astype(np.int64) - u.start_timestamp) * 1e-6
    vz = lp.data["vz"].astype(float)
    spans = doc["in_flight"]["intervals_s"] or [[float(t[0]), float(t[-1])]]
    n_obs = n_all = 0
    for a0, b0 in spans:
        a, b = max(a0, t[0]), min(b0, t[-1])
        while a + SCALE_WINDOW_S <= b + 1e-9:
            m = (t >= a) & (t < a + SCALE_WINDOW_S)
            if m.sum() >= 3:
                n_all += 1
                n_obs += bool(np.std(vz[m]) >= SCALE_MIN_VZ_STD_M_S)
            a += SCALE_WINDOW_S
    assert s["windows"] == n_all > 0
    assert s["observable_s"] == pytest.approx(n_obs * SCALE_WINDOW_S)


def test_cli_text_shows_the_vision_link(tmp_path, capsys):
    from gcs_cli.cli import main

    data, *_ = vision_tlog()
    p = tmp_path / "v.tlog"
    p.write_bytes(data)
    assert main(["log", "analyze", str(p)]) == 0
    out = capsys.readouterr().out
    assert "vision link (VISION_POSITION_ESTIMATE): arrival delay median" in out
    assert "2 gaps" in out and "vision resets: 2" in out
