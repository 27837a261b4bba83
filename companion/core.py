"""The companion's pure core: tracker + scale EKF + map alignment + init + navigator (no I/O).

The shell (:mod:`companion.daemon`) feeds it the autopilot's telemetry (``on_*``, stamped
on the autopilot's clock) and camera frames (:meth:`CompanionCore.process_frame`, stamped
with the exposure time on the same clock) and sends what it returns. Data flow per frame:

1. inputs up to the frame's exposure time go into the scale EKF in time order (paper eq. 1:
   the IMU's specific force rotated by the autopilot's attitude; eq. 6: pressure height);
2. the VSLAM initialisation procedure (:mod:`companion.init_procedure`) may start or finish
   the tracker's two-view initialisation on this frame;
3. the tracker tracks the frame; when tracking is good the VSLAM height goes into the EKF
   (eq. 5) and the metric position ``p_v / lambda`` in NED (eq. 7, see
   :mod:`companion.alignment`) becomes a VISION_POSITION_ESTIMATE with the frame's exposure
   time, a covariance from the tracker and the scale, and the reset counter;
4. the navigator gives the OFFBOARD setpoint (height-only while initialising).

When tracking is poor or lost nothing is sent (the autopilot's observer coasts on the IMU)
and the core says so once per change (``texts``).

A VSLAM reset in flight hands over instead of blinding the vehicle: while the new map is
being made (the init climb, its retries), the old map, if it was tracking well, stays
tracked in a second tracker (:class:`_Bridge`) with the alignment and the scale it had, and
keeps the VISION_POSITION_ESTIMATE stream going under the old reset counter; the new map
takes over, anchored at the autopilot's (vision-held) estimate, once it is initialised. The
old map is dropped then, or when the initialisation gives up, or when it stops tracking.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.alignment import MapAlignment, quat_to_rot, rot_to_euler, rot_to_quat
from companion.init_procedure import InitAction, InitParams, InitPhase, InitProcedure
from companion.navigator import Navigator, Setpoint, Waypoint
from companion.odometry import tracking_quality_percent
from companion.scale_ekf import (
    ScaleEkf,
    ScaleEkfParams,
    ScaleEkfState,
    UpdateResult,
    vertical_accel_up_mps2,
)
from vision.camera import R_BODY_CAM, CameraModel
from vision.time_offset import OnlineDelayEstimator, OnlineDelayParams
from vision.tracker import Tracker, TrackerConfig, TrackerState, TrackingQuality, TrackResult
from wire.mav import MavResult
from wire.px4_modes import MainMode, split_custom_mode
from wire.vio import VS_QUAL_CODES, VS_STATE_CODES

NAN = float("nan")
Vec3 = tuple[float, float, float]

# std of the averaged pressure altitudes of the initial pair [m]: 20+ readings of ~0.1 m
# noise, plus the sensor's drift between the ground and the first view
INIT_PRESSURE_STD_M = 0.15
# readings in the ground's pressure-altitude mean (2 s at 50 Hz)
GROUND_WINDOW = 100


def pressure_altitude_m(pressure_hpa: float) -> float:
    """ISA pressure altitude [m] of a static pressure [hPa]."""
    return 44330.77 * (1.0 - (pressure_hpa / 1013.25) ** 0.190263)


@dataclass(frozen=True)
class CompanionParams:
    """Tuning of the companion core.

    lost_stop_s: tracking lost this long in flight: stop streaming setpoints [s].
    ground_clearance_m: the camera's height above the ground where the autopilot's height
        is zero (the arming point: the landing gear's height) [m].
    ground_clearance_std_m: its uncertainty [m] (in the first height pair's variance).
    min_init_height_m: VSLAM init only above this height [m] (the vehicle must fly).
    acceptance_m: waypoint acceptance radius [m].
    history_s: how much autopilot telemetry is kept for lookups [s].
    scale_mode: ``"ekf"``: the scale EKF's lambda (the paper's); ``"ratio"``, for comparison:
        lambda = h_v / h_p per frame, the map height over the latest pressure height above the
        ground, no filter (the EKF still runs, for its pressure bias and its state).
    accel_bias_prior_since_rest: the accelerometer bias's prior at the first map grows with
        the time since the rest mean was read (:meth:`CompanionCore._accel_bias_prior_std`;
        default); False: the EKF's fixed ``accel_bias_std_mps2``.
    time_offset_est: find the camera's time offset in flight (the tracker's attitude against
        HIGHRES_IMU's gyro, :class:`vision.time_offset.OnlineDelayEstimator` with
        ``time_offset``'s window) and take each frame's stamp back by it for everything the
        core looks up on the autopilot's clock (the EKF's inputs and its vision update, the
        attitude and height at the frame); the VISION_POSITION_ESTIMATE keeps the stamp as
        given, so the autopilot's own ``OBS_EV_DELAY`` / ``OBS_EV_DLY_EST`` (PX4's
        ``EKF2_EV_DELAY``) still applies to it (default); False: the stamp is taken as the
        exposure time (the paper preset).
    """

    init: InitParams = field(default_factory=InitParams)
    # 10 s of history: the whole init climb is replayed once the map exists (below), and
    # an attempt may take its whole timeout (InitParams.timeout_s) and settle time
    # init_scale_rel_std_min: the first pair's variance is worked out from its readings
    # (below), so the floor only guards against a degenerate pair
    # accel_bias_random_walk: the random walk of the bias of the IMU as flown, the RotorS
    # figure the realistic world's IMU drifts by (worlds/pelican_real.json
    # imu.gauss_markov_bias.accel_random_walk: RotorS gazebo_imu_plugin.h
    # kDefaultAdisAccelerometerRandomWalk 0.006 m/s^3/sqrt(Hz)), not the EKF's own 1e-3: in
    # the ~10 s from the rest mean to the map the bias wanders by 0.006 sqrt(10) = 0.019
    # m/s^2 at 1 sigma, and the outdoor seeds' in-flight bias was 0.02-0.07 m/s^2 off the
    # rest mean (hover_outdoor at 447655e); held to 1e-3 the filter took that for scale
    # while the vehicle came back down from the init climb (seeds 10 and 16 then 2.0 and
    # 2.3 % off 2 s after the map, with this figure 1.3 and 1.4 %)
    ekf: ScaleEkfParams = field(default_factory=lambda: ScaleEkfParams(
        history_s=10.0, accel_noise_mps2_per_sqrthz=0.01, vision_noise_map=0.003,
        converge_rel_std=0.05, init_scale_rel_std_min=0.01,
        accel_bias_random_walk_mps2_per_sqrts=0.006))
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    lost_stop_s: float = 2.0
    ground_clearance_m: float = 0.10  # camera height above the ground at the arming point
    ground_clearance_std_m: float = 0.01  # its uncertainty (gear compression, grass) [m]
    min_init_height_m: float = 0.3
    acceptance_m: float = 0.15
    history_s: float = 10.0  # the init's first-view pressure is looked up at its end
    scale_mode: str = "ekf"
    accel_bias_prior_since_rest: bool = True
    time_offset_est: bool = True
    # every 5 s, not the autopilot's 1 s: a window costs about 60 ms of CPU, and the
    # camera's offset is a constant of the pipeline, not something to follow second by second
    time_offset: OnlineDelayParams = field(
        default_factory=lambda: OnlineDelayParams(every_s=5.0))

    def __post_init__(self) -> None:
        if self.scale_mode not in ("ekf", "ratio"):
            raise ValueError(f"scale_mode {self.scale_mode!r}: use 'ekf' or 'ratio'")


@dataclass(frozen=True)
class VisionEstimate:
    """One vision estimate (sent as VISION_POSITION_ESTIMATE and/or ODOMETRY,
    :mod:`companion.odometry`): exposure time [us], position [m, NED], roll, pitch, yaw
    [rad], the 21-element upper-triangle covariance (row-major; x y z roll pitch yaw), the
    reset counter, the same attitude as a quaternion [w, x, y, z] (body FRD to NED) and the
    ODOMETRY quality (0..100, -1 failed; :func:`companion.odometry.tracking_quality_percent`)."""

    time_usec: int
    pos_ned_m: Vec3
    rpy_rad: Vec3
    covariance: tuple[float, ...]
    reset_counter: int
    q_wxyz: tuple[float, float, float, float] = (NAN, NAN, NAN, NAN)
    quality: int = 0


@dataclass(frozen=True)
class FrameOutput:
    """What the shell sends for one frame."""

    time_usec: int
    track: TrackResult
    vision: VisionEstimate | None
    setpoint: Setpoint | None
    request_offboard: bool
    texts: tuple[str, ...]


@dataclass(frozen=True)
class CommandOutcome:
    """A command's MAV_RESULT and the reason in words."""

    result: int
    text: str

    @property
    def ok(self) -> bool:
        """True when accepted."""
        return self.result == MavResult.ACCEPTED


