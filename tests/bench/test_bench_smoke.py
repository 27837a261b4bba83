"""Smoke runs of the benchmarks: tiny sizes, each run through ``python -m bench``'s main
as a user runs it, checking that it does the work it times (every packet parsed, every
message counted) and prints each figure beside a baseline measured in the same run, as a
finite ratio; and that the pieces they rest on (tlog delay reader, RotorPy airframe
conversion, the ratio rows) are right. No timing is asserted: these are not performance
tests. RotorPy is in the lock: its baseline runs, it is not skipped."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bench import __main__ as bench_main
from bench import (
    bench_flights,
    bench_lockstep,
    bench_mavlink,
    bench_plant,
    bench_tick,
    bench_tracker,
    bench_zenoh,
)
from sim.airframe import load_airframe
from sim.scenario import load_scenario
from sitl.launcher import VSLAM_INIT_AFTER_S
from wire.mav import Encoder, Parser, TlogWriter, mavlink


def finite_positive(figs, *names):
    for n in names:
        assert math.isfinite(figs[n]) and figs[n] > 0, (n, figs[n])


def _number(cell):
    word = cell.split()[0] if cell.split() else "-"
    return math.nan if word == "-" else float(word.replace(",", ""))


def printed_rows(name, bench, tmp_path, capsys):
    """Run ``bench`` as ``python -m bench`` does; the rows of the printed table for it as
    (figure, value, baseline, baseline value, ratio). Each must have a baseline measured
    in the run and a finite, positive ratio."""
    rc = bench_main.main(["--out", str(tmp_path)], benches={name: bench})
    text = capsys.readouterr().out
    assert rc == 0, text
    rows = []
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 7 and cells[0] == name:
            rows.append((cells[1], _number(cells[2]), cells[3], _number(cells[4]),
                         _number(cells[5])))
    assert rows, f"no summary row printed for {name}:\n{text}"
    for fig, value, base, base_value, ratio in rows:
        assert math.isfinite(value) and math.isfinite(base_value), (fig, base)
        assert math.isfinite(ratio) and ratio > 0, (fig, base, ratio)
        # the ratio printed is the figure over the baseline beside it (3 digits printed)
        assert ratio == pytest.approx(value / base_value, rel=0.02), (fig, base)
    return rows


# --------------------------------------------------------------------------- plant


def test_plant_bench_prints_the_plant_against_rotorpy_and_the_numpy_reference(tmp_path,
                                                                             capsys):
    rows = printed_rows("plant", lambda: bench_plant.run(n_fast=200, n_slow=20, rounds=1),
                        tmp_path, capsys)
    baselines = {base for _, _, base, _, _ in rows}
    assert baselines == {"RotorPy Multirotor.step (solve_ivp RK45)",
                         "plain numpy RK4 rigid body"}  # RotorPy ran (it is in the lock)


def test_numpy_reference_hovers_at_the_hover_rotor_speed():
    af = load_airframe(bench_plant.AIRFRAME)
    quad = bench_plant.NumpyQuad(af)
    s0 = quad.state.copy()
    cmd = np.full(4, bench_plant.hover_omega_rad_s(af))
    for _ in range(200):
        s = quad.step(0.001, cmd)
    assert np.abs(s[:3] - s0[:3]).max() < 1e-9
    assert np.abs(s[10:13]).max() < 1e-9


def _numpy_rates(af, cmd, steps):
    quad = bench_plant.NumpyQuad(af)
    for _ in range(steps):
        s = quad.step(0.001, cmd)
    return s[10:13]  # FRD body rates


def _rotorpy_rates(af, cmd, steps):
    from rotorpy.vehicles import multirotor as mr
    w = bench_plant.hover_omega_rad_s(af)
    state = {"x": np.array([0.0, 0.0, 1.4]), "v": np.zeros(3),
             "q": np.array([0.0, 0.0, 0.0, 1.0]), "w": np.zeros(3), "wind": np.zeros(3),
             "rotor_speeds": np.full(4, w)}
    v = mr.Multirotor(bench_plant.rotorpy_params(af), initial_state=state, aero=True)
    for _ in range(steps):
        state = v.step(state, {"cmd_motor_speeds": cmd}, 0.001)
    p, q, r = state["w"]  # FLU body rates
    return np.array([p, -q, -r])  # to FRD


@pytest.mark.parametrize("rotor, more", [
    (0, True),   # front right, CCW
    (2, True),   # front left, CW
    (1, False),  # rear left, CCW, slowed
])
def test_rotorpy_baseline_is_the_same_airframe_in_its_own_frame(rotor, more):
    """One rotor faster or slower: RotorPy (FLU, converted back to FRD) and the numpy
    reference (FRD, the airframe file's frame) turn the same way at about the same rate."""
    af = load_airframe(bench_plant.AIRFRAME)
    cmd = np.full(4, bench_plant.hover_omega_rad_s(af))
    cmd[rotor] *= 1.1 if more else 0.9
    a = _numpy_rates(af, cmd, 60)
    b = _rotorpy_rates(af, cmd, 60)
    assert np.all(np.sign(a) == np.sign(b)), (a, b)
    np.testing.assert_allclose(b, a, rtol=0.15, atol=1e-3)


# ---------------------------------------------------------------------- tick, lockstep


def test_tick_bench_prints_the_tick_against_its_budget_and_the_decode(tmp_path, capsys):
    rows = printed_rows("tick", lambda: bench_tick.run(n=300), tmp_path, capsys)
    assert {base for _, _, base, _, _ in rows} == {
        "1 ms tick budget", "the link's decode of one HIL_SENSOR",
        "pymavlink's decode of the same frame"}
    budget = {fig: (value, ratio) for fig, value, base, _, ratio in rows
              if base == "1 ms tick budget"}
    median, p99 = budget["autopilot 1 kHz tick, median"], budget["autopilot 1 kHz tick, p99"]
    assert p99[0] >= median[0] and p99[1] >= median[1]


def test_transport_only_lockstep_gives_a_real_time_factor():
    r = bench_lockstep.run(closed_loop=False, steps=300)
    assert set(r) == {"transport_only_rtf"}
    finite_positive(r, "transport_only_rtf")


# ---------------------------------------------------------------------------- mavlink


def test_flood_is_n_valid_packets_of_the_mix():
    data, n = bench_mavlink.flood(90)
    msgs = Parser().feed(data)
    assert n == 90 and len(msgs) == 90
    assert len({m.get_type() for m in msgs}) == 9


def test_mavlink_bench_parses_every_packet_with_both_parsers(tmp_path, capsys):
    r = bench_mavlink.run(n=450, rounds=1, chunk_sizes=(37, 4096), worst_repeat=3)
    for t in ("37B", "4096B"):
        assert r[f"parser_packets_{t}"] == r[f"pymavlink_packets_{t}"] == 450
    # the worst datagram yields nothing, its baseline (the same size of valid packets) all
    # its whole packets
    assert r["worst_datagram_messages"] == 0 and r["worst_datagram_bytes"] == 4096
    assert r["valid_datagram_messages"] >= 4096 // 80
    rows = printed_rows("mavlink", lambda: r, tmp_path, capsys)
    assert {base for _, _, base, _, _ in rows} == {"pymavlink parse_buffer",
                                                   "same size of valid packets"}
    assert len(rows) == 3  # both read sizes and the worst datagram


# ------------------------------------------------------------------------------ zenoh


def test_zenoh_fan_out_counts_every_published_message():
    r = bench_zenoh.fan_out(3, rate_scale=5.0, window_s=0.6)
    rates = [hz * 5.0 for hz in bench_zenoh_default_rates()]
    assert r["published"] == sum(int(0.6 * hz) for hz in rates)
    assert 0 <= r["lost"] <= 3 * r["published"]
    assert 0 <= r["lost_fraction"] <= 1
    finite_positive(r, "latency_median_ms", "latency_p99_ms")
    assert r["latency_p99_ms"] >= r["latency_median_ms"]


def bench_zenoh_default_rates():
    from wire.zenoh_keys import DEFAULT_RATES_HZ
    return list(DEFAULT_RATES_HZ.values())


def test_zenoh_run_prints_ratios_to_the_one_subscriber_baseline(tmp_path, capsys):
    r = bench_zenoh.run(counts=(1, 2), stress_scale=0, window_s=0.4)
    assert r["default_1sub_p99_over_1sub"] == 1.0  # the baseline against itself
    assert not any(k.startswith("x") for k in r)
    rows = printed_rows("zenoh", lambda: r, tmp_path, capsys)
    assert [(fig, base) for fig, _, base, _, _ in rows] == [
        ("telemetry to 2 subscribers, p99 latency", "1 subscriber")]


# ---------------------------------------------------------------------------- tracker


def test_tracker_bench_short_flight_prints_time_and_ate_against_opencv(tmp_path, capsys):
    r = bench_tracker.run(duration_scale=0.2)
    finite_positive(r, "tracker_ate_pct_of_path", "path_m")
    assert 0 < r["tracker_tracked_fraction"] <= 1
    rows = printed_rows("tracker", lambda: r, tmp_path, capsys)
    assert {base for _, _, base, _, _ in rows} == {"OpenCV KLT + solvePnPRansac, same frames"}
    assert {fig for fig, *_ in rows} == {"tracker time per frame, median",
                                         "tracker time per frame, p99",
                                         "ATE (similarity-aligned RMSE)"}


# ---------------------------------------------------------------------------- flights


def _vision(enc, exposure_us):
    return enc.pack(mavlink.MAVLink_vision_position_estimate_message(
        exposure_us, 0.1, 0.2, -1.4, 0.0, 0.0, 0.0, [0.0] * 21, 0))


def test_vision_delay_is_arrival_minus_exposure_on_the_sim_clock(tmp_path):
    base = 1_700_000_000_000_000
    path = tmp_path / "flight.tlog"
    tlog = TlogWriter(path, base)
    comp, ap = Encoder(1, 197), Encoder(1, 1)
    tlog.write(1_000, ap.pack(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)))
    tlog.write(150_000, _vision(comp, 100_000))   # 50 ms
    tlog.write(151_000, _vision(comp, 100_000))   # the same estimate again: first counts
    tlog.write(262_000, _vision(comp, 200_000))   # 62 ms
    tlog.write(300_000, _vision(ap, 290_000))     # not from the companion
    tlog.close()
    got = sorted(bench_flights.vision_delays_us(path, base).tolist())
    assert got == [50_000, 62_000]
    assert [m.get_type() for _, m in bench_flights.read_tlog(path)][0] == "HEARTBEAT"


