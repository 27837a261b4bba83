"""The sim's camera on Zenoh: render at sim times, publish :class:`CameraFrame` payloads.

A shell around the pure :class:`sim.camera.CameraRenderer`: ``due(time_usec)`` says when
a frame is to be taken (``rate_hz`` on the sim clock), ``capture(truth)`` renders it from
the true pose and publishes it on :func:`wire.zenoh_keys.camera_frame_key`.

A known time-stamp error (``time_offset_ms``, ``--camera-time-offset-ms``; issue 15): each
frame's stamp (``CameraFrame.exposure_time_usec``, what the companion takes as the exposure
instant) is the true exposure instant plus ``time_offset_ms`` [ms, whole: the sim steps
1 ms]. Positive: the stamps lag the true motion, as an uncompensated camera or driver
delay does (the image was taken ``time_offset_ms`` before its stamp). The stamps stay on
the grid of multiples of the frame period (the lockstep companion asks for the frame
stamped ``k * period``): with an offset ``T`` the frame stamped ``k * period`` is rendered
from the truth at ``k * period - T``. A negative offset (stamps early) renders the frame
``|T|`` after its stamp, so in lockstep ``|T|`` must stay below the companion's modelled
latency (``--latency``, 50 ms), or the frame is not there when the companion wants it.

With a realism profile's ``camera`` section (issue 14, :mod:`sim.camera_effects`) the frame
is rendered by :class:`sim.camera_effects.RealisticCamera` (the true lens and mounting,
exposure, motion blur, the sensor's noise); the mounting's clock offset adds to
``time_offset_ms``. ``frame_timing`` adds a per-frame jitter (whole ms, the frame taken
that much off its stamp's instant) and drops frames: a dropped frame is published as a
header with no pixels (:data:`sim.camera.PIXEL_FORMAT_DROPPED`), so the lockstep companion
knows at once that it will not come.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import zenoh

from sim.camera import CameraFrame, CameraRenderer
from sim.camera_effects import RealisticCamera
from sim.plant import Truth
from sim.realism import RealismProfile
from sim.world import PoorRegion, WorldConfig
from sim.world_cache import load_or_make_world
from vision.camera import CameraModel
from wire.zenoh_keys import camera_frame_key, zenoh_config

#: a camera lower than this over the ground [m] sees nothing: its lens is on the ground
LENS_ON_GROUND_M = 0.01
#: the accepted range of ``time_offset_ms`` [ms]
MAX_TIME_OFFSET_MS = 1000
#: the most a stamp may lead its frame's true instant [ms] once the realism's drawn clock
#: offset is added (the lockstep companion's default latency is 50 ms)
MAX_LEAD_MS = 45


def frame_image(renderer: CameraRenderer, truth: Truth) -> np.ndarray:
    """The (H, W) uint8 frame seen from ``truth``; black when the camera is within
    ``LENS_ON_GROUND_M`` of the ground or under it (a hard landing, a bounce): the renderer
    refuses such poses, and the sim must not stop for one."""
    if -truth.pos_ned_m[2] < LENS_ON_GROUND_M:
        return np.zeros(renderer.shape, np.uint8)
    return renderer.render(np.asarray(truth.pos_ned_m), np.asarray(truth.q_wxyz))


class FrameSchedule:
    """When frames are taken and how they are stamped (pure; see the module docstring).

    ``period_usec``: the frame period [us]; ``time_offset_ms``: stamp minus true exposure
    instant [ms, whole, within +-:data:`MAX_TIME_OFFSET_MS`]."""

    def __init__(self, period_usec: int, time_offset_ms: int = 0,
                 jitter_ms: Callable[[], int] | None = None) -> None:
        if (not isinstance(time_offset_ms, int) or isinstance(time_offset_ms, bool)
                or abs(time_offset_ms) > MAX_TIME_OFFSET_MS):
            raise ValueError(f"camera time offset: {time_offset_ms!r} ms: a whole number of "
                             f"ms within +-{MAX_TIME_OFFSET_MS} is needed")
        if period_usec <= 0:
            raise ValueError(f"camera frame period: {period_usec} us: must be positive")
        self.period_usec = int(period_usec)
        #: stamp minus true exposure instant [us] (> 0: the stamps lag the motion)
        self.time_offset_usec = 1000 * time_offset_ms
        self.next_usec = 0  # the next frame's stamp [us]
        #: draws each frame's jitter [ms, whole] (None: no jitter)
        self._jitter = jitter_ms
        self._jitter_usec = 1000 * jitter_ms() if jitter_ms is not None else 0

    def due(self, time_usec: int) -> bool:
        """True when a frame is to be taken at (true) sim time ``time_usec`` [us]."""
        return time_usec + self.time_offset_usec + self._jitter_usec >= self.next_usec

    def take(self, time_usec: int) -> int:
        """A frame is taken at true sim time ``time_usec`` [us]: its stamp [us], the next
        multiple of the period, ``time_usec + offset`` when the frame was due at once.

        A frame whose true instant (stamp - offset) falls before the sim's start (the first
        ones, with a positive offset) is taken at the first steps instead, one a step: the
        vehicle is at rest on the ground then, so the image is the one it would have been,
        and the lockstep companion gets every frame from the one stamped 0."""
        stamp = self.next_usec
        self.next_usec += self.period_usec
        if self._jitter is not None:
            self._jitter_usec = 1000 * self._jitter()
        return stamp


class CameraPublisher:
    """Renders and publishes one camera (see module docstring)."""

    def __init__(self, calib_path: str | Path, world_kind: str, seed: int, rate_hz: float,
                 listen: list[str] | None = None, connect: list[str] | None = None,
                 name: str = "down", poor_regions: tuple[PoorRegion, ...] = (),
                 time_offset_ms: int = 0, realism: RealismProfile | None = None,
                 rotor_speeds: Callable[[], Sequence[float]] | None = None) -> None:
        calib = CameraModel.load(calib_path)
        ground = realism.ground if realism is not None else None
        if ground is not None and ground.texture != "procedural":
            world_cfg = WorldConfig(kind=world_kind, seed=seed, poor_regions=poor_regions,
                                    texture=ground.texture, texel_m=ground.photo_texel_m)
        else:
            world_cfg = WorldConfig(kind=world_kind, seed=seed, poor_regions=poor_regions)
        world = load_or_make_world(world_cfg)
        self.renderer = CameraRenderer(calib, world, seed=seed + 1)
        self.realistic: RealisticCamera | None = None
        self._rotor_speeds = rotor_speeds
        jitter: Callable[[], int] | None = None
        self._drop_p = 0.0
        self._timing_rng = np.random.default_rng([seed, 64])
        if realism is not None and realism.camera is not None:
            cam = realism.camera
            if ground is None:
                raise ValueError("realism profile: a camera section needs a ground section")
            self.realistic = RealisticCamera(calib, world, world_kind, cam, ground, seed)
            self.renderer = self.realistic.renderer
            drawn = self.realistic.mounting.time_offset_ms
            if time_offset_ms + drawn <= -MAX_LEAD_MS < time_offset_ms:
                raise ValueError(
                    f"camera time offset {time_offset_ms} ms plus the realism's clock offset "
                    f"{drawn:+d} ms leads the frames by {-(time_offset_ms + drawn)} ms: the "
                    f"lockstep companion would ask for frames before they exist (keep the "
                    f"sum above -{MAX_LEAD_MS} ms)")
            time_offset_ms += drawn
            if cam.frame_timing_enabled:
                self._drop_p = cam.drop_probability
                if cam.jitter_sigma_ms > 0.0:
                    jitter = self._jitter_draw(cam.jitter_sigma_ms, time_offset_ms)
        self.schedule = FrameSchedule(int(round(1e6 / rate_hz)), time_offset_ms, jitter)
        self.key = camera_frame_key(name)
        self.session = zenoh.open(zenoh_config(listen=listen, connect=connect))
        # BLOCK, not Zenoh's default DROP: the lockstep companion waits for the frame of
        # each wake-up, so a frame dropped under congestion (a subscriber behind a router on
        # starved cores, as in compose.yaml) stalled the world for the companion's 20 s
        # timeout (issue 18). Blocking here only slows the sim to what the link carries.
        self.publisher = self.session.declare_publisher(
            self.key, congestion_control=zenoh.CongestionControl.BLOCK)
        self.published = 0

        self.dropped = 0

    def _jitter_draw(self, sigma_ms: float, offset_ms: int) -> Callable[[], int]:
        """Per-frame jitter [ms, whole], Gaussian, clipped to 3 sigma and so that the
        stamp never leads the true instant by 45 ms or more (the lockstep latency)."""
        rng = self._timing_rng
        lo = -44 - offset_ms

        def draw() -> int:
            j = int(round(float(np.clip(rng.normal(0.0, sigma_ms), -3 * sigma_ms,
                                        3 * sigma_ms))))
            return max(j, lo)
        return draw

    def due(self, time_usec: int) -> bool:
        """True when a frame is to be taken at (true) sim time ``time_usec``."""
        return self.schedule.due(time_usec)

    def image(self, truth: Truth) -> np.ndarray:
        """The (H, W) uint8 frame seen from ``truth`` (the realistic camera's when a
        profile is given; black with the lens on the ground)."""
        rc = self.realistic
        if rc is None:
            return frame_image(self.renderer, truth)
        rotors = tuple(self._rotor_speeds()) if self._rotor_speeds is not None else ()
        return rc.frame(np.asarray(truth.pos_ned_m), np.asarray(truth.q_wxyz),
                        np.asarray(truth.vel_ned_mps), np.asarray(truth.rates_frd_rad_s),
                        truth.time_usec * 1e-6, rotors)

    def capture(self, truth: Truth) -> CameraFrame:
        """Render the frame seen from ``truth`` and publish it, stamped
        ``truth.time_usec`` plus the time offset (a dropped frame: its header only)."""
        stamp = self.schedule.take(truth.time_usec)
        if self._drop_p > 0.0 and float(self._timing_rng.random()) < self._drop_p:
            frame = CameraFrame.dropped_frame(stamp, *self.renderer.shape[::-1])
            self.dropped += 1
        else:
            frame = CameraFrame.from_image(self.image(truth), stamp)
        self.publisher.put(frame.encode())
        self.published += 1
        return frame

    def close(self) -> None:
        """Undeclare and close the Zenoh session."""
        self.publisher.undeclare()
        self.session.close()
