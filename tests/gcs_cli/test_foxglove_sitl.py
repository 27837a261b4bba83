"""`gcs foxglove` against a real camera SITL, read by a Foxglove WebSocket client.

GIVEN `sitl up --vision camera --isolated --speed 0` (the sim renders the downward camera, the
     autopilot flies, the companion tracks in frame lockstep and puts its Zenoh fleet keys),
     `gcs foxglove` connected to the companion's and the sim's Zenoh endpoints (camera
     ``down`` at 2 images/s, 160 px wide), and the minimal Foxglove WebSocket client of
     tests/gcs_cli/test_foxglove_live.py (subprotocol ``foxglove.sdk.v1``) subscribed to the
     vehicle's channels as they are advertised
WHEN gcs flies the vehicle up to 1.4 m and starts the VSLAM, and it hovers on vision
     (tests/gcs_cli/test_camera_flow.py's steps, which check the flight itself)
THEN the channels carry Foxglove's schema names, and the decoded messages match the
     vehicle's own telemetry:
     - ``/vehicle/1/state`` (the Zenoh pose at its ``time_usec``) is within 5 cm of the
       autopilot's LOCAL_POSITION_NED in the tlog at that time, and every
       ``/vehicle/1/pose`` (PoseInFrame) holds one of those positions exactly;
     - ``/vehicle/1/ekf``'s scale is within 2 % of the scale `gcs vslam status` reads over
       MAVLink (NAMED_VALUE_FLOAT EKF_SCALE) at about the same time;
     - ``/vehicle/1/scene`` holds the VSLAM map once it is initialised: at least 50 map points
       (at most the key's 500), their median on the ground (NED down within 0.3 m of the
       take-off point's) and around the vehicle (median horizontal distance under 5 m), and
       keyframe arrows at flying height;
     - ``/vehicle/1/vision/pose`` within 0.15 m of the pose, ``/vehicle/1/setpoint`` at the
       hover height within 0.3 m;
     - ``/vehicle/1/camera/image`` a 160 px wide JPEG of the textured ground.
Two vehicles: tests/sitl/test_fleet.py serves a 2-vehicle camera fleet (`sitl up --vehicles 2`)
through its Zenoh router, and test_foxglove_live.py two Zenoh publishers.
"""

from __future__ import annotations

import json
import queue
import re
import struct
import subprocess
import sys
import threading
import time
from collections import deque

import cv2
import numpy as np
import pytest

from tests.gcs_cli import test_camera_flow as cf
from tests.gcs_cli import test_foxglove_proto as pb
from tests.gcs_cli.test_foxglove_live import ROOT, WsClient, free_tcp
from wire import zenoh_keys as keys

SIM_ZENOH = re.compile(r"sim camera \(sim/camera/down/frame\): tcp/127\.0\.0\.1:(\d+)")
WANTED = {
    "/vehicle/1/pose": "foxglove.PoseInFrame", "/vehicle/1/tf": "foxglove.FrameTransforms",
    "/vehicle/1/state": "monoflight.State", "/vehicle/1/ekf": "monoflight.ScaleEkf",
    "/vehicle/1/vslam": "monoflight.Vslam", "/vehicle/1/scene": "foxglove.SceneUpdate",
    "/vehicle/1/setpoint": "foxglove.PoseInFrame",
    "/vehicle/1/vision/pose": "foxglove.PoseInFrame",
    "/vehicle/1/innovations": "monoflight.Innovations",
    "/vehicle/1/camera/image": "foxglove.CompressedImage",
}
IMAGE_W = 160
UNKNOWN = re.compile(r"Unknown channel ID: (\d+)")  # the SDK server's refusal (status)


