"""Fault injection (issue 8): the fault hooks, then every case of `sitl faults` in its CI
short form.

GIVEN the SITL stack in lockstep (so a seed gives the same flight)
WHEN `sitl faults --short` flies each fault case (vision dropouts of 2 s and 10 s, a
     textureless region, the companion killed and restarted, 20 % loss and +100 ms on the
     onboard link, a 2 m pressure step, the GCS link lost, the offboard stream stopped, a
     VSLAM reset on a leg)
THEN each case's expected behaviour holds (sitl/faults.py asserts it check by check and
     writes faults.md and faults.json), nothing crashes (clean exits, no traceback, tilt
     under 60 degrees, touchdowns under 1 m/s) and the tlog reads to its last packet.

The flights take about 4 minutes on a quiet 2-core machine (mocap cases ~15 s each,
camera cases ~40 s). The 30-minute soak (`sitl faults --soak`) is not run here.
"""

import json
import math
import socket
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.config import ConfigError, validate
from sim.environment import DisturbanceSchedule
from sim.scenario import load_scenario, scenario_from_dict
from sim.sensors import Barometer, isa_pressure_pa, pressure_altitude_m
from sitl.faults import (
    Check,
    FaultCase,
    Flight,
    all_cases,
    at_most,
    memory_checks,
    record_mib_per_min,
    write_table,
)
from sitl.link_proxy import LinkImpairment

BASE = {"name": "t", "takeoff_alt_m": 1.4, "hover_s": 10.0}


# ------------------------------------------------------------------ scenario hooks
@pytest.mark.parametrize("event, field", [
    ({"t_s": 1, "type": "vision_dropout"}, "duration_s"),
    ({"t_s": 1, "type": "baro_step"}, "offset_m"),
])
def test_fault_events_need_their_fields(event, field):
    with pytest.raises(ConfigError, match=field):
        validate({**BASE, "timeline": [event]}, "scenario", "s.json")


def test_unknown_event_type_and_bad_poor_region_are_refused_naming_the_field(tmp_path):
    with pytest.raises(ConfigError, match=r"timeline\[0\]\.type"):
        validate({**BASE, "timeline": [{"t_s": 1, "type": "meteor"}]}, "scenario", "s.json")
    with pytest.raises(ConfigError, match=r"poor_regions\[0\]\.kind"):
        validate({**BASE, "poor_regions": [{"kind": "lava", "north_min_m": 0, "north_max_m": 1,
                                             "east_min_m": 0, "east_max_m": 1}]},
                 "scenario", "s.json")
    p = tmp_path / "s.json"
    p.write_text(json.dumps({**BASE, "poor_regions": [
        {"kind": "uniform", "north_min_m": 5, "north_max_m": 1, "east_min_m": 0,
         "east_max_m": 1}]}))
    with pytest.raises(ConfigError, match=r"s\.json: poor_regions\[0\]: .*max must exceed"):
        load_scenario(p)


def test_poor_regions_reach_the_scenario():
    sc = scenario_from_dict({**BASE, "poor_regions": [
        {"kind": "uniform", "north_min_m": 3, "north_max_m": 15, "east_min_m": -6,
         "east_max_m": 6}]})
    (r,) = sc.poor_regions
    assert (r.kind, r.north_min_m, r.east_max_m) == ("uniform", 3.0, 6.0)


@pytest.mark.parametrize("t_rel, blocked, offset", [
    (0.99, False, 0.0), (1.0, True, 0.0), (2.99, True, 0.0), (3.0, False, 0.0),
    (4.99, False, 0.0), (5.0, False, 2.0), (1000.0, False, 2.0)])
def test_schedule_of_dropouts_and_pressure_steps(t_rel, blocked, offset):
    sc = scenario_from_dict({**BASE, "timeline": [
        {"t_s": 1, "type": "vision_dropout", "duration_s": 2},
        {"t_s": 5, "type": "baro_step", "offset_m": 2.0}]})
    ds = DisturbanceSchedule(sc.timeline, 10.0)
    assert ds.vision_blocked(10.0 + t_rel) is blocked
    assert ds.baro_offset_m(10.0 + t_rel) == offset


