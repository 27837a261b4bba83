"""``gcs dashboard``: the model (rates, stale marking, vehicles, liveliness) without Zenoh,
and ``gcs dashboard --once --json`` against a companion telemetry publisher on loopback."""

from __future__ import annotations

import json
import math
import socket
import threading
import time

import pytest
from rich.console import Console

from companion.zenoh_link import ZenohTelemetry
from gcs_cli.cli import main
from gcs_cli.dashboard import DashboardModel, render
from wire import zenoh_keys as keys


def payload(topic: str, sysid: int = 1, t_s: float = 0.0, **changes) -> dict:
    tu = int(round(t_s * 1e6))
    base = {
        "pose": {"pos_ned_m": [1.0, 2.0, -1.5], "vel_ned_mps": [0.0, 0.0, 0.0],
                 "frame": "local_ned"},
        "attitude": {"q_wxyz": [1.0, 0.0, 0.0, 0.0], "roll_rad": 0.1, "pitch_rad": -0.2,
                     "yaw_rad": math.pi / 2},
        "status": {"mode": "POSCTL", "armed": True, "landed_state": "in_air"},
        "battery": {"voltage_v": 12.3, "remaining_pct": 80.0},
        "vslam": {"state": "tracking", "quality": "good", "features": 150, "keyframes": 7,
                  "map_points": 800, "rate_hz": 20.0, "resets": 1},
        "ekf": {"scale": 0.98, "scale_var": 2e-4, "bias_m": 0.1, "bias_var": 0.01,
                "height_m": 1.5, "converged": True},
    }[topic]
    return {"schema": 1, "key": f"fleet/{sysid}/{topic}", "time_usec": tu, **base, **changes}


def feed(model, topic, rate_hz, t0_s, t1_s, sysid=1):
    """Arrivals of ``topic`` at ``rate_hz`` from t0_s to t1_s (inclusive)."""
    n = int(round((t1_s - t0_s) * rate_hz))
    for i in range(n + 1):
        t = t0_s + i / rate_hz
        assert model.update(t, f"fleet/{sysid}/{topic}", payload(topic, sysid, t))


# --------------------------------------------------------------------------- model


@pytest.mark.parametrize("topic, rate_hz", [
    ("pose", 10.0), ("attitude", 50.0), ("status", 2.0), ("battery", 1.0), ("ekf", 4.0)])
def test_rates_are_measured_from_arrivals(topic, rate_hz):
    m = DashboardModel()
    feed(m, topic, rate_hz, 0.0, 4.0)
    v = m.snapshot(4.0)["vehicles"][0]
    assert v[topic]["rate_hz"] == pytest.approx(rate_hz, rel=1e-6)
    assert v[topic]["count"] == int(round(4.0 * rate_hz)) + 1
    assert v[topic]["expected_period_s"] == pytest.approx(1.0 / rate_hz, abs=1e-4)


def test_the_vslam_frame_rate_is_kept_beside_the_keys_arrival_rate():
    # the vslam payload's own rate_hz (frames tracked per second, 20 here) arrives at 4 Hz
    m = DashboardModel()
    feed(m, "vslam", 4.0, 0.0, 4.0)
    vs = m.snapshot(4.0)["vehicles"][0]["vslam"]
    assert vs["rate_hz"] == pytest.approx(4.0) and vs["vslam_rate_hz"] == 20.0


def test_the_rate_follows_a_change_within_the_window():
    m = DashboardModel(rate_window_s=5.0)
    feed(m, "pose", 10.0, 0.0, 10.0)
    feed(m, "pose", 2.0, 10.5, 20.0)
    assert m.snapshot(20.0)["vehicles"][0]["pose"]["rate_hz"] == pytest.approx(2.0)