class Reader(threading.Thread):
    """Reads the server: records every advertised channel, subscribes to the WANTED ones as
    they appear (again when one is advertised anew under another id), and keeps the last
    messages of each (payload, arrival order)."""

    def __init__(self, ws: WsClient) -> None:
        super().__init__(daemon=True, name="foxglove reader")
        self.ws = ws
        self.lock = threading.Lock()
        self.channels: dict[str, dict] = {}
        self.subs: dict[int, str] = {}  # subscription id -> topic
        self.subscribed: dict[str, int] = {}  # topic -> the channel id subscribed to
        self.history: list[tuple[str, object]] = []  # (advertise | unadvertise, topic / id)
        self.resubscribe: set[str] = set()  # topics to subscribe to again (see wait_for)
        self.subscribed_at: dict[str, float] = {}  # topic -> when [s, monotonic]
        self.got: dict[str, deque[tuple[int, bytes]]] = {t: deque(maxlen=400) for t in WANTED}
        self.seq = 0
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            while True:
                op, data = self.ws.recv()
                if self.resubscribe:
                    self._resubscribe()
                if op == 1:
                    msg = json.loads(data)
                    if msg["op"] == "advertise":
                        self._advertised(msg["channels"])
                    elif msg["op"] == "status" and UNKNOWN.fullmatch(msg.get("message", "")):
                        with self.lock:  # the race of _resubscribe: subscribe again
                            cid = int(UNKNOWN.fullmatch(msg["message"]).group(1))
                            self.resubscribe |= {t for t, c in self.subscribed.items()
                                                 if c == cid}
                    elif msg["op"] == "unadvertise":
                        with self.lock:
                            self.history += [("unadvertise", c) for c in msg["channelIds"]]
                elif op == 2 and data[0] == 0x01:  # messageData: sub id, log time, payload
                    sub_id = struct.unpack_from("<I", data, 1)[0]
                    with self.lock:
                        self.seq += 1
                        self.got[self.subs[sub_id]].append((self.seq, data[13:]))
        except (ConnectionError, OSError) as exc:
            self.error = exc

    def _subscription(self, topic: str, channel_id: int) -> dict:
        sid = len(self.subs) + 1
        self.subs[sid] = topic
        self.subscribed[topic] = channel_id
        self.subscribed_at[topic] = time.monotonic()
        return {"id": sid, "channelId": channel_id}

    def _advertised(self, channels: list[dict]) -> None:
        new = []
        with self.lock:
            for c in channels:
                self.channels[c["topic"]] = c
                self.history.append(("advertise", (c["topic"], c["id"])))
                if c["topic"] in WANTED and self.subscribed.get(c["topic"]) != c["id"]:
                    new.append(self._subscription(c["topic"], c["id"]))
        if new:
            self.ws.send(json.dumps({"op": "subscribe", "subscriptions": new}).encode())

    def _resubscribe(self) -> None:
        """Subscribe again (a new subscription id) to topics the server refused or that got
        nothing. The SDK's server (0.30) can advertise a channel created while a client
        connects before its own table of that client's channels has it: a subscription
        sent at once is refused with the status "Unknown channel ID: N" and that channel
        then sends nothing (seen for the camera image, the last channel to appear; the
        same subscription a moment later works)."""
        with self.lock:
            topics, self.resubscribe = self.resubscribe, set()
            subs = [self._subscription(t, self.subscribed[t]) for t in topics]
            self.history += [("resubscribe", t) for t in topics]
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}).encode())

    def messages(self, topic: str, after: int = 0) -> list[tuple[int, bytes]]:
        with self.lock:
            return [m for m in self.got[topic] if m[0] > after]


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """A camera SITL flown to a hover on vision, with `gcs foxglove` and a client on it."""
    fl = cf.Flight(tmp_path_factory)
    fl.start()
    err = (fl.out / "sitl_up.err").read_text()
    m = SIM_ZENOH.search(err)
    assert m, f"sitl up printed no sim camera endpoint: {err}"
    port = free_tcp()
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs_cli", "foxglove", "--port", str(port),
         "--zenoh-connect", f"tcp/127.0.0.1:{fl.zenoh}",
         "--zenoh-connect", f"tcp/127.0.0.1:{m.group(1)}", "--camera", "down",
         "--image-rate-hz", "2", "--image-width", str(IMAGE_W)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(ln) for ln in proc.stdout], daemon=True).start()
    ws = None
    try:
        first = lines.get(timeout=60)
        assert f"serving ws://127.0.0.1:{port}" in first, first
        ws = WsClient("127.0.0.1", port, "foxglove.websocket.v1, foxglove.sdk.v1",
                      timeout_s=None)
        reader = Reader(ws)
        reader.start()
        cf.ensure(fl, "vision")  # take-off, VSLAM init, hovering on vision (checked there)
        yield fl, reader
    finally:
        if ws is not None:
            ws.close()
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
        fl.stop()


RESUBSCRIBE_S = 10.0  # a subscribed channel silent this long is subscribed to again


def wait_for(cond, timeout_s: float, what: str, reader: Reader):
    """Poll ``cond()`` (cheap: the reader's buffers) until it returns a true value; asks the
    reader to subscribe again to a wanted channel that has had no message for
    RESUBSCRIBE_S since it subscribed (see :meth:`Reader._resubscribe`)."""
    deadline = time.monotonic() + timeout_s
    while True:
        got = cond()
        if got:
            return got
        now = time.monotonic()
        with reader.lock:
            reader.resubscribe |= {t for t, at in reader.subscribed_at.items()
                                   if not reader.got[t] and now - at > RESUBSCRIBE_S}
        if reader.error is not None or time.monotonic() > deadline:
            with reader.lock:
                counts = {t: len(q) for t, q in reader.got.items()}
            pytest.fail(f"{what} not within {timeout_s:g} s (reader: {reader.error!r}; "
                        f"messages so far: {counts}; channels: {reader.history})")
        time.sleep(0.2)


def test_channels_are_advertised_with_foxglove_schema_names(served):
    _, reader = served
    wait_for(lambda: set(WANTED) <= set(reader.channels), 60, "every channel", reader)
    for topic, schema in WANTED.items():
        assert reader.channels[topic]["schemaName"] == schema, topic