def test_delay_figures_are_ratios_to_the_modelled_latency():
    modelled_us = int(bench_flights.CAMERA_LATENCY_S * 1e6)
    f = bench_flights._delay_figures("x", np.array([modelled_us - 10_000, modelled_us,
                                                    modelled_us + 10_000]))
    assert f["x_delay_median_ms"] == modelled_us / 1e3
    assert f["x_delay_median_over_modelled"] == pytest.approx(1.0)  # on the model: 1
    assert f["x_vision_estimates"] == 3.0
    f = bench_flights._delay_figures("x", np.full(5, 2 * modelled_us))
    assert f["x_delay_median_over_modelled"] == pytest.approx(2.0)  # twice as late: 2
    with pytest.raises(RuntimeError, match="no VISION_POSITION_ESTIMATE"):
        bench_flights._delay_figures("x", np.array([], dtype=np.int64))


def test_a_failed_flight_raises_with_the_launchers_reason(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"name": "bad", "takeoff_alt_m": 1.0}')
    with pytest.raises(RuntimeError, match="hover_s"):
        bench_flights.sitl_run(bad, "mocap", 0.0, tmp_path / "run")


def test_short_camera_scenario_hovers_after_vslam_initialisation():
    sc = load_scenario(bench_flights.SHORT_CAMERA)
    camera_init_s = 6.0  # sitl.launcher.CAMERA_INIT_S, added by camera runs
    sc = sc.with_overrides(init_s=camera_init_s)
    assert sc.hover_start_s > sc.takeoff_at_s + VSLAM_INIT_AFTER_S
    assert sc.hover_s >= 5.0
    assert sc.max_sim_time_s < 90.0  # free running: sim time is wall time