@pytest.mark.parametrize("topic, rate_hz, age_s, stale", [
    ("pose", 10.0, 0.25, False),    # 3 periods = 0.3 s
    ("pose", 10.0, 0.35, True),
    ("status", 2.0, 1.4, False),    # 3 periods = 1.5 s
    ("status", 2.0, 1.6, True),
    ("battery", 1.0, 1.9, False),   # 3 periods = 3 s, but 2 s at most
    ("battery", 1.0, 2.1, True),
])
def test_a_topic_is_stale_after_three_periods_or_two_seconds(topic, rate_hz, age_s, stale):
    m = DashboardModel()
    feed(m, topic, rate_hz, 0.0, 3.0)
    v = m.snapshot(3.0 + age_s)["vehicles"][0]
    assert v[topic]["stale"] is stale
    assert v[topic]["age_s"] == pytest.approx(age_s, abs=1e-3)
    assert v["stale"] is stale  # its only topic


def test_a_single_sample_is_stale_after_two_seconds():
    m = DashboardModel()
    m.update(0.0, "fleet/1/ekf", payload("ekf"))
    assert m.snapshot(1.9)["vehicles"][0]["ekf"]["stale"] is False
    assert m.snapshot(2.1)["vehicles"][0]["ekf"]["stale"] is True
    assert m.snapshot(2.1)["vehicles"][0]["ekf"]["rate_hz"] == 0.0


def test_vehicle_is_stale_only_when_every_topic_is():
    m = DashboardModel()
    feed(m, "pose", 10.0, 0.0, 1.0)
    feed(m, "status", 2.0, 0.0, 3.0)
    v = m.snapshot(3.2)["vehicles"][0]
    assert v["pose"]["stale"] and not v["status"]["stale"] and not v["stale"]


def test_several_vehicles_are_kept_apart_and_sorted():
    m = DashboardModel()
    m.update(0.0, "fleet/7/status", payload("status", 7, mode="AUTO.LOITER", armed=False))
    m.update(0.0, "fleet/2/status", payload("status", 2, mode="OFFBOARD"))
    m.update(0.1, "fleet/2/pose", payload("pose", 2, 0.1, pos_ned_m=[5.0, 6.0, -2.0]))
    snap = m.snapshot(0.2)
    assert [v["sysid"] for v in snap["vehicles"]] == [2, 7]
    v2, v7 = snap["vehicles"]
    assert v2["status"]["mode"] == "OFFBOARD" and v2["pose"]["pos_ned_m"] == [5.0, 6.0, -2.0]
    assert v7["status"]["mode"] == "AUTO.LOITER" and v7["status"]["armed"] is False
    assert v7["pose"] is None
    assert v2["time_usec"] == 100_000


def test_liveliness_appearance_and_loss():
    m = DashboardModel()
    m.liveliness(0.0, "fleet/4/alive", True)
    v = m.snapshot(0.0)["vehicles"][0]
    assert (v["sysid"], v["alive"], v["pose"]) == (4, True, None)  # seen by its token alone
    m.update(0.1, "fleet/4/pose", payload("pose", 4, 0.1))
    m.liveliness(0.5, "fleet/4/alive", False)
    v = m.snapshot(0.6)["vehicles"][0]
    assert v["alive"] is False and v["pose"]["pos_ned_m"] == [1.0, 2.0, -1.5]  # kept, lost
    m.update(0.1, "fleet/5/pose", payload("pose", 5, 0.1))
    assert m.snapshot(0.6)["vehicles"][1]["alive"] is None  # data but no token seen


@pytest.mark.parametrize("key, obj, counter", [
    ("fleet/1/pose", payload("pose", pos_ned_m=[1.0]), "malformed"),
    ("fleet/1/pose", payload("status"), "malformed"),     # a status on the pose key
    ("fleet/2/pose", payload("pose", 1), "malformed"),    # another vehicle's key inside
    ("fleet/1/cmd/vslam", {"action": "init"}, "ignored"),
    ("fleet/1/gps", {"x": 1}, "ignored"),
    ("other/1/pose", payload("pose"), "ignored"),
])
def test_bad_or_foreign_payloads_are_counted_and_change_nothing(key, obj, counter):
    m = DashboardModel()
    assert m.update(0.0, key, obj) is False
    snap = m.snapshot(0.0)
    assert snap["vehicles"] == [] and snap[counter] == 1
    if counter == "malformed":
        assert key in snap["last_error"]


