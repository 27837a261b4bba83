"""``gcs log analyze``: the tolerant tlog reader, the analysis (Table I, disturbances,
vision, scale EKF), the figures and the command line.

GIVEN tlogs written here with pymavlink (known errors, cut off, corrupted), and a real
hover_indoor SITL run
WHEN they are read and analysed
THEN the hover RMS is the known one (on the SITL run: the one recomputed here from the
     sim's truth record, to 1 mm, as report.json's is), a VSLAM flight's truth is taken
     into the vision frame and its scale error is the known one, every skipped packet is
     counted with its reason, and the figures draw the expected series.
"""

from __future__ import annotations

import json
import math
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gcs_cli.cli import main
from gcs_cli.log_analysis import WANTED_TYPES, analyze, extract
from gcs_cli.log_cli import analyze_file
from gcs_cli.plots import (
    DPI,
    FIGSIZE_IN,
    fig_disturbances,
    fig_hover,
    fig_reference_step,
    fig_scale_ekf,
    write_plots,
)
from tests.gcs_cli import tlog_fixtures as fx
from tests.gcs_cli.truth_check import expected_hover_rms_m
from wire.tlog import parse_tlog, read_tlog

REPO = Path(__file__).resolve().parents[2]


def analysis_of(data: bytes, **kw):
    d = parse_tlog(data, WANTED_TYPES)
    log = extract(d.records)
    return d, log, analyze(log, **kw)


# -- Table I against the setpoint and against the hover mean ------------------------------
@pytest.mark.parametrize("amp, freq", [
    ((0.05, 0.03, 0.01), 0.5),
    ((0.2, 0.0, 0.02), 0.25),
    ((0.001, 0.1, 0.0), 1.0),
])
def test_sinusoidal_error_about_the_setpoint_gives_amplitude_over_sqrt2(amp, freq):
    _, log, an = analysis_of(fx.sinusoid_hover(amp, freq).data())
    assert an.reference == "setpoint" and an.position_source == "estimate"
    assert an.phase_source == "whole_log" and len(an.phases) == 1
    assert an.hover_samples == 1000
    for i, axis in enumerate("xyz"):
        assert an.hover_rms_m[axis] == pytest.approx(amp[i] / math.sqrt(2), abs=2e-6)
    assert an.hover_rms_m["xy"] == pytest.approx(
        math.sqrt((amp[0] ** 2 + amp[1] ** 2) / 4), abs=2e-6)
    assert an.height_m == pytest.approx(1.5, abs=1e-6)  # no take-off: height above origin
    assert an.disturbances == []


def test_without_setpoint_the_hover_mean_is_the_reference_as_the_paper_outdoors():
    _, _, an = analysis_of(fx.sinusoid_hover((0.04, 0.02, 0.01), with_setpoint=False).data())
    assert an.reference == "hover_mean"
    assert an.hover_rms_m["x"] == pytest.approx(0.04 / math.sqrt(2), abs=2e-6)
    assert an.hover_rms_m["y"] == pytest.approx(0.02 / math.sqrt(2), abs=2e-6)
    assert an.phases[0].mean_pos_m == pytest.approx((1.0, 2.0, -1.5), abs=1e-6)


def flight(takeoff_at_s=2.0, land_at_s=30.0, end_s=34.0, alt_m=1.4, seed=3,
           disturbance=None, rate_hz=100.0, noise_m=0.004, land_by="command"):
    """A flight with commands: on the ground, take-off (setpoint step), hover with noise,
    land. ``disturbance(t_s) -> (3,)`` adds to the position error."""
    rng = np.random.default_rng(seed)
    b = fx.TlogBuilder()
    sp_ground = (0.0, 0.0, 0.0)
    sp_air = (0.0, 0.0, -alt_m)
    for k in range(int(end_s)):
        landing = land_by == "mode" and k >= land_at_s
        fx.heartbeat(b, float(k), custom_mode=fx.PX4_AUTO_LAND if landing else fx.PX4_OFFBOARD)
    b.add(takeoff_at_s - 1e-3, fx.mavlink.MAVLink_command_long_message(
        1, 1, fx.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, math.nan, math.nan, math.nan, 1.4),
        sysid=255, compid=190)
    b.add(takeoff_at_s - 1e-3, fx.mavlink.MAVLink_command_ack_message(
        fx.mavlink.MAV_CMD_NAV_TAKEOFF, 0))
    if land_by == "command":
        b.add(land_at_s - 1e-3, fx.mavlink.MAVLink_command_long_message(
            1, 1, fx.mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0), sysid=255,
            compid=190)
        b.add(land_at_s - 1e-3, fx.mavlink.MAVLink_command_ack_message(
            fx.mavlink.MAV_CMD_NAV_LAND, 0))
    noise = rng.normal(0.0, noise_m, size=(int(end_s * rate_hz), 3))
    errs = []
    for k in range(int(end_s * rate_hz)):
        t = k / rate_hz
        air = takeoff_at_s <= t < land_at_s
        sp = sp_air if air else sp_ground
        climb = min(1.0, (t - takeoff_at_s) / 2.0) if air else 0.0
        pos = np.array([0.0, 0.0, -alt_m * climb])
        e = noise[k] if air else np.zeros(3)
        if disturbance is not None and air:
            e = e + disturbance(t)
        errs.append((t, *e))
        fx.local_position(b, t, pos + e if climb >= 1.0 else pos)
        if k % int(rate_hz / 10) == 0:
            fx.position_target(b, t, sp)
    return b, np.array(errs)


