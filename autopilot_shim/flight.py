"""The 1 kHz flight core: estimators, observer, reference model, NDI, attitude loop, mixer.

``FlightCore.tick(sample)`` takes one HIL_SENSOR worth of IMU/mag/baro data and returns
the motor commands in [0, 1]; ``position_input(...)`` hands it a position measurement
(VISION_POSITION_ESTIMATE) stamped with its capture time. No I/O: the daemon feeds it.

Data flow per tick (paper Fig. 5):
  gyro/accel/mag -> AttitudeEstimator -> q
  accel, q -> a_world = R(q) f + g e3 (eq. 1) -> PositionObserver (eq. 7-10) -> p, v
  Commander -> p_c -> ReferenceModel (eq. 15) -> p_R, v_R, a_R
  (p_R, v_R, a_R, p, v) -> error controller (eq. 16) + NDI (eq. 11-14) -> q_sp, T
  gyro -> GyroFilter (IMU_GYRO_*) -> rates; (q, q_sp, rates) -> AttitudeController
  -> torque -> Mixer -> motor commands
"""

from __future__ import annotations

import math
from typing import NamedTuple

from autopilot_shim.attitude_control import AttitudeController, AttitudeControlParams
from autopilot_shim.attitude_estimator import (
    AttitudeEstimator,
    KinematicAcceleration,
    MahonyParams,
)
from autopilot_shim.commander import Commander, CommanderParams, EstimateStatus
from autopilot_shim.control_mode import ResetPolicy, control_mode
from autopilot_shim.imu_filter import GyroFilter, GyroFilterParams
from autopilot_shim.imu_integrator import ImuIntegrator
from autopilot_shim.mixer import Mixer, Rotor
from autopilot_shim.ndi import NdiController, NdiParams
from autopilot_shim.observer import (
    HeightObserver,
    KalmanNoise,
    ObserverParams,
    PositionObserver,
)
from autopilot_shim.params import ParamStore
from autopilot_shim.quat import quat_yaw, rotate_body_to_world
from autopilot_shim.reference_model import ReferenceModel, ReferenceModelParams, RefState
from vision.time_offset import OnlineDelayEstimator, OnlineDelayParams

G_MPS2 = 9.80665
Vec3 = tuple[float, float, float]


class SensorInput(NamedTuple):
    """One HIL_SENSOR sample (body FRD, SI units; mag only valid when ``mag_new``).

    Immutable; a named tuple rather than a frozen dataclass: one is made per 1 kHz tick,
    and a frozen dataclass's ``__init__`` (one ``object.__setattr__`` per field) cost
    several times a tuple's."""

    time_usec: int
    accel_frd_mps2: Vec3
    gyro_frd_rad_s: Vec3
    mag_frd_gauss: Vec3
    mag_new: bool
    pressure_alt_m: float
    baro_new: bool
    abs_pressure_hpa: float = float("nan")
    temperature_degc: float = float("nan")


def _deg(p: ParamStore, name: str) -> float:
    return math.radians(p[name])


def mahony_params(p: ParamStore) -> MahonyParams:
    """Attitude estimator parameters from ATT_*."""
    return MahonyParams(kp=p["ATT_W_ACC"], ki=p["ATT_W_GYRO_BIAS"], mag_kp=p["ATT_W_MAG"],
                        kp_align=p["ATT_W_ALIGN"], ki_align=p["ATT_W_BIAS_ALN"])


def observer_params(p: ParamStore) -> ObserverParams:
    """Observer parameters from OBS_*."""
    return ObserverParams(
        poles_xy_rad_s=(p["OBS_XY_P1"], p["OBS_XY_P2"], p["OBS_XY_P3"]),
        poles_z_rad_s=(p["OBS_Z_P1"], p["OBS_Z_P2"], p["OBS_Z_P3"]),
        timeout_s=p["OBS_TIMEOUT"],
        delay_compensation=bool(p.get_int("OBS_DELAY_COMP")),
        kalman=(KalmanNoise(p["OBS_KF_ACC_NSD"], p["OBS_KF_BIAS_RW"], p["OBS_KF_VIS_STD"],
                            p["OBS_KF_VIS_RATE"]) if p.get_int("OBS_GAIN_MODE") == 1 else None),
    )