def test_non_json_bytes_are_malformed():
    m = DashboardModel()
    assert m.update_raw(0.0, "fleet/1/pose", b"\x00garbage") is False
    assert m.snapshot(0.0)["malformed"] == 1
    assert m.update_raw(0.0, "fleet/1/pose", keys.encode_payload(payload("pose")))


def test_a_queried_value_is_not_an_arrival_and_an_old_one_does_not_refresh_the_age():
    m = DashboardModel()
    m.update(0.0, "fleet/1/pose", payload("pose", t_s=5.0), live=False)
    v = m.snapshot(0.0)["vehicles"][0]["pose"]
    assert v["count"] == 0 and v["rate_hz"] == 0.0
    m.update(1.0, "fleet/1/pose", payload("pose", t_s=5.0), live=False)   # same value again
    assert m.snapshot(1.5)["vehicles"][0]["pose"]["age_s"] == pytest.approx(1.5)
    m.update(1.6, "fleet/1/pose", payload("pose", t_s=6.0), live=False)   # newer
    assert m.snapshot(1.6)["vehicles"][0]["pose"]["age_s"] == 0.0


def test_attitude_in_degrees_from_euler_or_from_the_quaternion():
    m = DashboardModel()
    m.update(0.0, "fleet/1/attitude", payload("attitude"))
    a = m.snapshot(0.0)["vehicles"][0]["attitude"]
    assert (a["roll_deg"], a["pitch_deg"], a["yaw_deg"]) == (5.73, -11.46, 90.0)
    c, s = math.cos(math.radians(30) / 2), math.sin(math.radians(30) / 2)  # yaw 30 deg
    m.update(0.1, "fleet/1/attitude", payload("attitude", q_wxyz=[c, 0.0, 0.0, s],
                                              roll_rad=None, pitch_rad=None, yaw_rad=None))
    a = m.snapshot(0.1)["vehicles"][0]["attitude"]
    assert (a["roll_deg"], a["pitch_deg"], a["yaw_deg"]) == (0.0, 0.0, 30.0)


def test_render_shows_values_and_marks_stale_and_lost():
    m = DashboardModel()
    for topic in keys.TELEMETRY_TOPICS:
        feed(m, topic, 10.0, 0.0, 1.0)
    m.liveliness(0.0, "fleet/1/alive", True)
    console = Console(record=True, width=250)
    console.print(render(m.snapshot(1.05)))
    text = console.export_text()
    assert "POSCTL" in text and "ARMED" in text and "tracking good" in text
    assert "1.00 2.00 -1.50" in text and "0.980" in text and "10.0" in text
    assert "stale" not in text and "alive" in text
    assert "pos N/E/D [m]" in text and "att R/P/Y [deg]" in text and "rate [Hz]" in text
    m.liveliness(2.0, "fleet/1/alive", False)
    console = Console(record=True, width=250)
    console.print(render(m.snapshot(2.0)))
    text = console.export_text()
    assert "(stale)" in text and "LOST" in text


# ---------------------------------------------------------------------- end to end


def free_tcp():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def companion_link():
    """A companion telemetry publisher streaming at real time until the test ends."""
    port = free_tcp()
    tel = ZenohTelemetry(keys.zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]), 1,
                         {"pose": 20.0, "attitude": 20.0})
    stop = threading.Event()

    def stream():
        t0 = time.monotonic()
        while not stop.is_set():
            t = time.monotonic() - t0
            for topic in keys.TELEMETRY_TOPICS:
                p = payload(topic, 1, t)
                del p["schema"], p["key"]
                if topic == "pose":
                    p["pos_ned_m"] = [3.0, -4.0, -2.5]
                tel.publish(topic, p)
            stop.wait(0.01)

    th = threading.Thread(target=stream, daemon=True)
    th.start()
    yield port, tel
    stop.set()
    th.join(5)
    tel.close()