def test_hover_window_starts_settle_after_takeoff_and_ends_at_the_land_command():
    b, errs = flight()
    _, _, an = analysis_of(b.data(), settle_s=8.0)
    assert an.phase_source == "commands"
    (ph,) = an.phases
    assert ph.began_by == "takeoff"
    assert ph.start_s == pytest.approx(2.0 + 8.0 - 1e-3, abs=1e-6)
    assert ph.end_s == pytest.approx(30.0 - 1e-3, abs=1e-6)
    m = (errs[:, 0] >= ph.start_s) & (errs[:, 0] < ph.end_s)
    want = np.sqrt(np.mean(errs[m, 1:4] ** 2, axis=0))
    got = [an.hover_rms_m[a] for a in "xyz"]
    assert got == pytest.approx(want, abs=1e-6)
    assert an.height_m == pytest.approx(1.4, abs=1e-3)
    assert an.takeoffs_s == pytest.approx((2.0 - 1e-3,))
    assert an.landings_s == pytest.approx((30.0 - 1e-3,))


def test_a_switch_to_a_landing_mode_ends_the_hover_without_a_land_command():
    b, _ = flight(land_at_s=25.0, land_by="mode")
    _, _, an = analysis_of(b.data(), settle_s=8.0)
    assert an.landings_s == pytest.approx((25.0,))
    (ph,) = an.phases
    assert ph.end_s == pytest.approx(25.0)


def test_a_setpoint_step_starts_a_new_hover_phase_after_settle():
    b, errs = flight(land_at_s=40.0, end_s=44.0)
    # Move the setpoint (and the vehicle) 1 m north at t = 20 s, commanded at 19.95 s.
    moved = fx.TlogBuilder()
    for t_us, pkt in b.records:
        m = fx.mavlink.MAVLink(None).decode(bytearray(pkt))
        t = t_us * 1e-6
        if m.get_type() in ("LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED") and \
                20.0 <= t < 40.0:
            m.x += 1.0
            moved.add(t, m)
        else:
            moved.records.append((t_us, pkt))
    moved.add(19.95, fx.mavlink.MAVLink_set_position_target_local_ned_message(
        int(19.95e3), 1, 1, fx.mavlink.MAV_FRAME_LOCAL_NED, 0b0000_1111_1111_1000,
        1.0, 0.0, -1.4, 0, 0, 0, 0, 0, 0, 0, 0), sysid=1, compid=197)
    _, _, an = analysis_of(moved.data(), settle_s=8.0)
    assert [p.began_by for p in an.phases] == ["takeoff", "setpoint_step"]
    assert an.phases[0].end_s == pytest.approx(19.95)
    assert an.phases[1].start_s == pytest.approx(19.95 + 8.0)
    assert an.steps_s[1] == pytest.approx(20.0)
    m = ((errs[:, 0] >= 9.999) & (errs[:, 0] < 19.95)) | (
        (errs[:, 0] >= 27.95) & (errs[:, 0] < 39.999))
    want = np.sqrt(np.mean(errs[m, 1] ** 2))
    assert an.hover_rms_m["x"] == pytest.approx(want, abs=1e-5)


def damped(t0_s: float, axis: int, peak_m: float, omega: float = 2.5, decay: float = 1.2):
    """e(t) = peak * g(tau) / max g, g = exp(-decay tau) sin(omega tau), tau = t - t0."""
    tau = np.linspace(0.0, 4.0, 40001)
    g = np.exp(-decay * tau) * np.sin(omega * tau)
    scale = peak_m / g.max()

    def e(t: float) -> np.ndarray:
        out = np.zeros(3)
        if t >= t0_s:
            tt = t - t0_s
            out[axis] = scale * math.exp(-decay * tt) * math.sin(omega * tt)
        return out

    return e, scale


@pytest.mark.parametrize("axis, peak", [(1, 0.4), (0, 0.25), (2, -0.15)])
def test_disturbance_peak_settling_and_overshoot_follow_report_py(axis, peak):
    t0 = 15.0
    e, scale = damped(t0, axis, abs(peak))
    sign = 1.0 if peak > 0 else -1.0
    b, _ = flight(land_at_s=40.0, end_s=44.0, disturbance=lambda t: sign * e(t),
                  noise_m=0.002)
    _, _, an = analysis_of(b.data(), settle_s=8.0)
    (d,) = an.disturbances
    assert d.axis == "xyz"[axis]
    assert d.t_s == pytest.approx(t0, abs=0.03)
    assert d.peak_deviation_m == pytest.approx(abs(peak), abs=0.01)
    # The analytic response on a dense grid, with report.py's definitions.
    tau = np.linspace(0.0, 10.0, 100001)
    g = scale * np.exp(-1.2 * tau) * np.sin(2.5 * tau)
    band = max(0.05, 0.1 * abs(peak))
    settle = tau[np.nonzero(np.abs(g) > band)[0][-1]]
    assert d.settle_time_s == pytest.approx(settle, abs=0.05)
    k = int(np.argmax(g))
    cross = k + int(np.nonzero(g[k:] <= 0)[0][0])
    after = (tau >= tau[cross]) & (tau < tau[cross] + 1.5)
    assert d.overshoot_m == pytest.approx(float(np.max(-g[after])), abs=0.01)
    # The response is left out of the hover RMS: what stays is the 2 mm noise.
    assert an.hover_rms_m["xyz"[axis]] == pytest.approx(0.002, rel=0.15)