def test_pose_matches_the_autopilots_local_position(served):
    fl, reader = served
    since = reader.seq
    states = wait_for(lambda: len(reader.messages("/vehicle/1/state", since)) >= 10 and
                      reader.messages("/vehicle/1/state", since), 120, "10 state messages",
                      reader)
    poses = wait_for(lambda: reader.messages("/vehicle/1/pose", since), 60, "poses", reader)
    vals = [json.loads(d) for _, d in states]
    t_last = max(v["time_usec"] for v in vals) * 1e-6
    fl.tail.advance(0.0)
    deadline = time.monotonic() + 60
    while fl.tail.now_s < t_last + 0.2:  # the tlog is written behind the telemetry
        assert time.monotonic() < deadline, "the tlog did not reach the telemetry's time"
        fl.tail.advance(0.2)
    est = np.array(fl.tail.est)
    for v in vals:
        t = v["time_usec"] * 1e-6
        i = int(np.searchsorted(est[:, 0], t, side="right")) - 1  # the LPN at or before t
        assert i >= 0 and t - est[i, 0] < 0.1, f"no LOCAL_POSITION_NED within 0.1 s of {t}"
        d = np.linalg.norm(np.array(v["pos_ned_m"]) - est[i, 1:4])
        assert d < 0.05, f"state {v['pos_ned_m']} vs LOCAL_POSITION_NED {est[i, 1:4]}: {d} m"
    with reader.lock:
        known = {tuple(json.loads(d)["pos_ned_m"]) for _, d in reader.got["/vehicle/1/state"]}
    for _, d in poses:
        p = pb.pose_in_frame(d)
        assert p["frame_id"] == "vehicle/1/ned"
        assert p["position"] in known  # the same Zenoh pose payload as a state message


def test_scale_matches_the_mavlink_scale(served):
    fl, reader = served
    since = reader.seq
    ekf = wait_for(lambda: reader.messages("/vehicle/1/ekf", since), 60, "an ekf message",
                   reader)
    scale_zenoh = json.loads(ekf[-1][1])["scale"]
    scale_mav = cf.ok(fl, "vslam", "status")["scale"]
    assert scale_zenoh > 0 and scale_mav > 0
    assert abs(scale_zenoh - scale_mav) / scale_mav < 0.02, (scale_zenoh, scale_mav)


def _map_scene(reader: Reader, since: int):
    for _, d in reversed(reader.messages("/vehicle/1/scene", since)):
        ents = {e["id"]: e for e in pb.scene_entities(d)}
        if "map_points" in ents and len(ents["map_points"]["cubes"]) >= 50:
            return ents
    return None


def test_scene_holds_the_vslam_map_on_the_ground(served):
    fl, reader = served
    since = reader.seq
    ents = wait_for(lambda: _map_scene(reader, since), 60, "a map of 50 points", reader)
    pts = np.array(ents["map_points"]["cubes"])
    assert 50 <= len(pts) <= keys.MAP_POINTS_MAX
    assert ents["map_points"]["frame_id"] == "vehicle/1/ned"
    ground_d = fl.tail.est[0][3]  # LOCAL_POSITION_NED down on the ground before take-off
    assert abs(float(np.median(pts[:, 2])) - ground_d) < 0.3, np.median(pts[:, 2])
    here = np.array(json.loads(reader.messages("/vehicle/1/state")[-1][1])["pos_ned_m"])
    assert float(np.median(np.hypot(*(pts[:, :2] - here[:2]).T))) < 5.0
    kf = [a["position"] for a in ents["keyframes"]["arrows"]]
    assert len(kf) >= 2
    # at flying height: the hover's, and the init climb's second view above it
    assert all(-cf.HOVER_M - cf.INIT_CLIMB_M - 0.3 < p[2] < -0.5 for p in kf), kf


def test_vision_pose_and_setpoint_are_where_the_vehicle_hovers(served):
    _, reader = served
    since = reader.seq
    vis = wait_for(lambda: reader.messages("/vehicle/1/vision/pose", since), 60,
                   "a vision pose", reader)
    sp = wait_for(lambda: reader.messages("/vehicle/1/setpoint", since), 60, "a setpoint",
                  reader)
    here = np.array(json.loads(reader.messages("/vehicle/1/state")[-1][1])["pos_ned_m"])
    v = np.array(pb.pose_in_frame(vis[-1][1])["position"])
    assert np.linalg.norm(v - here) < 0.15, (v, here)
    s = pb.pose_in_frame(sp[-1][1])["position"]
    assert abs(s[2] + cf.HOVER_M) < 0.3, s


def test_camera_image_is_a_jpeg_of_the_ground(served):
    _, reader = served
    imgs = wait_for(lambda: reader.messages("/vehicle/1/camera/image"), 60, "an image", reader)
    img = pb.compressed_image(imgs[-1][1])
    assert img["format"] == "jpeg" and img["frame_id"] == "vehicle/1/camera"
    pix = cv2.imdecode(np.frombuffer(img["data"], np.uint8), cv2.IMREAD_GRAYSCALE)
    assert pix is not None and pix.shape[1] == IMAGE_W
    assert float(pix.std()) > 5.0  # texture, not a blank frame