# ----------------------------------------------------------------------- report, CLI


def test_summary_rows_cover_every_benchmark_run():
    results = {
        "tick": bench_tick.run(n=200),
        "mavlink": bench_mavlink.run(n=90, rounds=1, chunk_sizes=(512,), worst_repeat=2),
        "zenoh": {f"default_{n}sub_{k}": 1.0 for n in (1, 10) for k in (
            "msgs_per_s", "lost", "lost_fraction", "latency_median_ms", "latency_p99_ms",
            "median_over_1sub", "p99_over_1sub")},
    }
    rows = bench_main.summary(results)
    assert {r.benchmark for r in rows} == {"tick", "mavlink", "zenoh"}
    tick = [r for r in rows if r.baseline == "1 ms tick budget"]
    assert [r.baseline_value for r in tick] == [1000.0, 1000.0]
    for r in rows:  # each row: a figure, the baseline of the same run, and their ratio
        assert r.ratio == pytest.approx(r.value / r.baseline_value), r
    assert all(math.isfinite(r.ratio) for r in rows)
    assert "packets returned by both" in [r for r in rows if r.benchmark == "mavlink"][0].note


def test_main_writes_markdown_and_json_and_reports_a_failure(tmp_path, capsys):
    def boom():
        raise RuntimeError("it broke\nsecond line")

    benches = {"tick": lambda: bench_tick.run(n=100), "boom": boom}
    rc = bench_main.main(["--out", str(tmp_path)], benches=benches)
    assert rc == 1
    md = (tmp_path / "bench.md").read_text()
    doc = json.loads((tmp_path / "bench.json").read_text())
    assert "| tick | autopilot 1 kHz tick, median |" in md
    assert "- boom: RuntimeError: it broke" in md
    assert doc["errors"] == {"boom": "RuntimeError: it broke"}
    assert set(doc["results"]) == {"tick"}
    assert doc["summary"][0]["benchmark"] == "tick"
    assert "add `--flights`" in md
    assert md in capsys.readouterr().out


@pytest.mark.parametrize("x, text", [
    (float("nan"), "-"), (123456.7, "123,457"), (123.4, "123"), (12.34, "12.3"),
    (1.234, "1.23"), (0.01234, "0.012"), (0.0, "0"), (1.5e-5, "1.50e-05"),
])
def test_numbers_in_the_table(x, text):
    assert bench_main.fmt(x) == text