# -- the tolerant reader ------------------------------------------------------------------
def test_reader_counts_every_packet_of_a_clean_log():
    b = fx.sinusoid_hover()
    d = parse_tlog(b.data())
    assert d.stats.packets_ok == len(b.records)
    assert d.stats.packets_skipped == 0 and d.stats.bytes_skipped == 0
    assert d.stats.message_names() == {"LOCAL_POSITION_NED": 1000,
                                       "POSITION_TARGET_LOCAL_NED": 200}


def test_reader_agrees_with_pymavlink_on_a_clean_log(tmp_path):
    from pymavlink import mavutil

    f = fx.sinusoid_hover(duration_s=5.0).write(tmp_path / "clean.tlog")
    ours = [(r.time_usec, r.msg.get_msgbuf()) for r in read_tlog(f).records]
    mlog = mavutil.mavlink_connection(str(f), dialect="common")
    theirs = []
    while (m := mlog.recv_match()) is not None:
        theirs.append((int(round(m._timestamp * 1e6)), bytes(m.get_msgbuf())))
    assert [bytes(b) for _, b in ours] == [b for _, b in theirs]
    assert [t for t, _ in ours] == pytest.approx([t for t, _ in theirs], abs=1)


@pytest.mark.parametrize("cut", [1, 5, 9, 20, -1])
def test_log_cut_off_mid_packet_keeps_the_rest_and_says_what_was_cut(tmp_path, cut):
    b = fx.sinusoid_hover()
    data = b.data()
    off, length = b.record_offsets()[-1]
    keep = off + (cut if cut > 0 else length - 1)
    d = parse_tlog(data[:keep])
    assert d.stats.packets_ok == len(b.records) - 1
    assert d.stats.skipped_packets["truncated"] == 1
    assert d.stats.skipped_bytes["truncated"] == keep - off
    assert d.stats.packets_skipped == 1
    f = tmp_path / "cut.tlog"
    f.write_bytes(data[:keep])
    doc = analyze_file(f)
    assert doc["read"]["skipped"]["truncated"] == {"packets": 1, "bytes": keep - off}
    assert doc["hover_rms_m"]["x"] == pytest.approx(0.05 / math.sqrt(2), abs=1e-4)


def test_corrupted_log_resyncs_and_counts_each_reason():
    b = fx.sinusoid_hover()
    data = bytearray(b.data())
    recs = b.record_offsets()
    # 1) a flipped payload byte (bad CRC) in record 10
    off, length = recs[10]
    data[off + 8 + 15] ^= 0x5A
    # 2) a flipped magic byte in record 20: out of sync until record 21
    off2, length2 = recs[20]
    data[off2 + 8] = 0x00
    # 3) a packet of an unknown message id (MAVLink 2, id 0xABCDEF), framed correctly
    payload = bytes(range(6))
    unk = (bytes([0xFD, len(payload), 0, 0, 7, 1, 1, 0xEF, 0xCD, 0xAB]) + payload
           + b"\x12\x34")
    off3, _ = recs[30]
    # 4) 37 bytes of junk before record 40 (after the insertion above shifts it)
    junk = bytes([0xFD, 0x03, 0xFE]) + bytes(34)
    off4, _ = recs[40]
    data = (data[:off3] + struct.pack(">Q", fx.BASE_USEC) + unk + data[off3:off4] + junk
            + data[off4:])
    d = parse_tlog(bytes(data))
    s = d.stats
    assert s.skipped_packets == {"bad_crc": 1, "garbage": 2, "unknown_msgid": 1,
                                 "truncated": 0}
    assert s.skipped_bytes["bad_crc"] == length
    assert s.skipped_bytes["unknown_msgid"] == 8 + len(unk)
    assert s.skipped_bytes["garbage"] == length2 + len(junk)
    assert s.packets_ok == len(b.records) - 2
    assert "1 bad crc" in s.summary() and "2 garbage" in s.summary()


def test_reader_survives_random_garbage_between_good_records():
    rng = np.random.default_rng(11)
    b = fx.sinusoid_hover(duration_s=4.0)
    data = bytearray()
    recs = b.record_offsets()
    raw = b.data()
    inserted = 0
    for i, (off, length) in enumerate(recs):
        if i % 17 == 5:
            junk = rng.integers(0, 256, size=int(rng.integers(1, 60)), dtype=np.uint8).tobytes()
            data += junk
            inserted += 1
        data += raw[off:off + length]
    d = parse_tlog(bytes(data))
    assert d.stats.packets_ok == len(recs)
    # One skip per run of junk (garbage, or bad CRC when the junk happens to hold a magic).
    assert d.stats.packets_skipped == inserted
    assert d.stats.bytes_skipped == len(data) - len(raw)