def test_gcs_dashboard_once_json_lists_the_vehicle_with_live_values(companion_link, capsys):
    port, tel = companion_link
    rc = main(["dashboard", "--once", "--json", "--wait", "2.5",
               "--zenoh-connect", f"tcp/127.0.0.1:{port}"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    snap = json.loads(out)
    assert [v["sysid"] for v in snap["vehicles"]] == [1]
    v = snap["vehicles"][0]
    assert v["alive"] is True and v["stale"] is False
    assert v["status"]["mode"] == "POSCTL" and v["status"]["armed"] is True
    assert v["pose"]["pos_ned_m"] == [3.0, -4.0, -2.5]
    assert v["attitude"]["yaw_deg"] == 90.0
    assert v["battery"]["voltage_v"] == 12.3
    assert v["vslam"]["quality"] == "good" and v["vslam"]["features"] == 150
    assert v["ekf"]["scale"] == 0.98 and v["ekf"]["scale_var"] == 2e-4
    for topic in keys.TELEMETRY_TOPICS:
        assert v[topic]["count"] >= 2 and not v[topic]["stale"], topic
    # rates measured from arrivals in the window (the publisher runs on the wall clock)
    assert 10.0 < v["pose"]["rate_hz"] < 30.0
    assert 0.5 < v["battery"]["rate_hz"] < 1.5
    assert snap["malformed"] == 0 and snap["window_s"] >= 2.5


def test_gcs_dashboard_top_level_json_flag_works_too(companion_link, capsys):
    port, _ = companion_link
    rc = main(["--json", "dashboard", "--once", "--wait", "0.3",
               "--zenoh-connect", f"tcp/127.0.0.1:{port}"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert json.loads(out)["vehicles"][0]["sysid"] == 1


def test_gcs_dashboard_once_table_and_live_view(companion_link, capsys):
    port, _ = companion_link
    rc = main(["dashboard", "--once", "--wait", "0.3",
               "--zenoh-connect", f"tcp/127.0.0.1:{port}"])
    out, _ = capsys.readouterr()
    assert rc == 0 and "POSCTL" in out and "3.00 -4.00 -2.50" in out
    rc = main(["dashboard", "--duration", "0.6", "--refresh-hz", "10",
               "--zenoh-connect", f"tcp/127.0.0.1:{port}"])
    out, _ = capsys.readouterr()
    assert rc == 0 and "POSCTL" in out and "fleet" in out


def test_gcs_dashboard_once_without_a_vehicle_exits_non_zero(capsys):
    port = free_tcp()
    import zenoh
    empty = zenoh.open(keys.zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]))
    try:
        rc = main(["dashboard", "--once", "--json", "--wait", "0.3",
                   "--zenoh-connect", f"tcp/127.0.0.1:{port}"])
    finally:
        empty.close()
    out, err = capsys.readouterr()
    assert rc == 1
    assert err.strip() == "gcs: no vehicle seen on Zenoh (fleet/*/**) within 0.3 s"
    assert json.loads(out)["vehicles"] == []


@pytest.mark.parametrize("argv, words, rc", [
    (["--zenoh-connect", "127.0.0.1:7447"], "gcs: zenoh connect endpoint", 2),
    (["--zenoh-mode", "client", "--zenoh-connect", "tcp/127.0.0.1:{port}"],
     "gcs: cannot open a Zenoh session: Unable to connect", 1),
])
def test_gcs_dashboard_zenoh_errors_are_one_clear_line(argv, words, rc, capsys):
    port = free_tcp()
    argv = [a.format(port=port) for a in argv]
    assert main(["dashboard", "--once", "--wait", "0.1", *argv]) == rc
    err = capsys.readouterr().err
    assert err.startswith(words) and err.count("\n") == 1 and "Traceback" not in err
    assert ".rs:" not in err