class _Series:
    """Time-stamped samples in time order, with a bounded history."""

    def __init__(self, history_usec: int) -> None:
        self.t: deque[int] = deque()
        self.v: deque[object] = deque()
        self.history_usec = history_usec

    def add(self, t_usec: int, value: object) -> None:
        if self.t and t_usec < self.t[-1]:
            return  # out of order (a late duplicate): keep the series monotonic
        self.t.append(t_usec)
        self.v.append(value)
        while self.t and self.t[0] < t_usec - self.history_usec:
            self.t.popleft()
            self.v.popleft()

    def at(self, t_usec: int) -> object | None:
        """The latest sample at or before ``t_usec`` (None if there is none)."""
        i = bisect.bisect_right(self.t, t_usec) - 1
        return self.v[i] if i >= 0 else None

    @property
    def last_t(self) -> int:
        return self.t[-1] if self.t else -1


@dataclass
class _Bridge:
    """The old map through a reset's re-initialisation: its tracker, its map-to-NED alignment
    and the scale [map units / m] with its variance, frozen at the reset."""

    tracker: Tracker
    align: MapAlignment
    scale: float
    scale_var: float


def _cov21(c: np.ndarray) -> tuple[float, ...]:
    out = []
    for i in range(6):
        for j in range(i, 6):
            out.append(float(c[i, j]))
    return tuple(out)