# -- vision and the scale EKF -------------------------------------------------------------
def vision_ekf_log(true_scale=2.2, est_scale=2.0, delay_s=0.05, with_velocity=True):
    """A 1 m circle with truth (HIL_STATE_QUATERNION), vision at 10 Hz with a gap, a reset
    and a tracking loss, and the scale EKF's NAMED_VALUE_FLOATs."""
    b = fx.TlogBuilder()
    fx.home_position(b, 0.0)
    for k in range(30):
        fx.heartbeat(b, float(k))
    r, w = 1.0, 2 * math.pi / 10.0
    ts = np.arange(0.0, 30.0, 0.01)
    ned = np.stack([r * np.cos(w * ts), r * np.sin(w * ts), -1.5 - 0.3 * np.sin(0.5 * w * ts)],
                   axis=1)
    vel = np.gradient(ned, ts, axis=0)
    lat, lon, alt = fx.ned_to_geodetic(ned)
    for i, t in enumerate(ts):
        fx.hil_state(b, float(t), lat[i], lon[i], alt[i], vel[i] if with_velocity else (0, 0, 0))
        if i % 10 == 0:
            fx.local_position(b, float(t), ned[i], vel[i])
            fx.position_target(b, float(t), ned[i])
    reset = 0
    for k in range(1, 300):
        t = k * 0.1
        if 121 <= k <= 129:
            continue  # a 1 s gap after t = 12 s
        if k >= 150:
            reset = 1
        stamp = t - delay_s
        i = int(round(stamp / 0.01))
        fx.vision_estimate(b, t, stamp, ned[i] * true_scale / est_scale, reset)
    for k in range(120):
        t = 0.25 * k
        if t < 2.0:
            continue
        fx.named_value(b, t, "EKF_CONV", 1.0 if t >= 3.25 else 0.0)
        fx.named_value(b, t, "EKF_SCALE", est_scale)
        fx.named_value(b, t, "EKF_SVAR", 1e-4)
        fx.named_value(b, t, "EKF_BIAS", 0.1 + 0.001 * t)
        fx.named_value(b, t, "EKF_HGT", 1.5)
        fx.named_value(b, t, "VS_STATE", 3.0 if 20.0 <= t < 21.0 else 2.0)
    return b, ned, ts


def test_truth_from_hil_state_quaternion_is_the_local_frame_to_millimetres():
    b, ned, ts = vision_ekf_log()
    _, log, _ = analysis_of(b.data())
    assert log.truth_origin == "HOME_POSITION, fused with velocity"
    assert np.allclose(log.truth.t_s, ts)
    err = log.truth.v - ned
    assert np.abs(err[:, 2]).max() < 1e-3  # alt in mm
    assert np.sqrt(np.mean(err[:, :2] ** 2)) < 1e-3  # 11 mm steps fused with velocity


def test_truth_without_velocity_is_not_smoothed_into_a_wrong_trajectory():
    b, ned, _ = vision_ekf_log(with_velocity=False)
    _, log, _ = analysis_of(b.data())
    assert log.truth_origin == "HOME_POSITION"
    err = log.truth.v[:, :2] - ned[:, :2]
    assert np.abs(err).max() < 0.011  # within one latitude step (11 mm)


def test_vision_rate_gaps_delay_resets_and_tracking_losses():
    b, _, _ = vision_ekf_log(delay_s=0.05)
    _, _, an = analysis_of(b.data())
    v = an.vision
    assert v["rate_hz"] == pytest.approx(10.0, rel=0.05)
    assert v["period_s"] == pytest.approx(0.1, abs=1e-6)
    assert v["gaps"]["count"] == 1
    assert v["gaps"]["longest_s"] == pytest.approx(1.0, abs=1e-6)
    assert v["delay_ms"]["median"] == pytest.approx(50.0, abs=1e-3)
    assert v["resets"]["count"] == 1 and v["resets"]["t_s"] == pytest.approx([15.0])
    assert v["tracking"]["losses"] == 1
    assert v["tracking"]["lost_time_s"] == pytest.approx(1.0)


def test_scale_ekf_convergence_and_final_values():
    b, _, _ = vision_ekf_log(true_scale=2.2, est_scale=2.0)
    _, _, an = analysis_of(b.data())
    e = an.ekf
    assert e["present"]
    assert e["time_to_converge_s"] == pytest.approx(1.25)
    assert e["final"]["scale"] == pytest.approx(2.0)
    assert e["final"]["bias_m"] == pytest.approx(0.1 + 0.001 * 29.75, abs=1e-6)
    # a circle is no hover: the scale error is defined over the hover only
    assert "true_scale" not in e and "hover" in e["true_scale_note"]


