"""The documented secure Zenoh ground link (docs/zenoh_security.md), on loopback: the
router of docker/zenoh_secure/router.json5 (TLS, mutual authentication, access control by
certificate name) with certificates made by docker/zenoh_secure/make_certs.sh, and the
companion's and ground station's configs. Only the endpoints and certificate paths are
changed for the test (a free port, the temporary directory).

Allowed: vehicle 1 publishes its telemetry and answers commands; ground stations see it;
an operator runs a command. Denied: vehicle 1 publishing as vehicle 2, a viewer
publishing telemetry or running a command, a client with a certificate of another CA,
a plain TCP client.
"""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import threading
import time
from pathlib import Path

import pytest
import zenoh

from companion.zenoh_link import ZenohTelemetry
from wire import zenoh_keys as keys

ROOT = Path(__file__).resolve().parents[2]
SECURE = ROOT / "docker" / "zenoh_secure"
WAIT_S = 3.0

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None,
                                reason="the openssl command makes the test certificates")


def _free_tcp() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("certs")
    subprocess.run(["sh", str(SECURE / "make_certs.sh"), str(d), "localhost"], check=True,
                   capture_output=True, timeout=60)
    other = tmp_path_factory.mktemp("other_ca")  # a second CA: an intruder's certificates
    subprocess.run(["sh", str(SECURE / "make_certs.sh"), str(other)], check=True,
                   capture_output=True, timeout=60)
    return d, other


def _config(name: str, certs_dir: Path, endpoint: str, cert: str | None = None,
            ca_dir: Path | None = None) -> zenoh.Config:
    """docker/zenoh_secure/NAME.json5 with the endpoint and certificate paths replaced."""
    cfg = zenoh.Config.from_file(str(SECURE / f"{name}.json5"))
    tls = "transport/link/tls/"
    cfg.insert_json5(tls + "root_ca_certificate", json.dumps(str((ca_dir or certs_dir) /
                                                                 "ca.pem")))
    if name == "router":
        cfg.insert_json5("listen/endpoints", json.dumps([endpoint]))
        cfg.insert_json5(tls + "listen_private_key", json.dumps(str(certs_dir / "router.key")))
        cfg.insert_json5(tls + "listen_certificate", json.dumps(str(certs_dir / "router.pem")))
    else:
        cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
        cfg.insert_json5(tls + "connect_private_key", json.dumps(str(certs_dir / f"{cert}.key")))
        cfg.insert_json5(tls + "connect_certificate", json.dumps(str(certs_dir / f"{cert}.pem")))
    return cfg


@pytest.fixture(scope="module")
def link(certs):
    d, other = certs
    port = _free_tcp()
    router = zenoh.open(_config("router", d, f"tls/127.0.0.1:{port}"))
    url = f"tls/localhost:{port}"
    vehicle = ZenohTelemetry(_config("vehicle", d, url, "vehicle-1"), 1)
    operator = zenoh.open(_config("ground", d, url, "gcs-operator"))
    viewer = zenoh.open(_config("ground", d, url, "gcs-viewer"))
    yield {"dir": d, "other": other, "port": port, "url": url, "vehicle": vehicle,
           "operator": operator, "viewer": viewer}
    for s in (vehicle, operator, viewer, router):
        s.close()


class Inbox:
    def __init__(self) -> None:
        self.keys: list[str] = []
        self.cv = threading.Condition()

    def __call__(self, sample) -> None:
        with self.cv:
            self.keys.append(str(sample.key_expr))
            self.cv.notify_all()

    def wait_for(self, key: str, timeout_s: float = WAIT_S) -> bool:
        deadline = time.monotonic() + timeout_s
        with self.cv:
            while key not in self.keys:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.cv.wait(left)
            return True


def _pose(t_usec: int) -> dict:
    return {"pos_ned_m": [1.0, 2.0, -1.5], "vel_ned_mps": [0.0, 0.0, 0.0],
            "frame": "local_ned", "time_usec": t_usec}


def test_vehicle_telemetry_reaches_ground_stations_and_a_spoof_does_not(link):
    op_in, view_in = Inbox(), Inbox()
    subs = [link["operator"].declare_subscriber("fleet/**", op_in),
            link["viewer"].declare_subscriber("fleet/**", view_in)]
    # allowed: the companion's own telemetry key (the real ZenohTelemetry publisher); sent
    # until it arrives (the subscriptions take a moment to reach the vehicle)
    for k in range(40):
        link["vehicle"].publish("pose", _pose(k), force=True)
        if op_in.wait_for("fleet/1/pose", 0.1) and view_in.wait_for("fleet/1/pose", 0.1):
            break
    assert op_in.wait_for("fleet/1/pose") and view_in.wait_for("fleet/1/pose")
    # denied: vehicle 1 writing as vehicle 2; a viewer writing telemetry
    link["viewer"].put("fleet/1/status", b"{}")
    link["vehicle"]._session.put("fleet/2/pose", b"{}")
    link["vehicle"]._session.put("fleet/1/marker", b"{}")  # same session: after the spoof
    assert op_in.wait_for("fleet/1/marker") and view_in.wait_for("fleet/1/marker")
    assert "fleet/2/pose" not in op_in.keys + view_in.keys
    assert "fleet/1/status" not in op_in.keys
    for s in subs:
        s.undeclare()


def test_an_operator_runs_a_command_and_a_viewer_cannot(link):
    calls = []
    link["vehicle"].on_command("vslam", lambda obj: calls.append(obj) or {
        "result": "accepted", "message": "ok"})
    key = keys.command_key(1, "vslam")
    payload = json.dumps({"action": "status"})
    deadline = time.monotonic() + WAIT_S
    got: list = []
    while not got and time.monotonic() < deadline:  # until the queryable is known
        got = [r.ok for r in link["operator"].get(key, payload=payload, timeout=0.5) if r.ok]
    assert got and json.loads(got[0].payload.to_bytes())["result"] == "accepted"
    assert len(calls) == 1
    got = [r.ok for r in link["viewer"].get(key, payload=payload, timeout=1.0) if r.ok]
    assert got == [] and len(calls) == 1  # denied at the router: the handler never ran


def test_a_certificate_of_another_ca_is_refused(link):
    bad = _config("ground", link["other"], link["url"], "gcs-operator", ca_dir=link["dir"])
    try:
        s = zenoh.open(bad)
    except zenoh.ZError:
        return  # refused at the TLS handshake: the open fails
    inbox = Inbox()
    s.declare_subscriber("fleet/**", inbox)
    link["vehicle"].publish("pose", _pose(5), force=True)
    assert not inbox.wait_for("fleet/1/pose", 1.0)
    s.close()


def test_a_plain_tcp_client_gets_nothing(link):
    cfg = keys.zenoh_config(mode="client", connect=[f"tcp/127.0.0.1:{link['port']}"])
    try:
        s = zenoh.open(cfg)
    except zenoh.ZError:
        return
    inbox = Inbox()
    s.declare_subscriber("fleet/**", inbox)
    link["vehicle"].publish("pose", _pose(6), force=True)
    assert not inbox.wait_for("fleet/1/pose", 1.0)
    s.close()