#: a change of the in-flight vision delay estimate this large [s] is told (STATUSTEXT)
EV_DELAY_TELL_S = 0.005


def ev_delay_params(p: ParamStore) -> OnlineDelayParams:
    """In-flight vision delay estimation from OBS_EV_DLY_*."""
    return OnlineDelayParams(window_s=p["OBS_EV_DLY_WIN"])


def reference_params(p: ParamStore) -> ReferenceModelParams:
    """Reference model parameters from MPC_REF_*, MPC_ACC_*, MPC_*_VEL_MAX."""
    return ReferenceModelParams(
        omega0_rad_s=p["MPC_REF_W0"], zeta=p["MPC_REF_ZETA"],
        acc_max_xy_mps2=p["MPC_ACC_HOR_MAX"], acc_max_z_mps2=p["MPC_ACC_VERT_MAX"],
        vel_max_xy_mps=p["MPC_XY_VEL_MAX"], vel_max_z_mps=p["MPC_Z_VEL_MAX"],
    )


def max_thrust_n(p: ParamStore) -> float:
    """Sum of the rotors' full-command thrust [N]."""
    return sum(p[f"CA_ROTOR{i}_CT"] for i in range(p.get_int("CA_ROTOR_COUNT")))


def ndi_params(p: ParamStore) -> NdiParams:
    """NDI and error-controller parameters from MPC_* and VEH_MASS_KG."""
    tmax = max_thrust_n(p)
    return NdiParams(
        mass_kg=p["VEH_MASS_KG"], kp_xy=p["MPC_XY_P"], kd_xy=p["MPC_XY_VEL_P"],
        kp_z=p["MPC_Z_P"], kd_z=p["MPC_Z_VEL_P"], tilt_max_rad=_deg(p, "MPC_TILTMAX_AIR"),
        thrust_min_n=p["MPC_THR_MIN"] * tmax, thrust_max_n=p["MPC_THR_MAX"] * tmax,
        ki_xy=p["MPC_XY_I"], ki_z=p["MPC_Z_I"], int_lim_mps2=p["MPC_I_LIM"],
        int_zone_m=p["MPC_I_ZONE"], int_zone_mps=p["MPC_I_ZONE_VEL"],
    )


def attitude_params(p: ParamStore) -> AttitudeControlParams:
    """Attitude and rate loop parameters from MC_* and VEH_I*."""
    return AttitudeControlParams(
        roll_p=p["MC_ROLL_P"], pitch_p=p["MC_PITCH_P"], yaw_p=p["MC_YAW_P"],
        rollrate_p=p["MC_ROLLRATE_P"], rollrate_i=p["MC_ROLLRATE_I"],
        rollrate_d=p["MC_ROLLRATE_D"],
        pitchrate_p=p["MC_PITCHRATE_P"], pitchrate_i=p["MC_PITCHRATE_I"],
        pitchrate_d=p["MC_PITCHRATE_D"],
        yawrate_p=p["MC_YAWRATE_P"], yawrate_i=p["MC_YAWRATE_I"], yawrate_d=p["MC_YAWRATE_D"],
        int_lim=p["MC_RATE_INT_LIM"],
        rate_max_rad_s=(_deg(p, "MC_ROLLRATE_MAX"), _deg(p, "MC_ROLLRATE_MAX"),
                        _deg(p, "MC_YAWRATE_MAX")),
        ixx_kgm2=p["VEH_IXX"], iyy_kgm2=p["VEH_IYY"], izz_kgm2=p["VEH_IZZ"],
    )