def vslam_hover_log(offset_m=(0.02, -0.03, -0.05), amp_m=(0.004, 0.002, 0.003),
                    lam_true=0.66, lam_est=0.65, height_m=1.4, sim_truth=False,
                    arm_frd_m=None, roll_rad=0.0):
    """20 s of hover over a fixed setpoint (1, 2, -1.4) with truth (HIL_STATE_QUATERNION at
    100 Hz, a sine about the setpoint of ``amp_m``), flown in a VSLAM frame displaced by
    ``offset_m`` (vision = truth - offset, setpoints in the vision frame), and the scale EKF
    reporting ``lam_est`` and the height that explains the map height ``lam_true x h``
    (``h`` the camera's: ``arm_frd_m`` [m, FRD] from the body, rolled by ``roll_rad``).
    ``sim_truth``: the simulator's float LOCAL_POSITION_NED beside the quantised truth;
    ``arm_frd_m`` not None: its DEBUG_VECT CAM_ARM too."""
    b = fx.TlogBuilder()
    fx.home_position(b, 0.0)
    sp = np.array([1.0, 2.0, -height_m])
    off = np.array(offset_m)
    ts = np.arange(0.0, 20.0, 0.01)
    w = 2 * math.pi * 0.5 * ts
    err = np.stack([amp_m[0] * np.sin(w), amp_m[1] * np.cos(w), amp_m[2] * np.sin(2 * w)], 1)
    truth = sp + off + err  # in the sim's frame
    vel = np.gradient(truth, ts, axis=0)
    lat, lon, alt = fx.ned_to_geodetic(truth)
    q = (math.cos(roll_rad / 2), math.sin(roll_rad / 2), 0.0, 0.0)
    arm = np.zeros(3) if arm_frd_m is None else np.asarray(arm_frd_m, float)
    # the arm's down component in NED after the roll about x: y sin + z cos
    arm_down_m = arm[1] * math.sin(roll_rad) + arm[2] * math.cos(roll_rad)
    for i, t in enumerate(ts):
        fx.hil_state(b, float(t), lat[i], lon[i], alt[i], vel[i], q)
        if sim_truth:
            fx.sim_local_position(b, float(t), truth[i], vel[i])
        if arm_frd_m is not None and i % 100 == 0:
            fx.camera_arm(b, float(t), arm_frd_m)
        if i % 10 == 0:
            # the autopilot's own estimate: off by 5 cm, which must never stand in for truth
            fx.local_position(b, float(t), truth[i] - off + 0.05)
            fx.position_target(b, float(t), sp)
            fx.vision_estimate(b, float(t) + 0.03, float(t), truth[i] - off, 0)
        if i % 25 == 0:
            h = -(truth[i, 2] + arm_down_m)
            fx.named_value(b, float(t), "VS_STATE", 2.0)
            fx.named_value(b, float(t), "EKF_SCALE", lam_est)
            fx.named_value(b, float(t), "EKF_HGT", lam_true * h / lam_est)
            fx.named_value(b, float(t), "EKF_BIAS", 0.1)
            fx.named_value(b, float(t), "EKF_CONV", 1.0)
    return b


def test_a_vslam_hover_is_measured_in_the_vision_frame_with_its_scale_error():
    _, _, an = analysis_of(vslam_hover_log().data())
    assert an.position_source == "truth" and an.reference == "setpoint"
    assert an.frame_offset_m == pytest.approx((0.02, -0.03, -0.05), abs=1e-3)
    # without the offset in the error: the sine alone (whole periods), to the truth's
    # quantisation in the log (1 mm altitude, fused 11 mm latitude steps)
    assert an.hover_rms_m["x"] == pytest.approx(0.004 / math.sqrt(2), abs=5e-4)
    assert an.hover_rms_m["y"] == pytest.approx(0.002 / math.sqrt(2), abs=5e-4)
    assert an.hover_rms_m["z"] == pytest.approx(0.003 / math.sqrt(2), abs=5e-4)
    e = an.ekf
    assert e["true_scale"] == pytest.approx(0.66, rel=1e-3)
    assert e["scale_estimate"] == pytest.approx(0.65, rel=1e-6)
    assert e["scale_error_pct"] == pytest.approx(100 * (1 - 0.65 / 0.66), abs=0.1)


def test_the_simulators_float_truth_is_taken_over_the_quantised_one():
    # GIVEN the same hover with the simulator's LOCAL_POSITION_NED (component 51) logged
    _, log, an = analysis_of(vslam_hover_log(sim_truth=True).data())
    # THEN the truth is that one, to float precision (not the fused 11 mm steps), and the
    # autopilot's own LOCAL_POSITION_NED (component 1, 5 cm off) is not taken for it
    assert "component 51" in log.truth_origin
    assert an.frame_offset_m == pytest.approx((0.02, -0.03, -0.05), abs=1e-6)
    assert an.hover_rms_m["x"] == pytest.approx(0.004 / math.sqrt(2), abs=2e-6)
    assert an.hover_rms_m["y"] == pytest.approx(0.002 / math.sqrt(2), abs=2e-6)
    assert an.hover_rms_m["z"] == pytest.approx(0.003 / math.sqrt(2), abs=2e-6)


