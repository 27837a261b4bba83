"""The companion's mission protocol (component 197): the pure server, then the daemon's hooks.

GIVEN a MissionServer over a navigator-like store (or a CompanionDaemon on loopback UDP)
WHEN a ground station uploads, downloads and clears local-NED waypoints, sends bad items,
     goes silent, repeats itself, or addresses someone else
THEN the answers follow the INT mission protocol and the navigator holds what was uploaded;
     the daemon answers on the autopilot link and reports reached waypoints.
"""

from __future__ import annotations

import math
import socket

import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.core import FrameOutput
from companion.daemon import CompanionDaemon, build_parser
from companion.mission_server import MAX_RETRIES, RETRY_S, MissionServer, waypoint_of_item
from companion.navigator import Waypoint
from vision.camera import CameraModel, default_calibration_path
from wire.vio import MAV_COMP_ID_VIO

M = mavlink
GCS = (255, 190)
LOCAL = M.MAV_FRAME_LOCAL_NED
WP = M.MAV_CMD_NAV_WAYPOINT
NAN = float("nan")


def as_received(msg, src=GCS):
    """``msg`` packed by ``src`` and parsed back (so it has a sender, as off the wire)."""
    enc = M.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    return M.MAVLink(None).parse_char(msg.pack(enc))


def item(seq, n, e, d, hold=0.0, yaw_deg=NAN, frame=LOCAL, command=WP, target=MAV_COMP_ID_VIO):
    return as_received(M.MAVLink_mission_item_int_message(
        1, target, seq, frame, command, 0, 1, hold, 0.0, 0.0, yaw_deg, int(round(n * 1e4)),
        int(round(e * 1e4)), d, 0))


def count(n, target=MAV_COMP_ID_VIO, mission_type=0, src=GCS):
    return as_received(M.MAVLink_mission_count_message(1, target, n, mission_type), src)


class Store:
    """Stands in for the navigator: the list, and the reason to refuse (if any)."""

    def __init__(self, refuse=""):
        self.waypoints: list[Waypoint] = []
        self.refuse = refuse
        self.calls = 0

    def __call__(self, wps):
        self.calls += 1
        if self.refuse:
            return self.refuse
        self.waypoints = list(wps)
        return ""


@pytest.fixture
def server():
    store = Store()
    return MissionServer(1, MAV_COMP_ID_VIO, lambda: store.waypoints, store), store


def only(msgs, type_):
    assert len(msgs) == 1 and msgs[0].get_type() == type_, msgs
    return msgs[0]


ROUTE = [(1.5, 0.0, -1.4, 0.0, NAN), (1.5, 1.5, -1.4, 2.0, 90.0), (0.0, 1.5, -1.6, 0.5, NAN),
         (0.0, 0.0, -1.4, 0.0, -45.0)]


def upload(srv, route, t_s=0.0):
    req = only(srv.handle(count(len(route)), t_s), "MISSION_REQUEST_INT")
    for seq, wp in enumerate(route):
        assert (req.seq, req.target_system, req.target_component) == (seq, *GCS)
        out = srv.handle(item(seq, *wp), t_s)
        if seq < len(route) - 1:
            req = only(out, "MISSION_REQUEST_INT")
    return only(out, "MISSION_ACK")


def test_upload_stores_local_ned_waypoints_and_download_gives_them_back(server):
    srv, store = server
    ack = upload(srv, ROUTE)
    assert (ack.type, ack.target_system, ack.target_component) == (M.MAV_MISSION_ACCEPTED, *GCS)
    assert [w.pos_ned_m for w in store.waypoints] == [pytest.approx(r[:3]) for r in ROUTE]
    assert [w.hold_s for w in store.waypoints] == [0.0, 2.0, 0.5, 0.0]
    assert math.isnan(store.waypoints[0].yaw_rad)
    assert store.waypoints[1].yaw_rad == pytest.approx(math.pi / 2)
    assert srv.uploads == 1
    # download: the same items, in the INT encoding
    cnt = only(srv.handle(as_received(M.MAVLink_mission_request_list_message(
        1, MAV_COMP_ID_VIO, 0)), 1.0), "MISSION_COUNT")
    assert cnt.count == 4
    for seq, (n, e, d, hold, yaw) in enumerate(ROUTE):
        got = only(srv.handle(as_received(M.MAVLink_mission_request_int_message(
            1, MAV_COMP_ID_VIO, seq, 0)), 1.0), "MISSION_ITEM_INT")
        assert (got.seq, got.frame, got.command, got.x, got.y) == (
            seq, LOCAL, WP, round(n * 1e4), round(e * 1e4))
        assert got.z == pytest.approx(d) and got.param1 == hold
        assert got.param4 == pytest.approx(yaw, nan_ok=True)
    assert srv.handle(as_received(M.MAVLink_mission_ack_message(1, MAV_COMP_ID_VIO, 0, 0)),
                      1.0) == []
    bad = only(srv.handle(as_received(M.MAVLink_mission_request_int_message(
        1, MAV_COMP_ID_VIO, 4, 0)), 1.0), "MISSION_ACK")
    assert bad.type == M.MAV_MISSION_INVALID_SEQUENCE