@given(st.floats(-100, 100))
def test_pressure_step_shifts_the_reading_by_exactly_its_altitude(offset_m):
    from sim.airframe import load_airframe

    spec = load_airframe("airframes/pelican.json").baro
    a = Barometer(spec, np.random.default_rng(3))
    b = Barometer(spec, np.random.default_rng(3))
    b.alt_offset_m = offset_m
    p_true = isa_pressure_pa(480.0)
    for k in range(5):
        a.update(k * 20_000, p_true, 15.0)
        b.update(k * 20_000, p_true, 15.0)
        assert b.pressure_alt_m - a.pressure_alt_m == pytest.approx(offset_m, abs=1e-6)
    assert pressure_altitude_m(isa_pressure_pa(offset_m)) == pytest.approx(offset_m, abs=1e-9)


# ------------------------------------------------------------------ the link proxy's core
@settings(max_examples=30, deadline=None)
@given(st.floats(0.0, 0.9), st.integers(0, 500_000), st.integers(0, 2**31))
def test_link_drops_its_share_and_holds_the_rest_for_the_latency(loss, latency_us, seed):
    link = LinkImpairment(loss, latency_us, seed)
    n = 2000
    kept = [link.offer(k * 10_000, bytes([k % 256])) for k in range(n)]
    assert link.stats.dropped == n - sum(kept)
    assert abs(link.stats.dropped / n - loss) < 0.05
    assert link.due((n - 1) * 10_000 + latency_us - 1) == [
        bytes([k % 256]) for k in range(n) if kept[k] and k * 10_000 + latency_us
        <= (n - 1) * 10_000 + latency_us - 1]  # in order, none early
    link.due(10**12)
    assert link.in_flight == 0
    assert link.stats.delivered == sum(kept)


def test_link_is_repeatable_and_refuses_bad_settings():
    runs = [[LinkImpairment(0.2, 0, 7).offer(0, b"x") for _ in range(1)] for _ in range(2)]
    assert runs[0] == runs[1]
    a, b = LinkImpairment(0.2, 0, 7), LinkImpairment(0.2, 0, 7)
    assert [a.offer(0, b"x") for _ in range(100)] == [b.offer(0, b"x") for _ in range(100)]
    for bad in (-0.1, 1.0):
        with pytest.raises(ValueError):
            LinkImpairment(bad, 0, 0)
    with pytest.raises(ValueError):
        LinkImpairment(0.1, -1, 0)