def commander_params(p: ParamStore) -> CommanderParams:
    """Commander parameters from MIS_*, MPC_LAND_SPEED, COM_*, RTL_*, NAV_ACC_RAD and the
    reference model's MPC_XY_VEL_MAX, MPC_ACC_HOR_MAX, MPC_REF_*."""
    return CommanderParams(
        takeoff_alt_m=p["MIS_TAKEOFF_ALT"], land_speed_mps=p["MPC_LAND_SPEED"],
        disarm_after_land_s=p["COM_DISARM_LAND"], offboard_loss_s=p["COM_OF_LOSS_T"],
        offboard_land_s=p["COM_OF_LAND_T"], rtl_alt_m=p["RTL_RETURN_ALT"],
        acceptance_m=p["NAV_ACC_RAD"], pos_loss_land_s=p["COM_POS_LAND_T"],
        xy_vel_max_mps=p["MPC_XY_VEL_MAX"], xy_acc_max_mps2=p["MPC_ACC_HOR_MAX"],
        ref_omega0_rad_s=p["MPC_REF_W0"], ref_zeta=p["MPC_REF_ZETA"])


def gyro_filter_params(p: ParamStore) -> GyroFilterParams:
    """Gyro filters for the rate loop from IMU_GYRO_*."""
    return GyroFilterParams(
        cutoff_hz=p["IMU_GYRO_CUTOFF"], notch_hz=p["IMU_GYRO_NF0_FRQ"],
        notch_bw_hz=p["IMU_GYRO_NF0_BW"], dynamic_notch=p.get_int("IMU_GYRO_DNF_EN"),
        dnf_bw_hz=p["IMU_GYRO_DNF_BW"], fft_len=p.get_int("IMU_GYRO_FFT_LEN"),
        fft_min_hz=p["IMU_GYRO_FFT_MIN"], fft_max_hz=p["IMU_GYRO_FFT_MAX"],
        fft_snr=p["IMU_GYRO_FFT_SNR"])


def baro_poles(p: ParamStore) -> tuple[float, float, float]:
    """Poles of the baro height observer from OBS_BARO_P*."""
    return (p["OBS_BARO_P1"], p["OBS_BARO_P2"], p["OBS_BARO_P3"])


def mixer_from_params(p: ParamStore) -> Mixer:
    """Mixer from PX4's CA_ROTORn_* geometry."""
    rotors = [Rotor(px_m=p[f"CA_ROTOR{i}_PX"], py_m=p[f"CA_ROTOR{i}_PY"],
                    km_m=p[f"CA_ROTOR{i}_KM"], ct_n=p[f"CA_ROTOR{i}_CT"])
              for i in range(p.get_int("CA_ROTOR_COUNT"))]
    return Mixer(rotors, thr_mdl_fac=p["THR_MDL_FAC"])