@pytest.mark.parametrize(("arm_frd_m", "roll_deg"), [
    ((0.0, 0.0, -0.05), 0.0),     # camera 5 cm above the centre of gravity
    ((0.0, 0.0, 0.08), 0.0),      # 8 cm below
    ((0.0, 0.12, 0.03), 10.0),    # 12 cm right, rolled right: lower by 0.12 sin 10 deg
    ((0.06, -0.02, -0.04), -5.0),
])
def test_the_true_scale_is_the_cameras_height_from_the_logged_lever_arm(arm_frd_m, roll_deg):
    # GIVEN a hover whose map height is lam_true x the CAMERA's height (its true lever
    # arm logged by the simulator, the vehicle rolled)
    def build(arm):
        return vslam_hover_log(sim_truth=True, arm_frd_m=arm, roll_rad=math.radians(roll_deg),
                               lam_true=0.66, lam_est=0.65)

    _, log, an = analysis_of(build(arm_frd_m).data())
    # THEN the true scale is lam_true and the error the known one
    assert log.camera_arm_frd_m == pytest.approx(arm_frd_m, abs=1e-7)
    assert an.ekf["true_scale"] == pytest.approx(0.66, rel=2e-5)
    assert an.ekf["scale_error_pct"] == pytest.approx(100 * (1 - 0.65 / 0.66), abs=2e-3)
    assert an.ekf["camera_lever_arm_frd_m"] == pytest.approx(list(arm_frd_m), abs=1e-7)
    # and without the logged arm, the body's height is taken: off by the arm's share
    data = parse_tlog(build(arm_frd_m).data(), WANTED_TYPES)
    no_arm = analyze(extract([r for r in data.records if r.msg.get_type() != "DEBUG_VECT"]))
    assert no_arm.ekf["camera_lever_arm_frd_m"] is None
    assert abs(no_arm.ekf["true_scale"] / 0.66 - 1) > 0.01


def test_the_column_reader_gives_the_record_readers_simulator_truth(tmp_path):
    path = tmp_path / "f.tlog"
    vslam_hover_log(sim_truth=True, arm_frd_m=(0.01, 0.02, -0.03), roll_rad=0.1).write(path)
    from gcs_cli.log_analysis import extract_columns
    from gcs_cli.log_cli import _read
    a = extract(read_tlog(path).records)
    b = extract_columns(_read(path, False))
    assert a.truth_origin == b.truth_origin and a.camera_arm_frd_m == b.camera_arm_frd_m
    np.testing.assert_array_equal(a.truth.v, b.truth.v)
    np.testing.assert_array_equal(a.truth_q.v, b.truth_q.v)
    assert analyze(a).ekf == analyze(b).ekf


def test_without_vslam_status_the_truth_is_not_registered():
    # the same flight without the companion's status (as a mocap flight): the offset stays in
    d = parse_tlog(vslam_hover_log().data(), WANTED_TYPES)
    an = analyze(extract([r for r in d.records if r.msg.get_type() != "NAMED_VALUE_FLOAT"]))
    assert an.frame_offset_m is None
    assert an.hover_rms_m["z"] == pytest.approx(math.sqrt(0.05 ** 2 + 0.003 ** 2 / 2), abs=1e-3)


# -- ODOMETRY (--vision-msg odometry / both) read as the VPE --------------------------------
def _as(mode: str, monkeypatch) -> None:
    """fx.vision_estimate writes ODOMETRY (``odometry``) or VPE and ODOMETRY (``both``)."""
    vpe = fx.vision_estimate

    def emit(b, t_s, stamp_s, pos_m, reset):
        if mode == "both":
            vpe(b, t_s, stamp_s, pos_m, reset)
        fx.vision_odometry(b, t_s, stamp_s, pos_m, reset)

    monkeypatch.setattr(fx, "vision_estimate", emit)


@pytest.mark.parametrize("mode", ["odometry", "both"])
def test_odometry_gives_the_hover_and_vision_figures_of_the_same_vpe(mode, monkeypatch):
    _, _, ref_hover = analysis_of(vslam_hover_log().data())
    _, _, ref_vis = analysis_of(vision_ekf_log(delay_s=0.05)[0].data())
    _as(mode, monkeypatch)
    _, log, hover = analysis_of(vslam_hover_log().data())
    _, _, vis = analysis_of(vision_ekf_log(delay_s=0.05)[0].data())
    assert log.vision is not None
    assert log.vision.source == ("ODOMETRY" if mode == "odometry" else "VISION_POSITION_ESTIMATE")
    # the VSLAM frame's registration and Table I in it, the scale error: as with VPE
    assert hover.frame_offset_m == ref_hover.frame_offset_m
    assert hover.hover_rms_m == ref_hover.hover_rms_m
    assert hover.ekf == ref_hover.ekf
    # rate, gaps, delay, resets: the same (both: each estimate counted once)
    got, want = dict(vis.vision), dict(ref_vis.vision)
    assert got.pop("source") == log.vision.source
    assert want.pop("source") == "VISION_POSITION_ESTIMATE"
    assert got == want
    assert got["count"] == ref_vis.vision["count"] and got["resets"]["count"] == 1


def test_analyze_file_takes_an_odometry_log_as_one_with_vision(tmp_path, monkeypatch, capsys):
    _as("odometry", monkeypatch)
    f = vslam_hover_log().write(tmp_path / "odo.tlog")
    doc = analyze_file(f)
    assert doc["vision"]["present"] and doc["vision"]["source"] == "ODOMETRY"
    assert doc["vision_link"]["source"] == "ODOMETRY"
    assert "VISION_POSITION_ESTIMATE" not in doc["missing_topics"]
    assert main(["log", "analyze", str(f)]) == 0
    assert "(ODOMETRY)" in capsys.readouterr().out