@pytest.mark.parametrize(("kw", "result"), [
    ({"command": M.MAV_CMD_NAV_LAND}, M.MAV_MISSION_UNSUPPORTED),
    ({"frame": M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}, M.MAV_MISSION_UNSUPPORTED_FRAME),
    ({"hold": -1.0}, M.MAV_MISSION_INVALID_PARAM1),
    ({"hold": 4000.0}, M.MAV_MISSION_INVALID_PARAM1),
    ({"yaw_deg": math.inf}, M.MAV_MISSION_INVALID_PARAM4),
    ({"d": math.nan}, M.MAV_MISSION_INVALID_PARAM7),
    ({"n": 20_000.0}, M.MAV_MISSION_INVALID_PARAM5_X),
])
def test_a_bad_item_ends_the_upload_with_its_reason(server, kw, result):
    srv, store = server
    upload(srv, ROUTE[:1])
    srv.handle(count(2), 0.0)
    srv.handle(item(0, 1.0, 0.0, -1.0), 0.0)
    args = {"n": 1.0, "e": 1.0, "d": -1.0, **kw}
    ack = only(srv.handle(item(1, args.pop("n"), args.pop("e"), args.pop("d"), **args), 0.0),
               "MISSION_ACK")
    assert ack.type == result and not srv.uploading
    assert len(store.waypoints) == 1  # the stored mission is untouched
    assert srv.handle(item(1, 1.0, 1.0, -1.0), 0.1) == []  # no upload any more


@pytest.mark.parametrize(("nan_hold", "yaw"), [(True, NAN), (False, 30.0)])
def test_waypoint_of_item_reads_hold_and_yaw(nan_hold, yaw):
    wp, res = waypoint_of_item(LOCAL, WP, NAN if nan_hold else 3.0, yaw, 1.0, 2.0, -3.0)
    assert res == M.MAV_MISSION_ACCEPTED and wp is not None
    assert wp.pos_ned_m == (1.0, 2.0, -3.0) and wp.hold_s == (0.0 if nan_hold else 3.0)
    assert wp.yaw_rad == pytest.approx(math.radians(yaw), nan_ok=True)


def test_count_limits_types_and_other_targets(server):
    srv, store = server
    assert only(srv.handle(count(501), 0.0), "MISSION_ACK").type == M.MAV_MISSION_NO_SPACE
    fence = only(srv.handle(count(3, mission_type=M.MAV_MISSION_TYPE_FENCE), 0.0),
                 "MISSION_ACK")
    assert (fence.type, fence.mission_type) == (M.MAV_MISSION_UNSUPPORTED,
                                                M.MAV_MISSION_TYPE_FENCE)
    lst = only(srv.handle(as_received(M.MAVLink_mission_request_list_message(
        1, MAV_COMP_ID_VIO, M.MAV_MISSION_TYPE_RALLY)), 0.0), "MISSION_COUNT")
    assert lst.count == 0
    # the autopilot's mission (component 1) and another system's are not ours
    assert srv.handle(count(2, target=1), 0.0) == []
    other = as_received(M.MAVLink_mission_count_message(2, MAV_COMP_ID_VIO, 2, 0))
    assert srv.handle(other, 0.0) == [] and store.calls == 0