def test_link_proxy_cli_refuses_bad_arguments_in_one_line():
    r = subprocess.run([sys.executable, "-m", "sitl.link_proxy", "--listen", "127.0.0.1:1",
                        "--autopilot", "127.0.0.1:2", "--sync", "127.0.0.1:3", "--loss", "1.5"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "--loss" in r.stderr


# ------------------------------------------------------------------ the sim's sync clients
def test_a_late_sync_client_starts_at_its_next_sample_and_a_dropped_one_is_gone():
    from sim.airframe import load_airframe
    from sim.daemon import SimDaemon
    from sim.simulation import Simulation

    sc = scenario_from_dict(BASE)
    sim = Simulation(load_airframe(sc.airframe), sc, 0)
    d = SimDaemon(sim, sync_clients=0)
    try:
        a, b = socket.socketpair()
        b.sendall(b'{"hello": "companion", "period_us": 100000, "delay_us": 50000, '
                  b'"phase_us": 0, "rank": 0}\n')
        d._add_client(a, now_us=19_512_000)
        c, e = socket.socketpair()
        e.sendall(b'{"hello": "link_proxy", "period_us": 10000, "rank": 1}\n')
        d._add_client(c, now_us=0)
        a2, b2 = socket.socketpair()
        b2.sendall(b'{"hello": "mocap", "period_us": 100000, "vision_source": true}\n')
        d._add_client(a2, now_us=0)
        assert [x.name for x in d.clients] == ["companion", "mocap", "link_proxy"]  # rank
        # the first frame it is woken for is exposed after it joined (19.6 s, +50 ms)
        assert d.clients[0].wake_us == [19_650_000]
        assert d.clients[1].vision_source and not d.clients[0].vision_source
        d._drop("companion")
        assert [x.name for x in d.clients] == ["mocap", "link_proxy"]
    finally:
        d.close()
        sim.close()


# ------------------------------------------------------------------ the companion restarted
def test_a_companion_started_in_flight_takes_no_ground_reference_from_the_flight():
    from companion.core import CompanionCore
    from vision.camera import CameraModel, default_calibration_path

    core = CompanionCore(CameraModel.load(default_calibration_path()), threaded_mapper=False)
    try:
        hpa = isa_pressure_pa(481.4) / 100.0  # 1.4 m above a ground at 480 m
        core.on_pressure(1_000, hpa)  # before any HEARTBEAT: it may be flying
        assert core._ground_n == 0
        core.on_heartbeat(True, 6 << 16)  # armed, OFFBOARD: flying
        core.on_pressure(2_000, hpa)
        assert core._ground_n == 0
        core.on_heartbeat(False, 0)  # disarmed: on the ground, the reference is taken
        core.on_pressure(3_000, isa_pressure_pa(480.0) / 100.0)
        core.on_heartbeat(False, 0)  # still disarmed after it: the sample counts
        assert core._ground_n == 1
        assert core.ground_alt_m == pytest.approx(480.0, abs=1e-3)
    finally:
        core.close()


# ------------------------------------------------------------------ a diverged estimate
@pytest.mark.parametrize("vel", [(709.07, -744.44, 163.77), (float("nan"),) * 3,
                                 (float("inf"), -float("inf"), 0.0)])
def test_a_diverged_estimate_does_not_stop_the_autopilots_telemetry(vel):
    """Found by vslam_reset_waypoint_leg: a 700 m/s estimate overflowed GLOBAL_POSITION_INT's
    int16 cm/s fields and the autopilot died in flight (struct.error)."""
    from autopilot_shim.flight import FlightCore
    from autopilot_shim.params import ParamStore
    from autopilot_shim.telemetry import Telemetry
    from wire.mav import mavlink

    core = FlightCore(ParamStore())
    core.estimate = lambda: ((237.8, -241.5, 79.2), vel)  # type: ignore[method-assign]
    m = Telemetry(core).build(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
    m.pack(mavlink.MAVLink(None))  # packs: every field in range
    assert all(-32767 <= c <= 32767 for c in (m.vx, m.vy, m.vz))
    if vel[0] > 1000:
        assert (m.vx, m.vy) == (32767, -32767)


# ------------------------------------------------------------------ table and soak figures
def test_memory_growth_beyond_the_recorders_is_what_is_asserted():
    t = np.arange(0.0, 1800.0, 10.0)
    flat = [(float(x), "autopilot", 100.0 + 0.01 * (x % 3)) for x in t]
    leak = [(float(x), "companion", 200.0 + 1.0 * x / 60.0) for x in t]  # 10 MiB / 10 min
    rec = [(float(x), "sim", 300.0 + 0.3 * x / 60.0) for x in t]  # its recorder's growth
    checks = memory_checks(flat + leak + rec, 300.0, 1800.0, 5.0, {"sim": 0.3})
    asserted = {c.what.split(":")[0]: c.ok for c in checks if c.rule != "reported"}
    assert asserted == {"autopilot": True, "companion": False, "sim": True}
    assert 0.2 < record_mib_per_min(15, 10.0, tuple) < 0.5


def test_the_table_lists_each_case_with_its_result_and_figures(tmp_path):
    from sitl.faults import CaseResult

    case = FaultCase("x_case", "a fault", "it copes", "mocap", {})
    ok = CaseResult(case, (at_most("drift [m]", 0.05, 0.1),), 10.0, 5.0)
    bad = CaseResult(FaultCase("y_case", "worse", "it copes", "camera", {}),
                     (Check("flag", "no", "yes", False),), 10.0, 5.0)
    write_table([ok, bad], tmp_path)
    md = (tmp_path / "faults.md").read_text()
    assert "1 of 2 cases pass" in md
    assert "| `x_case` | a fault | it copes | pass | drift [m]: 0.05 |" in md
    assert "**FAIL**" in md and "flag: no (needs yes)" in md
    js = json.loads((tmp_path / "faults.json").read_text())
    assert [c["passed"] for c in js["cases"]] == [True, False]


def test_touchdown_speed_is_the_descent_just_before_contact():
    sc = scenario_from_dict(BASE)
    f = Flight(FaultCase("t", "", "", "mocap", {}), sc, {}, None, {}, "", [], {}, [])  # type: ignore[arg-type]
    f.t = np.arange(0.0, 10.0, 0.005)
    f.vel = np.zeros((len(f.t), 3))
    f.on_ground = np.where(f.t < 3.0, 1.0, 0.0)
    f.on_ground[f.t >= 8.0] = 1.0
    f.vel[(f.t > 7.9) & (f.t < 8.0), 2] = 0.7
    (td,) = f.touchdowns()
    assert td[0] == pytest.approx(8.0) and td[1] == pytest.approx(0.7)


def test_cli_lists_the_cases_and_refuses_an_unknown_one():
    r = subprocess.run([sys.executable, "-m", "sitl.launcher", "faults", "--list"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0
    assert [ln.split(":")[0] for ln in r.stdout.splitlines()] == [c.name for c in
                                                                   all_cases(True)]
    r = subprocess.run([sys.executable, "-m", "sitl.launcher", "faults", "--case", "nope"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "unknown case 'nope'" in r.stderr and "Traceback" not in r.stderr


# ------------------------------------------------------------------ the flights (CI form)
@pytest.fixture(scope="module")
def table(tmp_path_factory):
    out = tmp_path_factory.mktemp("faults")
    r = subprocess.run([sys.executable, "-m", "sitl.launcher", "faults", "--short", "--out",
                        str(out)], capture_output=True, text=True, timeout=1500)
    assert (out / "faults.md").exists(), r.stderr[-3000:]
    data = json.loads((out / "faults.json").read_text())
    return {c["name"]: c for c in data["cases"]}, r, out


def _check(case, what):
    return next(c for c in case["checks"] if c["what"].startswith(what))


def _assert_passed(case):
    bad = [f"{c['what']}: {c['value']} (needs {c['rule']})" for c in case["checks"]
           if not c["ok"]]
    assert not bad, f"{case['name']}: " + "; ".join(bad)


def test_every_case_was_flown_and_the_table_written(table):
    cases, r, out = table
    assert list(cases) == [c.name for c in all_cases(True)]
    md = (out / "faults.md").read_text()
    for name in cases:
        assert f"| `{name}` |" in md
    assert r.returncode == (0 if all(c["passed"] for c in cases.values()) else 1)


def test_vision_dropout_2s_coasts_says_so_and_recovers_without_landing(table):
    c = table[0]["vision_dropout_2s"]
    _assert_passed(c)
    assert _check(c, "autopilot says position lost")["value"] <= 0.7
    assert _check(c, "estimate re-converged")["value"] <= 2.0


def test_vision_dropout_10s_fails_safe_lands_softly_and_flies_again(table):
    c = table[0]["vision_dropout_10s"]
    _assert_passed(c)
    assert _check(c, "fastest touchdown")["value"] < 1.0
    assert _check(c, "mission can resume")["ok"]


def test_textureless_region_loses_tracking_and_fails_safe_without_a_crash(table):
    c = table[0]["textureless_region"]
    _assert_passed(c)
    assert _check(c, "tracker reported lost")["ok"]
    assert _check(c, "companion stopped its setpoints")["ok"]


def test_companion_killed_and_restarted_reinitialises_on_command(table):
    c = table[0]["companion_restart"]
    _assert_passed(c)
    assert _check(c, "vslam init accepted")["ok"]
    assert _check(c, "vision back after the command")["value"] <= 8.0


def test_lossy_late_onboard_link_keeps_the_hover(table):
    c = table[0]["link_loss_latency"]
    _assert_passed(c)
    assert 0.14 <= _check(c, "measured loss")["value"] <= 0.26
    assert _check(c, "vision delay")["value"] == pytest.approx(0.15, abs=0.01)


def test_pressure_step_does_not_move_the_camera_vehicle(table):
    c = table[0]["baro_step_2m"]
    _assert_passed(c)
    assert _check(c, "true height change after the step")["value"] <= 0.1
    bias = _check(c, "scale EKF's pressure bias took the step")["value"]
    assert bias == pytest.approx(2.0, abs=0.3)


def test_gcs_link_lost_the_mission_goes_on(table):
    c = table[0]["gcs_link_lost"]
    _assert_passed(c)
    assert _check(c, "waypoints reached during the silence")["value"] >= 2


def test_offboard_stream_stopped_holds_then_lands(table):
    c = table[0]["offboard_stream_stopped"]
    _assert_passed(c)
    assert _check(c, "hold after COM_OF_LOSS_T")["ok"]
    assert _check(c, "land after COM_OF_LAND_T")["ok"]


def test_vslam_reset_on_a_leg_reinitialises_and_the_mission_resumes(table):
    c = table[0]["vslam_reset_waypoint_leg"]
    _assert_passed(c)
    assert _check(c, "whole mission flown after the restart")["ok"]


def test_nothing_crashed_and_every_tlog_reads_to_its_end(table):
    for c in table[0].values():
        assert _check(c, "every process exited cleanly")["ok"], c["name"]
        assert _check(c, "no traceback")["ok"], c["name"]
        assert _check(c, "tlog read to its end")["ok"], c["name"]
        assert math.isfinite(_check(c, "fastest touchdown")["value"])