# -- figures ------------------------------------------------------------------------------
def png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", head[16:24])


def labels(fig) -> set[str]:
    return {ln.get_label() for ax in fig.axes for ln in ax.get_lines()}


def test_figures_draw_the_expected_series(tmp_path):
    b, _ = flight(disturbance=damped(15.0, 1, 0.3)[0])
    _, log, an = analysis_of(b.data())
    hov = fig_hover(log, an)
    assert {"position (estimate)", "setpoint"} <= labels(hov)
    assert any(lbl.startswith("x: RMS") for lbl in labels(hov))
    xy = hov.axes[0].get_lines()[0]
    assert len(xy.get_xdata()) == an.hover_samples
    dist = fig_disturbances(log, an)
    assert len(dist.axes) == 1 and {"x", "y", "z"} <= labels(dist)
    step = fig_reference_step(log, an)
    assert {"command", "position (estimate)"} <= labels(step)
    assert fig_scale_ekf(log, an) is None  # no EKF in this log
    _, elog, ean = analysis_of(vslam_hover_log().data())
    ekf = fig_scale_ekf(elog, ean)
    assert {"filter height [m]", "VSLAM height [map units]", "estimated scale",
            "pressure bias [m]", "converged"} <= labels(ekf)
    assert any(lbl.startswith("true scale") for lbl in labels(ekf))
    paths = write_plots(log, an, tmp_path / "figs")
    assert [p.name for p in paths] == ["hover.png", "height.png", "disturbances.png",
                                       "reference_step.png"]
    want = (int(FIGSIZE_IN[0] * DPI), int(FIGSIZE_IN[1] * DPI))
    for p in paths:
        assert p.stat().st_size > 10_000
        assert png_size(p) == want


