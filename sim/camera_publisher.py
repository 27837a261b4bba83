"""The sim's camera on Zenoh: render at sim times, publish :class:`CameraFrame` payloads.

A shell around the pure :class:`sim.camera.CameraRenderer`: ``due(time_usec)`` says when
a frame is to be taken (``rate_hz`` on the sim clock), ``capture(truth)`` renders it from
the true pose and publishes it on :func:`wire.zenoh_keys.camera_frame_key`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import zenoh

from sim.camera import CameraFrame, CameraRenderer
from sim.plant import Truth
from sim.world import PoorRegion, WorldConfig, make_world
from vision.camera import CameraModel
from wire.zenoh_keys import camera_frame_key, zenoh_config

#: a camera lower than this over the ground [m] sees nothing: its lens is on the ground
LENS_ON_GROUND_M = 0.01


def frame_image(renderer: CameraRenderer, truth: Truth) -> np.ndarray:
    """The (H, W) uint8 frame seen from ``truth``; black when the camera is within
    ``LENS_ON_GROUND_M`` of the ground or under it (a hard landing, a bounce): the renderer
    refuses such poses, and the sim must not stop for one."""
    if -truth.pos_ned_m[2] < LENS_ON_GROUND_M:
        return np.zeros(renderer.shape, np.uint8)
    return renderer.render(np.asarray(truth.pos_ned_m), np.asarray(truth.q_wxyz))


class CameraPublisher:
    """Renders and publishes one camera (see module docstring)."""

    def __init__(self, calib_path: str | Path, world_kind: str, seed: int, rate_hz: float,
                 listen: list[str] | None = None, connect: list[str] | None = None,
                 name: str = "down", poor_regions: tuple[PoorRegion, ...] = ()) -> None:
        calib = CameraModel.load(calib_path)
        world = make_world(WorldConfig(kind=world_kind, seed=seed, poor_regions=poor_regions))
        self.renderer = CameraRenderer(calib, world, seed=seed + 1)
        self.period_usec = int(round(1e6 / rate_hz))
        self.next_usec = 0
        self.key = camera_frame_key(name)
        self.session = zenoh.open(zenoh_config(listen=listen, connect=connect))
        self.publisher = self.session.declare_publisher(self.key)
        self.published = 0

    def due(self, time_usec: int) -> bool:
        """True when a frame is to be taken at ``time_usec``."""
        return time_usec >= self.next_usec

    def capture(self, truth: Truth) -> CameraFrame:
        """Render the frame seen from ``truth`` and publish it."""
        self.next_usec = truth.time_usec + self.period_usec
        frame = CameraFrame.from_image(frame_image(self.renderer, truth), truth.time_usec)
        self.publisher.put(frame.encode())
        self.published += 1
        return frame

    def close(self) -> None:
        """Undeclare and close the Zenoh session."""
        self.publisher.undeclare()
        self.session.close()