def test_out_of_order_and_repeated_items_are_asked_for_again(server):
    srv, store = server
    srv.handle(count(3), 0.0)
    assert only(srv.handle(item(2, 0, 0, -1), 0.0), "MISSION_REQUEST_INT").seq == 0
    assert only(srv.handle(item(0, 1, 0, -1), 0.0), "MISSION_REQUEST_INT").seq == 1
    assert only(srv.handle(item(0, 1, 0, -1), 0.0), "MISSION_REQUEST_INT").seq == 1  # repeat
    srv.handle(item(1, 1, 1, -1), 0.0)
    ack = only(srv.handle(item(2, 0, 1, -1), 0.0), "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_ACCEPTED and len(store.waypoints) == 3
    # our ACK was lost: the station sends the last item again and gets the ACK again
    again = only(srv.handle(item(2, 0, 1, -1), 0.5), "MISSION_ACK")
    assert again.type == M.MAV_MISSION_ACCEPTED and store.calls == 1


def test_silence_is_re_requested_then_the_upload_is_cancelled(server):
    srv, store = server
    srv.handle(count(2), 0.0)
    srv.handle(item(0, 1, 0, -1), 0.0)
    assert srv.update(RETRY_S * 0.5) == []
    t = 0.0
    for _ in range(MAX_RETRIES):
        t += RETRY_S + 1e-3
        assert only(srv.update(t), "MISSION_REQUEST_INT").seq == 1
    t += RETRY_S + 1e-3
    ack = only(srv.update(t), "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_OPERATION_CANCELLED and not srv.uploading
    assert store.waypoints == [] and srv.refused == 1


def test_a_second_station_is_refused_while_one_uploads(server):
    srv, _ = server
    srv.handle(count(2), 0.0)
    busy = only(srv.handle(count(1, src=(254, 191)), 0.0), "MISSION_ACK")
    assert (busy.type, busy.target_system) == (M.MAV_MISSION_DENIED, 254)
    assert srv.uploading


def test_clear_all_and_count_zero_empty_the_navigators_list(server):
    srv, store = server
    upload(srv, ROUTE)
    ack = only(srv.handle(as_received(M.MAVLink_mission_clear_all_message(
        1, MAV_COMP_ID_VIO, 0)), 0.0), "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_ACCEPTED and store.waypoints == []
    upload(srv, ROUTE[:2])
    assert only(srv.handle(count(0), 0.0), "MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    assert store.waypoints == []


def test_the_store_refusing_is_denied():
    store = Store(refuse="busy")
    srv = MissionServer(1, MAV_COMP_ID_VIO, lambda: store.waypoints, store)
    assert upload(srv, ROUTE[:1]).type == M.MAV_MISSION_DENIED
    assert srv.refused == 1 and srv.uploads == 0


# -- the daemon's hooks ------------------------------------------------------------------
@pytest.fixture
def daemon():
    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ap.bind(("127.0.0.1", 0))
    ap.settimeout(5.0)
    args = build_parser().parse_args(["--bind", "127.0.0.1:0", "--autopilot",
                                      f"127.0.0.1:{ap.getsockname()[1]}"])
    d = CompanionDaemon(args, CameraModel.load(default_calibration_path()))
    yield d, ap
    d.close()
    ap.close()


def received(ap, want, limit=50):
    parser = M.MAVLink(None)
    for _ in range(limit):
        for m in parser.parse_buffer(ap.recv(65536)) or []:
            if m.get_type() == want:
                return m
    raise AssertionError(f"no {want}")


def test_daemon_uploads_into_the_navigator_and_reports_reached_waypoints(daemon):
    d, ap = daemon
    d.handle(count(2))
    assert received(ap, "MISSION_REQUEST_INT").seq == 0
    d.handle(item(0, 1.0, 0.0, -1.4, hold=1.0))
    assert received(ap, "MISSION_REQUEST_INT").seq == 1
    d.handle(item(1, 1.0, 1.0, -1.4))
    ack = received(ap, "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_ACCEPTED and ack.get_srcComponent() == MAV_COMP_ID_VIO
    nav = d.core.nav
    assert [w.pos_ned_m for w in nav.waypoints] == [(1.0, 0.0, pytest.approx(-1.4)),
                                                    (1.0, 1.0, pytest.approx(-1.4))]
    # fly it (the navigator alone): the first waypoint reached after its 1 s hold
    nav.hold((0.0, 0.0, -1.4))
    assert d.core.command_start().ok
    for _ in range(11):
        nav.update(0.1, (1.0, 0.0, -1.4))
    assert nav.reached == [0]
    d.send_outputs(_no_output())
    got = received(ap, "MISSION_ITEM_REACHED")
    assert got.seq == 0 and got.get_srcComponent() == MAV_COMP_ID_VIO and nav.reached == []


def _no_output():
    """A frame's output with nothing in it (send_outputs reads neither track nor image)."""
    return FrameOutput(0, None, None, None, False, ())
