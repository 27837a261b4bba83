"""Every Zenoh key the sim publishes, and its payload (the one place that names them).

``sim/camera/<name>/frame``
    One camera frame per sample. Payload: :meth:`sim.camera.CameraFrame.encode`:
    a 24-byte little-endian header ``struct "<4sHHQII"`` = (b"MFCF", version 1,
    pixel format 0 = mono8, exposure time [us, sim clock, middle of the exposure],
    width, height), then width x height bytes, row-major, top row first.
"""

from __future__ import annotations

import json

import zenoh

CAMERA_FRAME = "sim/camera/{name}/frame"


def camera_frame_key(name: str = "down") -> str:
    """Zenoh key of camera ``name``'s frames."""
    return CAMERA_FRAME.format(name=name)


def zenoh_config(listen: list[str] | None = None, connect: list[str] | None = None
                 ) -> zenoh.Config:
    """Peer-mode Zenoh configuration with multicast scouting off (explicit endpoints only,
    e.g. ``tcp/127.0.0.1:7447``), so nothing leaves the endpoints it is given."""
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps("peer"))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        cfg.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        cfg.insert_json5("connect/endpoints", json.dumps(connect))
    return cfg