# -- the command line ---------------------------------------------------------------------
def test_cli_json_output(tmp_path, capsys):
    f = fx.sinusoid_hover().write(tmp_path / "hover.tlog")
    assert main(["log", "analyze", str(f), "--json", "--plots", str(tmp_path / "p")]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["reference"] == "setpoint" and doc["position_source"] == "estimate"
    assert doc["table_i"]["hover_rms_m"]["x"] == pytest.approx(0.05 / math.sqrt(2), abs=2e-6)
    assert doc["read"]["packets_ok"] == 1200 and doc["read"]["packets_skipped"] == 0
    assert doc["plots"] and all(Path(p).is_file() for p in doc["plots"])


def test_cli_progress_bar_when_asked_for(tmp_path, capsys):
    f = fx.sinusoid_hover().write(tmp_path / "hover.tlog")
    assert main(["log", "analyze", str(f), "--json", "--progress"]) == 0
    out, err = capsys.readouterr()
    assert "reading hover.tlog" in err
    assert json.loads(out)["hover_samples"] == 1000


def test_cli_human_output_shows_table_i(tmp_path, capsys):
    f = fx.sinusoid_hover().write(tmp_path / "hover.tlog")
    assert main(["log", "analyze", str(f)]) == 0
    out = capsys.readouterr().out
    assert "Table I" in out and "0.035" in out and "setpoint" in out


@pytest.mark.parametrize("make, msg", [
    (lambda d: d / "missing.tlog", "no such file"),
    (lambda d: d, "is a directory"),
    (lambda d: (d / "junk.tlog", (d / "junk.tlog").write_bytes(bytes(range(256)) * 4))[0],
     "no MAVLink packets found"),
])
def test_cli_user_errors_are_one_line(tmp_path, capsys, make, msg):
    assert main(["log", "analyze", str(make(tmp_path))]) == 1
    err = capsys.readouterr().err
    assert msg in err and err.count("\n") == 1 and "Traceback" not in err


def test_cli_asking_for_truth_that_is_not_logged_is_one_line(tmp_path, capsys):
    f = fx.sinusoid_hover().write(tmp_path / "hover.tlog")
    assert main(["log", "analyze", str(f), "--position", "truth"]) == 1
    err = capsys.readouterr().err
    assert "no ground truth" in err and err.count("\n") == 1


# -- the real thing: a hover_indoor SITL run ----------------------------------------------
@pytest.fixture(scope="session")
def hover_indoor_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("la_hover") / "run"
    r = subprocess.run([sys.executable, "-m", "sitl.launcher", "run", "--scenario",
                        str(REPO / "scenarios" / "hover_indoor.json"), "--vision", "mocap",
                        "--world", "ideal",  # bounded in the ideal world (not the default)
                        "--speed", "0", "--isolated", "--out", str(out)],
                       capture_output=True, text=True, timeout=300, cwd=REPO)
    assert r.returncode == 0, r.stderr
    return json.loads((out / "report.json").read_text()), out


def test_hover_indoor_rms_matches_the_truth_record_to_1mm(hover_indoor_run, tmp_path):
    rep, out = hover_indoor_run
    doc = analyze_file(out / "flight.tlog", tmp_path / "figs")
    assert doc["position_source"] == "truth" and doc["reference"] == "setpoint"
    assert doc["read"]["packets_skipped"] == 0
    assert doc["frame_offset_m"] is None  # mocap: the truth's own frame
    want = expected_hover_rms_m(out, *rep["hover_phase_s"])
    for axis in ("x", "y", "z", "xy"):
        assert doc["hover_rms_m"][axis] == pytest.approx(want[axis], abs=1e-3)
        assert rep["hover_rms_m"][axis] == pytest.approx(want[axis], abs=1e-6)
    ((a, b),) = doc["table_i"]["hover_phase_s"]
    assert (a, b) == pytest.approx(tuple(rep["hover_phase_s"]), abs=0.01)
    assert doc["table_i"]["height_m"] == pytest.approx(1.4, abs=0.05)
    assert doc["disturbances"] == []
    assert doc["vision"]["rate_hz"] > 5.0
    assert {Path(p).name for p in doc["plots"]} >= {"hover.png", "height.png",
                                                     "reference_step.png"}


def test_hover_indoor_tlog_read_by_the_cli(hover_indoor_run, capsys):
    rep, out = hover_indoor_run
    assert main(["log", "analyze", str(out / "flight.tlog"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    want = expected_hover_rms_m(out, *rep["hover_phase_s"])
    assert doc["hover_rms_m"]["xy"] == pytest.approx(want["xy"], abs=1e-3)
    assert doc["takeoffs_s"] and doc["landings_s"] and doc["touchdowns_s"]
    assert read_tlog(out / "flight.tlog").stats.packets_ok == doc["read"]["packets_ok"]


# -- the fast path (columns) against the reference (one pymavlink message per record) -----
def reference_doc(path: Path) -> dict:
    """The analysis as before the columns: read_tlog's records, extract, from_tlog and
    link_from_tlog on them (what analyze_path did)."""
    from gcs_cli.log_cli import READ_TYPES, _airborne_spans
    from gcs_cli.vision_delay import from_tlog
    from gcs_cli.vision_link import link_from_tlog

    data = read_tlog(path, READ_TYPES)
    log = extract(data.records)
    an = analyze(log)
    delay = from_tlog(data.records, log.sysid)
    vz = None if log.velocity is None else (log.velocity.t_s, log.velocity.v[:, 2])
    link = link_from_tlog(data.records, log.sysid, log.compid, vz, _airborne_spans(an, log))
    return {"read": data.stats.as_dict(), **an.as_dict(),
            "vision_delay": None if delay is None else delay.as_dict("shim"),
            "vision_link": link.as_dict(),
            "have": sorted({r.msg.get_type() for r in data.records})}


def assert_fast_path_is_the_reference(path: Path) -> None:
    ref = reference_doc(path)
    doc = analyze_file(path)
    for key, want in ref.items():
        if key == "have":
            continue
        assert doc[key] == want, key
    from gcs_cli.log_cli import READ_TYPES
    from wire.tlog import read_tlog_columns

    assert sorted(read_tlog_columns(path, READ_TYPES).tables) == ref["have"]


@pytest.mark.parametrize("make", [
    lambda: fx.sinusoid_hover(), lambda: vision_ekf_log()[0], lambda: vslam_hover_log(),
    lambda: flight()[0]])
def test_the_fast_path_gives_the_reference_analysis_on_synthetic_logs(make, tmp_path):
    assert_fast_path_is_the_reference(make().write(tmp_path / "f.tlog"))


def test_the_fast_path_gives_the_reference_analysis_on_a_damaged_log(tmp_path):
    data = bytearray(vision_ekf_log()[0].data())
    rng = np.random.default_rng(5)
    for i in rng.integers(0, len(data), 40):
        data[int(i)] ^= 0x5A
    f = tmp_path / "damaged.tlog"
    f.write_bytes(bytes(data[: len(data) - 7]))
    assert_fast_path_is_the_reference(f)


def test_columns_give_pymavlinks_messages_field_for_field(tmp_path):
    from gcs_cli.log_cli import READ_TYPES
    from wire.tlog import read_tlog_columns

    f = vision_ekf_log()[0].write(tmp_path / "v.tlog")
    ref = read_tlog(f, READ_TYPES)
    cols = read_tlog_columns(f, READ_TYPES)
    assert cols.stats.as_dict() == ref.stats.as_dict()
    got = list(cols.records())
    assert len(got) == len(ref.records) == cols.count
    for a, b in zip(ref.records, got, strict=True):
        assert (a.time_usec, a.msg.get_type(), a.msg.get_srcSystem(),
                a.msg.get_srcComponent()) == (b.time_usec, b.msg.get_type(),
                                              b.msg.get_srcSystem(), b.msg.get_srcComponent())
        for name in a.msg.get_fieldnames():
            x, y = getattr(a.msg, name), getattr(b.msg, name)
            assert type(x) is type(y) and repr(x) == repr(y), name  # NaN too


def test_hover_indoor_fast_path_gives_the_reference_analysis(hover_indoor_run):
    _, out = hover_indoor_run
    assert_fast_path_is_the_reference(out / "flight.tlog")