class CompanionCore:
    """See the module docstring. ``threaded_mapper``: run the mapper in its own thread (real
    time) or inline (lockstep SITL: repeatable)."""

    def __init__(self, camera: CameraModel, params: CompanionParams | None = None,
                 threaded_mapper: bool = True, seed: int = 0) -> None:
        self.p = params if params is not None else CompanionParams()
        self._camera, self._threaded_mapper, self._seed = camera, threaded_mapper, seed
        self.tracker = Tracker(camera, self.p.tracker, threaded_mapper=threaded_mapper,
                               seed=seed)
        self._bridge: _Bridge | None = None
        # x/y [m, NED] held through a bridged re-initialisation (NaN: height-only setpoints,
        # which leave x/y to the autopilot's level flight: the first init has no position)
        self._init_hold_ne_m: tuple[float, float] = (NAN, NAN)
        self.bridged_frames = 0  # estimates sent from the old map during re-initialisations
        self.ekf = ScaleEkf(self.p.ekf)
        self.init = InitProcedure(self.p.init)
        self.nav = Navigator(self.p.acceptance_m)
        h = int(self.p.history_s * 1e6)
        self._att = _Series(h)
        self._local = _Series(h)
        self._baro = _Series(h)
        self._pending: list[tuple[int, int, float]] = []  # (t, kind 0 imu / 1 baro, value)
        self._q_last: tuple[float, float, float, float] | None = None
        self.armed = False
        # on the ground for sure: a HEARTBEAT has said disarmed (a companion started in
        # flight must not take the flight's pressure and acceleration for the ground's)
        self.known_disarmed = False
        self.accel_bias_up_mps2 = 0.0
        self.inputs_rejected = 0  # autopilot inputs refused as not finite (bad input)
        self._rest_n = 0
        self.ground_alt_m = 0.0
        self._ground_n = 0
        self._ground_last_usec = -1
        # rest samples waiting for the next HEARTBEAT to say disarmed still
        self._rest_accel_pending: list[tuple[int, float]] = []
        self._rest_last_usec = -1  # time of the newest rest sample in the bias mean [us]
        self._ground_pending: list[tuple[int, float]] = []
        self.custom_mode = 0
        self.align: MapAlignment | None = None
        self.reset_counter = 0
        self._maps = 0
        self._first: tuple[int, float] | None = None  # (t, autopilot height) at first view
        self._pending_cmd: list[tuple[str, float]] = []
        self._lost_since_usec: int | None = None
        self._last_quality: TrackingQuality | None = None
        self._last_frame_usec: int | None = None
        self._frame_times: deque[int] = deque(maxlen=40)
        self.last_track: TrackResult | None = None
        self.last_vision: VisionEstimate | None = None
        self.sent = 0
        self.lost_s = 0.0
        self._hold_after_init = False
        self._hold_alt_m = NAN
        self.last_h_v = NAN
        # the scale EKF's last pressure and vision updates (innovation, NIS, accepted) and
        # the rejections so far: the Zenoh "innovations" key
        self.innovations: dict[str, Any] = {
            "pressure_m": NAN, "pressure_nis": NAN, "pressure_accepted": None,
            "vision_map": NAN, "vision_nis": NAN, "vision_accepted": None,
            "pressure_rejected": 0, "vision_rejected": 0}
        self._offboard_asked = 0
        self._ground_plane_alt_m = NAN  # pressure altitude of the ground plane at the init [m]
        # scale_mode "ratio": (lambda [map units / m], its variance) of the last frame
        self.ratio_scale: tuple[float, float] = (NAN, NAN)
        # the camera's time offset found in flight (time_offset_est), fed the gyro and the
        # tracker's attitude; None: the frames' stamps are their exposure times
        self.time_offset: OnlineDelayEstimator | None = (
            OnlineDelayEstimator(self.p.time_offset) if self.p.time_offset_est else None)
        self._gyro_last_usec = -1

    def close(self) -> None:
        """Stop the mapper thread(s)."""
        self.tracker.close()
        if self._bridge is not None:
            self._bridge.tracker.close()
            self._bridge = None

    # ------------------------------------------------------------------ autopilot inputs
    def on_imu(self, time_usec: int, accel_frd_mps2: Vec3,
               gyro_frd_rad_s: Vec3 | None = None) -> None:
        """HIGHRES_IMU specific force [m/s^2, body FRD]; queued for the EKF (eq. 1). Its body
        rates [rad/s, FRD] (the mean over the interval since the last sample) feed the
        camera time-offset estimate when it runs."""
        if self.time_offset is not None and gyro_frd_rad_s is not None:
            if (time_usec > self._gyro_last_usec >= 0
                    and all(math.isfinite(c) and abs(c) < 1e3 for c in gyro_frd_rad_s)):
                self.time_offset.add_gyro(time_usec, (time_usec - self._gyro_last_usec) * 1e-6,
                                          gyro_frd_rad_s)
            self._gyro_last_usec = max(self._gyro_last_usec, time_usec)
        q = self._att.at(time_usec)
        if q is None:
            return
        a_up = vertical_accel_up_mps2(q, accel_frd_mps2)  # type: ignore[arg-type]
        if not (math.isfinite(a_up) and abs(a_up) < 1e4):
            # a NaN or absurd sample would stop the EKF (predict raises): found by fuzzing
            self.inputs_rejected += 1
            return
        if self.known_disarmed:
            # At rest on the ground the vertical acceleration is zero: what the IMU reads is
            # its bias, which the EKF (paper eq. 3) does not model and would integrate.
            # Held back until the next HEARTBEAT says disarmed still (see on_heartbeat).
            self._rest_accel_pending.append((time_usec, a_up))
        self._pending.append((time_usec, 0, a_up - self.accel_bias_up_mps2))

    def on_attitude(self, time_usec: int, q_wxyz: tuple[float, float, float, float]) -> None:
        """ATTITUDE_QUATERNION, body to NED [w, x, y, z]; not a unit quaternion: refused."""
        if not (all(math.isfinite(c) for c in q_wxyz)
                and abs(math.sqrt(sum(c * c for c in q_wxyz)) - 1.0) < 0.05):
            self.inputs_rejected += 1
            return
        self._att.add(time_usec, q_wxyz)

    def on_pressure(self, time_usec: int, pressure_hpa: float) -> None:
        """SCALED_PRESSURE absolute pressure [hPa]; queued for the EKF (eq. 6)."""
        if not (math.isfinite(pressure_hpa) and 100.0 < pressure_hpa < 1200.0):
            return
        alt = pressure_altitude_m(pressure_hpa)
        if self.known_disarmed:
            # the pressure altitude of the ground where the vehicle stands (the arming
            # point), held back like the rest acceleration
            self._ground_pending.append((time_usec, alt))
        self._baro.add(time_usec, alt)
        self._pending.append((time_usec, 1, alt))

    def on_local_position(self, time_usec: int, pos_ned_m: Vec3, vel_ned_mps: Vec3) -> None:
        """LOCAL_POSITION_NED: the autopilot's estimate (the new map's origin, the height);
        a non-finite position is refused."""
        if not all(math.isfinite(c) and abs(c) < 1e5 for c in pos_ned_m):
            self.inputs_rejected += 1
            return
        self._local.add(time_usec, (pos_ned_m, vel_ned_mps))

    def on_heartbeat(self, armed: bool, custom_mode: int) -> None:
        """The autopilot's HEARTBEAT.

        The rest samples (vertical acceleration: the accelerometer's bias; pressure: the
        ground's altitude) taken since the last HEARTBEAT count only when this one still
        says disarmed: the autopilot sent them before it, so the vehicle stood still while
        they were taken. When it says armed they are dropped: the vehicle may have armed and
        begun its take-off in the second since the last one (1 Hz), and a take-off's
        acceleration taken for the bias would be integrated for the whole flight."""
        if not armed:
            for t_rest, a_up in self._rest_accel_pending:
                self._rest_n += 1
                self.accel_bias_up_mps2 += (a_up - self.accel_bias_up_mps2) / self._rest_n
                self._rest_last_usec = t_rest
            for t_usec, alt in self._ground_pending:
                # a running mean over the last GROUND_WINDOW readings, since the sensor
                # drifts (a mean over minutes on the ground would lag the reading at
                # take-off)
                self._ground_n = min(self._ground_n + 1, GROUND_WINDOW)
                self.ground_alt_m += (alt - self.ground_alt_m) / self._ground_n
                self._ground_last_usec = t_usec
        self._rest_accel_pending.clear()
        self._ground_pending.clear()
        self.armed = armed
        self.known_disarmed = not armed
        self.custom_mode = custom_mode

    @property
    def offboard(self) -> bool:
        """True when the autopilot is in OFFBOARD (PX4 main mode 6)."""
        return split_custom_mode(self.custom_mode)[0] == MainMode.OFFBOARD

    def latest_input_usec(self) -> int:
        """Time of the newest IMU sample queued or used [us] (-1: none)."""
        return max((t for t, k, _ in self._pending if k == 0), default=self._ekf_t)

    _ekf_t = -1

    def _feed_ekf(self, until_usec: int) -> None:
        """Inputs up to ``until_usec`` into the EKF in time order; later ones stay queued."""
        pend = self._pending
        if not pend:
            return
        pend.sort(key=lambda e: (e[0], e[1]))
        k = bisect.bisect_right(pend, (until_usec, 2, math.inf))
        now, pend[:] = pend[:k], pend[k:]
        ekf = self.ekf
        for t, kind, v in now:
            if kind == 0:
                if t > self._ekf_t:
                    ekf.predict(t, v)
                    self._ekf_t = t
            elif self._ekf_t >= 0:
                self._note_update("pressure", ekf.update_pressure(min(t, self._ekf_t), v))

    def _baro_mean(self, t_usec: int, span_s: float) -> float:
        """Mean pressure altitude [m] over ``span_s`` up to ``t_usec`` (NaN if none)."""
        return self._baro_mean_n(t_usec, span_s)[0]

    def _baro_mean_n(self, t_usec: int, span_s: float) -> tuple[float, int]:
        """Mean pressure altitude [m] over ``span_s`` up to ``t_usec`` (NaN if none) and the
        number of readings in it."""
        b = self._baro
        lo = bisect.bisect_left(b.t, t_usec - int(span_s * 1e6))
        hi = bisect.bisect_right(b.t, t_usec)
        vals = [float(b.v[i]) for i in range(lo, hi)]  # type: ignore[arg-type]
        return (sum(vals) / len(vals) if vals else NAN), len(vals)

    def _height_up_at(self, t_usec: int) -> float:
        s = self._local.at(t_usec)
        return -s[0][2] if s is not None else NAN  # type: ignore[index]

    def _pos_at(self, t_usec: int) -> np.ndarray | None:
        s = self._local.at(t_usec)
        return np.array(s[0]) if s is not None else None  # type: ignore[index]

    # ------------------------------------------------------------------ commands
    def command_init(self, climb_m: float = NAN, hold_alt_m: float = NAN) -> CommandOutcome:
        """VSLAM init from the ground: checked now, carried out at the next
        :meth:`apply_commands`. ``climb_m``: the init climb [m] (NaN: default);
        ``hold_alt_m``: height above the arming point to hold once the map is made [m]
        (NaN: the height the procedure started from)."""
        if math.isfinite(hold_alt_m) and not 0.3 <= hold_alt_m <= 100.0:
            return CommandOutcome(MavResult.DENIED,
                                  f"VSLAM init denied: hold height {hold_alt_m:.1f} m")
        if self.init.active or any(c == "init" for c, _ in self._pending_cmd):
            return CommandOutcome(MavResult.DENIED, "VSLAM init denied: already initialising")
        h = self._height_up_at(self._local.last_t)
        if not self.armed or not (h >= self.p.min_init_height_m):
            return CommandOutcome(MavResult.DENIED, "VSLAM init denied: not flying "
                                  f"(armed {self.armed}, height {h:.2f} m)")
        self._pending_cmd.append(("init", climb_m))
        self._hold_alt_m = hold_alt_m
        return CommandOutcome(MavResult.ACCEPTED, "VSLAM init accepted")

    def command_reset(self) -> CommandOutcome:
        """VSLAM reset: drop the map and the scale; re-initialise at once when flying."""
        self._pending_cmd.append(("reset", NAN))
        return CommandOutcome(MavResult.ACCEPTED, "VSLAM reset accepted")

    def command_waypoints(self, waypoints: list[Waypoint]) -> CommandOutcome:
        """Upload a waypoint list (local NED)."""
        self.nav.upload(waypoints)
        return CommandOutcome(MavResult.ACCEPTED, f"{len(waypoints)} waypoints uploaded")

    def command_start(self) -> CommandOutcome:
        """Fly the uploaded waypoints."""
        why = self.nav.start()
        if why:
            return CommandOutcome(MavResult.DENIED, f"Mission denied: {why}")
        return CommandOutcome(MavResult.ACCEPTED, "mission started")

    def command_stop(self) -> CommandOutcome:
        """Stop streaming setpoints (the autopilot then holds)."""
        self.nav.stop()
        return CommandOutcome(MavResult.ACCEPTED, "setpoint stream stopped")

    def apply_commands(self, t_usec: int) -> list[str]:
        """Carry out the commands received since the last call, as of ``t_usec`` (the
        shell calls this at a repeatable point: a lockstep wake-up, or before a frame);
        returns what to say."""
        texts: list[str] = []
        self._apply_commands(t_usec, texts)
        return texts

    def _apply_commands(self, t_usec: int, texts: list[str]) -> None:
        for kind, arg in self._pending_cmd:
            if kind == "reset":
                h = self._height_up_at(t_usec)
                flying = self.armed and h >= self.p.min_init_height_m
                self._reset(texts, hand_over=flying)
                if flying:
                    self._start_init(t_usec, h, self.p.init.climb_m, texts)
            elif kind == "init":
                if self.tracker.state in (TrackerState.TRACKING, TrackerState.LOST):
                    self._reset(texts, hand_over=True)
                self._start_init(t_usec, self._height_up_at(t_usec), arg, texts)
        self._pending_cmd.clear()

    def _reset(self, texts: list[str], hand_over: bool = False) -> None:
        """Drop the map and the scale. ``hand_over`` (a re-initialisation follows at once):
        a map that is tracking well is kept as the bridge until the new one is made."""
        self._drop_bridge()
        st = self.ekf.state()
        tr = self.last_track
        if (hand_over and self.align is not None and st.initialised and st.scale > 0
                and self.tracker.state is TrackerState.TRACKING and tr is not None
                and tr.quality is TrackingQuality.GOOD):
            self._bridge = _Bridge(self.tracker, self.align, st.scale, st.scale_var)
            self.tracker = Tracker(self._camera, self.p.tracker,
                                   threaded_mapper=self._threaded_mapper,
                                   seed=self._seed + self._maps)
            texts.append("VSLAM reset: new map started; the old map holds the vehicle "
                         "until it is made")
        else:
            self.tracker.reset()
            texts.append("VSLAM reset: map and scale dropped")
        self.ekf.reset_scale()
        self.align = None
        self.init.cancel("reset")

    def _drop_bridge(self) -> None:
        if self._bridge is not None:
            self._bridge.tracker.close()
            self._bridge = None

    def _bridge_vision(self, t_usec: int, image: np.ndarray, texts: list[str],
                       t_exp: int) -> VisionEstimate | None:
        """Track ``image`` on the old map; its estimate (old alignment, frozen scale, old
        reset counter; stamped ``t_usec``, the attitude prior at the exposure ``t_exp``), or
        None when it is not tracking well (then it is dropped)."""
        b = self._bridge
        assert b is not None
        q = self._att.at(t_exp)
        prior = (b.align.r_ned_map.T @ quat_to_rot(q) @ R_BODY_CAM  # type: ignore[arg-type]
                 if q is not None else None)
        track = b.tracker.process(image, t_usec, prior)
        if track.state is not TrackerState.TRACKING or track.quality is not TrackingQuality.GOOD:
            self._drop_bridge()
            self._init_hold_ne_m = (NAN, NAN)
            texts.append(f"VSLAM re-init: the old map is {track.quality.value}; dropped, the "
                         "autopilot coasts until the new map")
            return None
        self.bridged_frames += 1
        return self._estimate(t_usec, track, b.align, b.scale, b.scale_var)

    def _start_init(self, t_usec: int, h_up: float, climb_m: float, texts: list[str]) -> None:
        self._offboard_asked = 0
        pos = self._pos_at(t_usec)
        self._init_hold_ne_m = ((float(pos[0]), float(pos[1]))
                                if self._bridge is not None and pos is not None else (NAN, NAN))
        if self.init.start(t_usec, h_up, climb_m):
            self.nav.hold((*self._init_hold_ne_m, -h_up))
            texts.append(f"VSLAM init: {self.init.message}")
        else:
            texts.append(f"VSLAM init failed: {self.init.message}")

    # ------------------------------------------------------------------ frames
    @property
    def time_offset_usec(self) -> int:
        """What each frame's stamp is taken back by [us]: the camera time offset found in
        flight (``time_offset_est``; > 0: the stamps are late), 0 until one is found."""
        est = self.time_offset
        if est is None or not math.isfinite(est.delay_s):
            return 0
        return int(round(est.delay_s * 1e6))

    def process_frame(self, time_usec: int, image: np.ndarray) -> FrameOutput:
        """Track one frame stamped ``time_usec`` [us, autopilot clock] (see module doc); it
        was exposed at the stamp minus :attr:`time_offset_usec`, which is what the
        autopilot's telemetry is looked up at."""
        texts: list[str] = []
        if self.time_offset is not None:
            self.time_offset.update(time_usec)
        t_exp = time_usec - self.time_offset_usec
        self._feed_ekf(t_exp)
        dt_s = 0.05 if self._last_frame_usec is None else (time_usec - self._last_frame_usec) * 1e-6
        self._last_frame_usec = time_usec
        self._frame_times.append(time_usec)
        h_up = self._height_up_at(t_exp)
        request_offboard = False
        height_sp = NAN
        finish = False
        if self.init.active:
            step = self.init.update(time_usec, h_up)
            height_sp = step.height_sp_up_m
            if step.action is InitAction.START:
                self.tracker.start_initialisation()
                self._first = (t_exp, h_up)
                q = self._att.at(t_exp)
                pos = self._pos_at(t_exp)
                if q is not None and pos is not None:
                    self.align = MapAlignment.at_first_keyframe(q, pos)  # type: ignore[arg-type]
            elif step.action is InitAction.REQUEST_OFFBOARD:
                # once per attempt (not from the 1 Hz heartbeat's mode, whose arrival
                # time would make the request time depend on the wall clock)
                request_offboard = self._offboard_asked != self.init.attempt
                self._offboard_asked = self.init.attempt
            finish = step.action is InitAction.FINISH
            if step.text and self.init.phase is not InitPhase.FAILED:
                texts.append(f"VSLAM init: {step.text}")  # an attempt given up, retried
            if self.init.phase is InitPhase.FAILED:
                texts.append(f"VSLAM init failed: {self.init.message}")
        track = self.tracker.process(image, time_usec, self._rotation_prior(t_exp))
        if (self.time_offset is not None and track.state is TrackerState.TRACKING
                and track.quality is TrackingQuality.GOOD):
            # a new map is a new frame for the attitude: no interval across it
            self.time_offset.add_vision(time_usec, tuple(track.q_map_cam_wxyz), self._maps)
        self.last_h_v = NAN
        if finish:
            self._finish_init(t_exp, h_up, texts)
            height_sp = self.init.hover_height_up_m
        vision = self._vision(time_usec, track, texts, t_exp)
        if self._bridge is not None:
            if self.init.active:
                vision = self._bridge_vision(time_usec, image, texts, t_exp)
            else:  # the new map is made (or the initialisation gave up)
                self._drop_bridge()
        setpoint = self._setpoint(dt_s, time_usec, track, vision, height_sp, texts)
        self.last_track = track
        return FrameOutput(time_usec, track, vision, setpoint, request_offboard, tuple(texts))

    def _rotation_prior(self, t_usec: int) -> np.ndarray | None:
        """The camera's orientation in the map frame at ``t_usec`` from the autopilot's
        attitude (``R_ned_map^T R_ned_body R_body_cam``), for the tracker's motion model;
        None before a map is aligned or without an attitude."""
        q = self._att.at(t_usec)
        # while initialising too: the map frame is the first view's camera frame, so the
        # prior gives the initialiser the two views' relative rotation
        if self.align is None or q is None or self.tracker.state not in (
                TrackerState.TRACKING, TrackerState.INITIALISING):
            return None
        return self.align.r_ned_map.T @ quat_to_rot(q) @ R_BODY_CAM  # type: ignore[arg-type]

    def _finish_init(self, t_usec: int, h_up: float, texts: list[str]) -> None:
        res = self.tracker.finish_initialisation()
        pose = self.tracker.pose_cam_map
        if not res.success or pose is None or self.align is None or self._first is None:
            self.init.finished(t_usec, False, res.message)
            texts.append(f"VSLAM init: two-view map failed ({res.message})")
            return
        pts = self.tracker.mapper.snapshot.positions  # the whole map, as every frame's h_v
        h_v = self.align.height_above_ground_map(pose.centre, pts)
        t0, h0_up = self._first
        h_v0 = self.align.height_above_ground_map(np.zeros(3), pts)  # the first view
        hp0, n0 = self._baro_mean_n(t0, 0.4)
        ekf_p = self.p.ekf
        hp0_std, b0_std = INIT_PRESSURE_STD_M, INIT_PRESSURE_STD_M
        if self._ground_n > 0:
            # the ground plane's pressure altitude: measured where the vehicle stood; its
            # error is the mean's noise, the sensor's drift since (the EKF's own random walk
            # of b) and the landing gear's height
            b0 = self.ground_alt_m - self.p.ground_clearance_m
            since_s = max(0.0, (t0 - self._ground_last_usec) * 1e-6)
            n = self._ground_n
            b0_std = math.sqrt(ekf_p.pressure_noise_m ** 2 / (2 * n - 1)
                               + ekf_p.bias_random_walk_m_per_sqrts ** 2 * since_s
                               + self.p.ground_clearance_std_m ** 2)
            hp0_std = ekf_p.pressure_noise_m / math.sqrt(max(n0, 1))
        else:
            b0 = hp0 - (h0_up + self.p.ground_clearance_m)
        p_z0 = hp0 - b0  # metric height of the first view above the ground
        self._ground_plane_alt_m = b0
        if not all(math.isfinite(v) for v in (p_z0, h_v, h_v0)):
            why = ("no pressure height at the first view" if not math.isfinite(p_z0)
                   else "no map height (too few points on the ground plane)")
            self.tracker.reset()
            self.init.finished(t_usec, False, why)
            texts.append(f"VSLAM init: scale not initialised ({why})")
            return
        # The first height pair (h_v, p_z) at the first view, with b the ground's pressure
        # altitude and h_p averaged over 0.4 s (one reading is ~10 cm noisy); then the
        # second view's map height, so the EKF replays the whole climb between them
        # (accelerometers, pressure): the climb is what makes the scale observable
        # (Sec. IV-C).
        out = self.ekf.initialise(t0, h_v0, hp0, b0, pressure_std_m=hp0_std,
                                  origin_std_m=b0_std,
                                  accel_bias_std_mps2=self._accel_bias_prior_std(t0))
        if out.accepted:
            self.ekf.update_vision(min(t_usec, self._ekf_t), h_v)
        if not out.accepted:
            self.tracker.reset()
            self.init.finished(t_usec, False, out.reason)
            texts.append(f"VSLAM init: scale not initialised ({out.reason})")
            return
        self.init.finished(t_usec, True, "")
        # Anchor the map at the autopilot's estimate at the second view, not the first:
        # the autopilot dead-reckoned in between (seconds after a reset), and the first fix
        # of the new map then continues its estimate instead of stepping by that drift.
        est = self._pos_at(t_usec)
        scale = self.ekf.state().scale
        if est is not None and scale > 0:
            r = self.align.r_ned_map
            self.align = MapAlignment(r, est - r @ pose.centre / scale)
        self._hold_after_init = True
        if self._maps > 0:
            self.reset_counter += 1
        self._maps += 1
        texts.append(f"VSLAM initialised: {res.n_points} points, scale "
                     f"{self.ekf.state().scale:.3f}")

    def _accel_bias_prior_std(self, t0_usec: int) -> float:
        """The std [m/s^2] of the vertical accelerometer bias left at the first view
        ``t0_usec`` after the rest mean was subtracted (NaN: the EKF's own prior).

        With ``accel_bias_prior_since_rest`` (and a rest mean taken): the EKF's prior
        ``accel_bias_std_mps2`` (the rest mean's own error) grown by the bias's random walk
        ``accel_bias_random_walk_mps2_per_sqrts`` over the time since the last rest sample,
        ``sqrt(s0^2 + q^2 dt)``: the bias the companion subtracted was read before the
        take-off, and the sensor's bias has wandered since (the same reasoning as the
        ground's pressure altitude's ``b0_std``)."""
        if not self.p.accel_bias_prior_since_rest or self._rest_n == 0 or self._maps > 0:
            return NAN  # a re-initialisation keeps the EKF's own estimate of the bias
        e = self.p.ekf
        since_s = max(0.0, (t0_usec - self._rest_last_usec) * 1e-6)
        return math.sqrt(e.accel_bias_std_mps2 ** 2
                         + e.accel_bias_random_walk_mps2_per_sqrts ** 2 * since_s)

    def _vision(self, t_usec: int, track: TrackResult, texts: list[str],
                t_exp: int | None = None) -> VisionEstimate | None:
        """The frame's estimate, stamped ``t_usec`` (as given); the EKF takes its height at
        ``t_exp`` (the exposure time on the autopilot's clock; None: ``t_usec``)."""
        t_exp = t_usec if t_exp is None else t_exp
        q = track.quality
        if track.state in (TrackerState.TRACKING, TrackerState.LOST) and q != self._last_quality:
            if q is TrackingQuality.GOOD:
                texts.append("VSLAM tracking good")
            else:
                texts.append(f"VSLAM tracking {q.value}: no vision sent, the autopilot coasts")
        if track.state in (TrackerState.TRACKING, TrackerState.LOST):
            self._last_quality = q
        if q is TrackingQuality.LOST and track.state is not TrackerState.INITIALISING:
            if self._lost_since_usec is None and self.align is not None:
                self._lost_since_usec = t_usec
        else:
            self._lost_since_usec = None
        al = self.align
        if (al is None or q is not TrackingQuality.GOOD or track.state is not TrackerState.TRACKING
                or self.init.active):
            return None
        p_map = track.position_map
        h_v, map_std = al.height_and_std_map(p_map, self.tracker.mapper.snapshot.positions)
        if math.isfinite(h_v):
            # the measurement's noise from this frame, not one constant: the tracker's
            # covariance of the camera centre (vertical, in the map) plus the map's own
            # roughness about its ground plane
            down = al.r_ned_map[2]
            var_v = float(down @ np.asarray(track.covariance)[:3, :3] @ down)
            if math.isfinite(map_std):
                var_v += map_std * map_std
            self._note_update("vision", self.ekf.update_vision(
                min(t_exp, max(self._ekf_t, 0)), h_v,
                std_map=math.sqrt(var_v) if var_v > 0.0 else NAN))
        self.last_h_v = h_v
        st = self.ekf.state()
        if not st.initialised or not (st.scale > 0):
            return None
        scale, scale_var = st.scale, st.scale_var
        if self.p.scale_mode == "ratio":
            scale, scale_var = self.ratio_scale = self._height_ratio(t_exp, h_v)
            if not scale > 0:
                return None
        return self._estimate(t_usec, track, al, scale, scale_var)

    def _estimate(self, t_usec: int, track: TrackResult, al: MapAlignment, scale: float,
                  scale_var: float) -> VisionEstimate:
        """The metric NED estimate of a tracked frame (eq. 7): ``p_map / scale`` through the
        alignment, with its covariance (position from the tracker and the scale's variance;
        attitude rotated into NED) and the current reset counter."""
        p_map = track.position_map
        pos = al.position_ned(p_map, scale)
        r_body = al.attitude_ned(quat_to_rot(track.q_map_cam_wxyz))
        cov = np.full((6, 6), NAN)
        cov[:3, :3] = al.covariance_ned(track.covariance, p_map, scale, scale_var)
        rot_cov = al.r_ned_map @ track.covariance[3:, 3:] @ al.r_ned_map.T
        cov[3:, 3:] = rot_cov
        cov[:3, 3:] = cov[3:, :3] = 0.0
        v = VisionEstimate(t_usec, (float(pos[0]), float(pos[1]), float(pos[2])),
                           rot_to_euler(r_body), _cov21(cov), self.reset_counter,
                           rot_to_quat(r_body),
                           tracking_quality_percent(track.quality, track.inlier_fraction))
        self.last_vision = v
        self.sent += 1
        return v

    def _height_ratio(self, t_usec: int, h_v: float) -> tuple[float, float]:
        """scale_mode "ratio": lambda = h_v / h_p [map units / m] with h_p the latest pressure
        height above the ground plane, and its variance from one pressure reading's noise;
        NaN when there is no pressure or the height is below ``min_init_height_m``."""
        b = self._baro.at(t_usec)
        h_p = float(b) - self._ground_plane_alt_m if b is not None else NAN  # type: ignore[arg-type]
        if not (math.isfinite(h_v) and h_p >= self.p.min_init_height_m):
            return NAN, NAN
        lam = h_v / h_p
        return lam, (lam * self.p.ekf.pressure_noise_m / h_p) ** 2

    def _setpoint(self, dt_s: float, t_usec: int, track: TrackResult,
                  vision: VisionEstimate | None, height_sp_up_m: float,
                  texts: list[str]) -> Setpoint | None:
        nav = self.nav
        if self.init.active:
            nav.hold((*self._init_hold_ne_m, -height_sp_up_m))
            return nav.update(dt_s, (NAN, NAN, NAN))
        if self._hold_after_init and vision is not None:
            # map made: hold here (where a bridged reset started), at the hover height the
            # procedure started from
            self._hold_after_init = False
            h = (self._hold_alt_m if math.isfinite(self._hold_alt_m)
                 else self.init.hover_height_up_m)
            n, e = self._init_hold_ne_m
            if not (math.isfinite(n) and math.isfinite(e)):
                n, e = vision.pos_ned_m[0], vision.pos_ned_m[1]
            self._init_hold_ne_m = (NAN, NAN)
            nav.hold((n, e, -h))
        if (self._lost_since_usec is not None and nav.streaming
                and (t_usec - self._lost_since_usec) * 1e-6 >= self.p.lost_stop_s):
            nav.stop()
            texts.append("VSLAM lost: setpoint stream stopped (the autopilot fails safe)")
        pos = vision.pos_ned_m if vision is not None else (NAN, NAN, NAN)
        if vision is None and nav.active:
            p = self._pos_at(t_usec)
            pos = tuple(p) if p is not None else pos  # type: ignore[assignment]
        return nav.update(dt_s, pos)

    def _note_update(self, kind: str, r: UpdateResult) -> None:
        """Keep a pressure or vision update's innovation for telemetry (an update the EKF
        did not evaluate, e.g. before it is initialised, changes nothing)."""
        if not math.isfinite(r.innovation):
            return
        inn = self.innovations
        unit = "m" if kind == "pressure" else "map"
        inn[f"{kind}_{unit}"], inn[f"{kind}_nis"] = r.innovation, r.nis
        inn[f"{kind}_accepted"] = bool(r.accepted)
        if not r.accepted:
            inn[f"{kind}_rejected"] += 1

    # ------------------------------------------------------------------ status
    def map_ned(self, max_points: int, max_keyframes: int
                ) -> tuple[np.ndarray, list[tuple[np.ndarray, tuple[float, float, float, float]]],
                           int, float] | None:
        """The VSLAM map in local NED [m] for display: up to ``max_points`` points (evenly
        thinned, in map order), up to ``max_keyframes`` keyframes (the newest) as (camera
        centre [m, NED], body FRD -> NED attitude [w, x, y, z]), the map's point count and
        the scale lambda [map units / m] used; None unless tracking with an aligned map
        and a positive scale."""
        al = self.align
        scale = self.ekf.state().scale if self.p.scale_mode == "ekf" else self.ratio_scale[0]
        if (al is None or self.tracker.state is not TrackerState.TRACKING or self.init.active
                or not (scale > 0)):
            return None
        snap = self.tracker.mapper.snapshot
        pts = np.asarray(snap.positions, dtype=np.float64)
        n = len(pts)
        if n > max_points:
            pts = pts[np.linspace(0, n - 1, max_points).round().astype(np.int64)]
        ned = al.origin_ned_m + pts @ al.r_ned_map.T / scale if len(pts) else np.zeros((0, 3))
        kfs = []
        for kid in sorted(snap.keyframes)[-max_keyframes:] if max_keyframes > 0 else []:
            pose = snap.keyframes[kid].pose  # T_cam_map
            kfs.append((al.position_ned(pose.centre, scale),
                        rot_to_quat(al.attitude_ned(pose.rotation.T))))
        return ned, kfs, n, float(scale)

    def ekf_state(self) -> ScaleEkfState:
        """The scale EKF's state."""
        return self.ekf.state()

    def rate_hz(self) -> float:
        """Frames processed per second over the last 40 frames [Hz]."""
        ft = self._frame_times
        if len(ft) < 2 or ft[-1] == ft[0]:
            return 0.0
        return (len(ft) - 1) / ((ft[-1] - ft[0]) * 1e-6)

    def named_values(self) -> dict[str, float]:
        """The NAMED_VALUE_FLOAT status of :mod:`wire.vio`."""
        tr = self.last_track
        st = self.ekf.state()
        state = self.tracker.state.value
        qual = -1.0 if tr is None or self.tracker.state is TrackerState.NOT_INITIALISED else float(
            VS_QUAL_CODES[tr.quality.value])
        return {
            "VS_STATE": float(VS_STATE_CODES[state]),
            "VS_QUAL": qual,
            "VS_FEAT": float(tr.n_features if tr else 0),
            "VS_KF": float(tr.n_keyframes if tr else 0),
            "VS_PTS": float(tr.n_map_points if tr else 0),
            "VS_RATE": self.rate_hz(),
            "VS_RESETS": float(self.reset_counter),
            "EKF_SCALE": st.scale,
            "EKF_SVAR": st.scale_var,
            "EKF_BIAS": st.bias_m,
            "EKF_BVAR": st.bias_var,
            "EKF_HGT": st.height_m,
            "EKF_ABIAS": st.accel_bias_mps2,
            "EKF_CONV": 1.0 if st.converged else 0.0,
        } | ({"VS_DT_MS": self.time_offset_usec * 1e-3} if self.time_offset is not None else {})