class FlightCore:
    """Everything the flight controller computes at 1 kHz (see module docstring)."""

    def __init__(self, params: ParamStore) -> None:
        self.params = params
        self.att = AttitudeEstimator(mahony_params(params))
        self.obs = PositionObserver(observer_params(params))
        self.hgt = HeightObserver(baro_poles(params))
        self._dr_usec = int(params["OBS_DR_TOUT"] * 1e6)
        # the vision stamps' lag [us]: OBS_EV_DELAY, or what OBS_EV_DLY_EST finds in flight
        self.ev_delay = OnlineDelayEstimator(ev_delay_params(params))
        self._ev_est = bool(params.get_int("OBS_EV_DLY_EST"))
        self._ev_delay_fixed_usec = int(round(params["OBS_EV_DELAY"] * 1e3))
        self._ev_told_s = math.nan  # the estimate last told in a STATUSTEXT [s]
        # OBS_FUSION = 0 (for comparison): no fusion, the controller flies on the last position
        # input held and its finite difference between inputs: (capture time [us], position
        # [m], velocity [m/s], reset counter) of the last accepted input
        self._fusion = bool(params.get_int("OBS_FUSION"))
        self._raw: tuple[int, Vec3, Vec3, int] | None = None
        self.ref = ReferenceModel(reference_params(params))
        self.ndi = NdiController(ndi_params(params))
        self.attctl = AttitudeController(attitude_params(params))
        self.mixer = mixer_from_params(params)
        self.commander = Commander(commander_params(params))
        self.n_motors = len(self.mixer.rotors)
        self._max_thrust_n = max_thrust_n(params)
        self.motors: tuple[float, ...] = (0.0,) * self.n_motors
        self.time_usec = 0
        self.last_ref: RefState | None = None
        self.last_thrust_n = 0.0
        self.last_q_sp: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
        self.accel_ned_mps2: Vec3 = (0.0, 0.0, 0.0)
        self.pressure_alt_m = math.nan
        self.last_sensor: SensorInput | None = None
        #: sim time of the newest barometer sample [us] (-1: none yet)
        self.baro_time_usec = -1
        # every IMU sample integrated, for the telemetry's interval means (anti-aliasing)
        self.imu_integrator = ImuIntegrator()
        # the rate loop flies on the filtered gyro; the estimators integrate the raw one
        self.gyro_filter = GyroFilter(gyro_filter_params(params))
        self.rates_filtered_frd_rad_s: Vec3 = (0.0, 0.0, 0.0)
        # which of the reference, the NDI and the rate integrators restart, tick by tick
        self.resets = ResetPolicy()
        # Kinematic acceleration for the attitude estimator's tilt reference (ATT_ACC_COMP_T)
        self.acc_comp = KinematicAcceleration(params["ATT_ACC_COMP_T"])

    def apply_params(self) -> None:
        """Push the current parameter values into the running cores (state kept): the
        paper's online tuning over the parameter protocol."""
        p = self.params
        self.att.set_params(mahony_params(p))
        self.obs.set_params(observer_params(p))
        self.hgt.set_poles(baro_poles(p))
        self._dr_usec = int(p["OBS_DR_TOUT"] * 1e6)
        self._ev_est = bool(p.get_int("OBS_EV_DLY_EST"))
        self._ev_delay_fixed_usec = int(round(p["OBS_EV_DELAY"] * 1e3))
        if ev_delay_params(p) != self.ev_delay.params:
            self.ev_delay = OnlineDelayEstimator(ev_delay_params(p))
        self._fusion = bool(p.get_int("OBS_FUSION"))
        self.ref.set_params(reference_params(p))
        self.ndi.set_params(ndi_params(p))
        self.attctl.set_params(attitude_params(p))
        mixer = mixer_from_params(p)
        if len(mixer.rotors) == self.n_motors:
            self.mixer = mixer
        self.commander.set_params(commander_params(p))
        self.acc_comp.set_params(p["ATT_ACC_COMP_T"])
        self.gyro_filter.set_params(gyro_filter_params(p))

    @property
    def vision_ok(self) -> bool:
        """The observer has a fresh position measurement (not coasting)."""
        return self.obs.valid and not self.obs.coasting

    @property
    def xy_ok(self) -> bool:
        """x/y can be controlled: vision, or IMU dead reckoning for at most OBS_DR_TOUT."""
        obs = self.obs
        if not obs.valid:
            return False
        if not obs.coasting:
            return True
        last = obs.last_measurement_usec
        return last is not None and self.time_usec - last <= self._dr_usec

    def estimate(self) -> tuple[Vec3, Vec3]:
        """The position [m] and velocity [m/s] (NED) the controller flies on: the observer's,
        with the height from the baro observer (plus the vision offset carried over) when
        there is no fresh vision height. With OBS_FUSION = 0 and fresh vision: the last
        position input held and the finite difference of the last two (no IMU)."""
        return self._estimate(self.vision_ok)

    def _estimate(self, vision_ok: bool) -> tuple[Vec3, Vec3]:
        """:meth:`estimate` with :attr:`vision_ok` already known (the tick reads it once)."""
        if not self._fusion and self._raw is not None and vision_ok:
            return self._raw[1], self._raw[2]
        obs, h = self.obs, self.hgt
        p, v = obs.pos_ned_m, obs.vel_ned_mps
        if vision_ok or not h.valid:
            return p, v
        return (p[0], p[1], h.z_ned_m), (v[0], v[1], h.vz_ned_mps)

    def status(self) -> EstimateStatus:
        """Estimator health and state for the commander's checks."""
        vision_ok = self.vision_ok
        p, v = self._estimate(vision_ok)
        return self._status(p, v, vision_ok)

    def _status(self, p: Vec3, v: Vec3, vision_ok: bool) -> EstimateStatus:
        """:meth:`status` from the estimate ``p``, ``v`` and :attr:`vision_ok` of now."""
        att = self.att
        return EstimateStatus(
            attitude_ok=att.converged,
            position_ok=vision_ok,
            pos_ned_m=p,
            vel_ned_mps=v,
            yaw_rad=quat_yaw(att.q_wxyz),
            height_ok=vision_ok or self.hgt.valid,
            time_usec=self.time_usec,
        )

    @property
    def ev_delay_usec(self) -> int:
        """The vision stamps' lag [us] taken off each stamp: the in-flight estimate when
        OBS_EV_DLY_EST = 1 and one has been found, else OBS_EV_DELAY."""
        if self._ev_est and math.isfinite(self.ev_delay.delay_s):
            return int(round(self.ev_delay.delay_s * 1e6))
        return self._ev_delay_fixed_usec

    def position_input(self, capture_time_usec: int, pos_ned_m: Vec3, reset_counter: int,
                       q_wxyz: tuple[float, float, float, float] | None = None) -> bool:
        """A position measurement (vision or mocap) stamped ``capture_time_usec`` [us] by
        its sender; applied at the stamp minus :attr:`ev_delay_usec`. ``q_wxyz``: the
        vision's attitude (body to NED) for the in-flight delay estimate, if it sent one."""
        if self._ev_est and q_wxyz is not None:
            self.ev_delay.add_vision(capture_time_usec, q_wxyz, reset_counter)
        capture_time_usec = int(capture_time_usec) - self.ev_delay_usec
        ok = self.obs.add_position(capture_time_usec, pos_ned_m, reset_counter)
        if ok:
            prev = self._raw
            p = (float(pos_ned_m[0]), float(pos_ned_m[1]), float(pos_ned_m[2]))
            v: Vec3 = (0.0, 0.0, 0.0)
            gap_usec = capture_time_usec - prev[0] if prev is not None else 0
            if (prev is not None and prev[3] == reset_counter
                    and 0 < gap_usec <= self.obs.params.timeout_s * 1e6):
                dt = gap_usec * 1e-6
                v = ((p[0] - prev[1][0]) / dt, (p[1] - prev[1][1]) / dt,
                     (p[2] - prev[1][2]) / dt)
            self._raw = (int(capture_time_usec), p, v, reset_counter)
        return ok

    def tick(self, s: SensorInput) -> tuple[float, ...]:
        """One 1 kHz step; returns motor commands in [0, 1] (all 0 when disarmed)."""
        dt = (s.time_usec - self.time_usec) * 1e-6 if self.time_usec else 0.001
        if not (0.0 < dt < 0.1):
            dt = 0.001
        self.time_usec = s.time_usec
        self.last_sensor = s
        self.imu_integrator.update(dt, s.time_usec, s.accel_frd_mps2, s.gyro_frd_rad_s)
        if self._ev_est:
            ev = self.ev_delay
            ev.add_gyro(s.time_usec, dt, s.gyro_frd_rad_s)
            d = ev.update(s.time_usec)
            if math.isfinite(d) and not abs(d - self._ev_told_s) < EV_DELAY_TELL_S:
                self._ev_told_s = d
                self.commander.events.append(f"Vision delay {d * 1e3:.0f} ms (found in flight)")
        g_f = self.gyro_filter.update(dt, s.gyro_frd_rad_s)
        if s.baro_new:
            self.baro_time_usec = s.time_usec
            self.pressure_alt_m = s.pressure_alt_m
        cmd = self.commander
        att = self.att
        att.update(dt, s.gyro_frd_rad_s, s.accel_frd_mps2, s.mag_frd_gauss if s.mag_new else None,
                   acc_ned_mps2=self.acc_comp.acc_ned_mps2, aligning=not cmd.armed,
                   use_accel=not (cmd.controller_active and not self.xy_ok))
        q = att.q_wxyz
        bias = att.gyro_bias_frd_rad_s
        rates: Vec3 = (g_f[0] - bias[0], g_f[1] - bias[1], g_f[2] - bias[2])
        self.rates_filtered_frd_rad_s = rates
        # Eq. 1: specific force rotated into the world frame plus gravity.
        f = rotate_body_to_world(q, s.accel_frd_mps2)
        a_w = (f[0], f[1], f[2] + G_MPS2)
        self.accel_ned_mps2 = a_w
        obs = self.obs
        obs.predict(dt, s.time_usec, a_w)
        fresh = obs.valid and not obs.coasting
        # on the ground the height reference follows the barometer's drift; with fresh
        # vision the baro height carries the vision height's offset
        self.hgt.update(dt, a_w[2], s.pressure_alt_m if s.baro_new else None,
                        cmd.landed and not cmd.controller_active,
                        obs.pos_ned_m[2] if fresh else None)
        self.acc_comp.update(dt, obs.vel_ned_mps, fresh and cmd.armed)
        # the observers do not change again this tick: their estimate and health once
        pos, vel = est_pos, est_vel = self._estimate(fresh)
        xy_ok = self.xy_ok
        acc_sp = cmd.acceleration_target()
        target = cmd.attitude_target()
        mode = control_mode(cmd.armed, cmd.controller_active, cmd.xy_free, xy_ok,
                            acc_sp is not None, target is not None)
        resets = self.resets.step(mode)
        if resets.start:
            self.ref.reset(pos, vel)
            self.ndi.reset()
            self.attctl.reset_integrators()
        if not mode.active:
            if self.last_ref is not None:
                cmd.update(dt, self._status(est_pos, est_vel, fresh), self.last_ref.pos_ned_m)
            self.motors = (0.0,) * self.n_motors
            return self.motors
        if resets.hold_xy:
            # No x/y control (ALTCTL, height-only setpoints, no position): level flight on
            # the height; the x/y reference rides on the vehicle for a jump-free return.
            if not xy_ok:
                vel = (0.0, 0.0, vel[2])  # no x/y velocity to damp with
            self.ref.hold_xy(pos, vel)
            self.ndi.reset_xy()
        if acc_sp is None:
            ref = self.ref.update(dt, cmd.pos_cmd_ned_m, cmd.speed_limits_mps())
            if not mode.xy_controlled:
                # sticks: a horizontal acceleration in the heading frame (as ALTCTL)
                ax, ay = cmd.manual_acceleration_ned(self.time_usec, quat_yaw(att.q_wxyz))
                ref = RefState((pos[0], pos[1], ref.pos_ned_m[2]),
                               (vel[0], vel[1], ref.vel_ned_mps[2]),
                               (ax, ay, ref.acc_ned_mps2[2]))
        else:  # OFFBOARD acceleration: the pseudo-control is the setpoint itself (eq. 16)
            ref = RefState(pos, vel, acc_sp)
        self.last_ref = ref
        if target is None:
            sp = self.ndi.update(dt, ref, pos, vel, cmd.yaw_sp_rad)
            q_sp, thrust_n = sp.q_wxyz, sp.thrust_n
        else:  # OFFBOARD attitude control: SET_ATTITUDE_TARGET straight to the attitude loop
            q_sp, thrust_n = target.q_wxyz, target.thrust_norm * self._max_thrust_n
        if resets.follow:  # the reference is not flown: it restarts on the vehicle
            self.ref.reset(pos, vel)
        self.last_thrust_n = thrust_n
        self.last_q_sp = q_sp
        torque = self.attctl.update(dt, q, q_sp, rates)
        self.motors = self.mixer.mix(thrust_n, torque)
        cmd.update(dt, self._status(est_pos, est_vel, fresh), ref.pos_ned_m)
        if not cmd.armed or not cmd.controller_active:
            self.motors = (0.0,) * self.n_motors
        return self.motors
