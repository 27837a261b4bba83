"""The 6-DOF plant on JSBSim: rigid body, atmosphere, ground contact, wind and turbulence.

``JsbsimPlant.step(dt_s, rotor_thrust_n, yaw_torque_nm, push_ned_n)`` applies the rotor
forces, their summed reaction torque and a disturbance force (local NED, at the CG) as
JSBSim external reactions and advances JSBSim by one 1 ms frame. ``truth()`` returns the
state in the local NED frame whose origin is the start position on the ground.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import jsbsim

from sim.airframe import Airframe
from sim.jsbsim_model import FT_PER_M, LBS_PER_N, LBSFT_PER_NM, write_aircraft

PA_PER_PSF = 47.880258889
KELVIN_PER_RANKINE = 5.0 / 9.0
# Geodetic position and air data change slowly at multirotor speeds (1 cm of climb is
# 0.12 Pa): read them from JSBSim every 10 ms rather than every 1 ms step.
SLOW_EVERY = 10
G0_MPS2 = 9.80665


@dataclass(frozen=True)
class GeoOrigin:
    """Home: WGS84 latitude/longitude [deg] and ground altitude above mean sea level [m]."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0


@dataclass(frozen=True)
class WindConfig:
    """Steady wind [m/s] toward NED axes, MIL-F-8785C low-altitude turbulence
    (:mod:`sim.turbulence`), cosine gusts.

    turbulence_wind_at_6m_mps: the spec's "wind speed at 20 ft" W20 [m/s], which sets the
        turbulence's intensities below 1000 ft;
    turbulence_severity: 0 turns the turbulence off; 1..7 is the spec's
        probability-of-exceedance index, which sets only the medium/high-altitude
        intensities (above 1000 ft over the ground, not modelled): at the heights flown
        here every index > 0 gives the same turbulence."""

    steady_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    turbulence_wind_at_6m_mps: float = 0.0
    turbulence_severity: int = 0

    @property
    def turbulent(self) -> bool:
        """True when the scenario has turbulence."""
        return self.turbulence_severity > 0 and self.turbulence_wind_at_6m_mps > 0.0


class Truth(NamedTuple):
    """Ground truth at one instant (local NED frame, body FRD, SI units)."""

    time_usec: int
    pos_ned_m: tuple[float, float, float]
    vel_ned_mps: tuple[float, float, float]
    q_wxyz: tuple[float, float, float, float]
    rates_frd_rad_s: tuple[float, float, float]
    specific_force_frd_mps2: tuple[float, float, float]
    accel_ned_mps2: tuple[float, float, float]
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    pressure_pa: float
    temperature_degc: float
    on_ground: bool


def quat_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX Euler angles [rad] to the body-to-NED quaternion [w, x, y, z]."""
    cr, sr = math.cos(roll * 0.5), math.sin(roll * 0.5)
    cp, sp = math.cos(pitch * 0.5), math.sin(pitch * 0.5)
    cy, sy = math.cos(yaw * 0.5), math.sin(yaw * 0.5)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


class JsbsimPlant:
    """JSBSim rigid body driven by rotor forces; see module docstring for the contract."""

    DT_S = 0.001

    def __init__(
        self,
        af: Airframe,
        origin: GeoOrigin | None = None,
        wind: WindConfig | None = None,
        seed: int = 0,
        yaw0_rad: float = 0.0,
        workdir: Path | None = None,
        wrench: bool = False,
    ) -> None:
        self.af = af
        self.origin = origin or GeoOrigin()
        self._tmp = None
        if workdir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="monoflight-jsbsim-")
            workdir = Path(self._tmp.name)
        write_aircraft(af, workdir, wrench)
        fdm = jsbsim.FGFDMExec(str(workdir))
        fdm.set_debug_level(0)
        fdm.set_aircraft_path("aircraft")
        fdm.set_engine_path("engine")
        fdm.set_systems_path("systems")
        if not fdm.load_model(af.name):
            raise RuntimeError(f"JSBSim refused the generated model for airframe {af.name!r}")
        fdm.set_dt(self.DT_S)
        fdm["atmosphere/randomseed"] = int(seed) & 0x7FFFFFFF
        fdm["simulation/randomseed"] = int(seed) & 0x7FFFFFFF
        ground_ft = self.origin.alt_m * FT_PER_M
        fdm["ic/lat-geod-deg"] = self.origin.lat_deg
        fdm["ic/long-gc-deg"] = self.origin.lon_deg
        fdm["ic/terrain-elevation-ft"] = ground_ft
        # Start resting on the skids (spring pre-compressed by the weight).
        k = af.gear.spring_n_per_m * 4.0
        rest_m = af.gear.height_below_cg_m - af.mass_kg * G0_MPS2 / k
        fdm["ic/h-agl-ft"] = rest_m * FT_PER_M
        fdm["ic/psi-true-deg"] = math.degrees(yaw0_rad)
        fdm["ic/u-fps"] = 0.0
        fdm["ic/v-fps"] = 0.0
        fdm["ic/w-fps"] = 0.0
        if not fdm.run_ic():
            raise RuntimeError("JSBSim failed to initialise")
        self.fdm = fdm
        self._ground_ft = ground_ft
        self.set_wind(wind or WindConfig())
        self._pos0_neu_ft = (
            fdm["position/from-start-neu-n-ft"],
            fdm["position/from-start-neu-e-ft"],
            fdm["position/h-sl-ft"],
        )
        n = len(af.rotors)
        # Property nodes, looked up once: setting through a node costs a tenth of fdm[name].
        pm = fdm.get_property_manager()

        def node(name: str) -> jsbsim.FGPropertyNode:
            nd = pm.get_node(name)
            if nd is None:
                raise RuntimeError(f"JSBSim model has no property {name}")
            return nd

        self._rotor_nodes = [node(f"external_reactions/rotor{i}/magnitude") for i in range(n)]
        self._yaw_node = node("external_reactions/rotor_yaw/magnitude-lbsft")
        self._push_nodes = [node(f"external_reactions/push_{a}/magnitude")
                            for a in ("north", "east", "down")]
        # wrench=True (a realised vehicle, sim.vehicle): body force at the CG, x/y moment
        self._wrench_nodes = ([node(f"external_reactions/wrench_f{a}/magnitude")
                               for a in ("x", "y", "z")]
                              + [node(f"external_reactions/wrench_m{a}/magnitude-lbsft")
                                 for a in ("x", "y")]) if wrench else []
        self._air_nodes = [node(f"velocities/{c}-aero-fps") for c in ("u", "v", "w")]
        self._gust_nodes = [node(f"atmosphere/gust-{a}-fps") for a in ("north", "east", "down")]
        self.time_usec = 0
        self._push: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._slow: tuple[float, float, float, float, float] = (0.0,) * 5
        self._slow_age = SLOW_EVERY
        self._last_vel = (0.0, 0.0, 0.0)
        self._accel_ned = (0.0, 0.0, 0.0)
        # imu_truth()'s reading of this step, reused by truth() (None: not read yet)
        self._imu_now: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
        # the properties truth() reads every step, as nodes (fdm[name] looks the name up)
        self._truth_nodes = [node(n) for n in (
            "velocities/v-north-fps", "velocities/v-east-fps", "velocities/v-down-fps",
            "position/h-sl-ft", "position/from-start-neu-n-ft", "position/from-start-neu-e-ft",
            "attitude/phi-rad", "attitude/theta-rad", "attitude/psi-rad")]
        self._imu_nodes = [node(n) for n in (
            "accelerations/a-pilot-x-ft_sec2", "accelerations/a-pilot-y-ft_sec2",
            "accelerations/a-pilot-z-ft_sec2", "velocities/p-rad_sec", "velocities/q-rad_sec",
            "velocities/r-rad_sec")]

    def set_wind(self, wind: WindConfig) -> None:
        """Set the steady wind (may be called at any time). The turbulence is the caller's
        (:class:`sim.turbulence.DrydenTurbulence` through :meth:`set_gust_ned`): JSBSim's
        own evaluates the spec at the altitude above sea level (see that module)."""
        fdm = self.fdm
        n, e, d = wind.steady_ned_mps
        fdm["atmosphere/wind-north-fps"] = n * FT_PER_M
        fdm["atmosphere/wind-east-fps"] = e * FT_PER_M
        fdm["atmosphere/wind-down-fps"] = d * FT_PER_M
        fdm["atmosphere/turb-type"] = 0

    def set_gust_ned(self, ned_mps: tuple[float, float, float]) -> None:
        """The turbulence's gust [m/s, NED] from this step on, added to the steady wind and
        any cosine gust (JSBSim's user gust)."""
        for node, v in zip(self._gust_nodes, ned_mps, strict=True):
            node.set_double_value(v * FT_PER_M)

    def gust(self, ned_mps: tuple[float, float, float], rise_s: float, hold_s: float) -> None:
        """Start a JSBSim cosine gust toward ``ned_mps`` (rise, hold, then decay)."""
        fdm = self.fdm
        mag = math.sqrt(sum(c * c for c in ned_mps))
        if mag <= 0.0:
            return
        fdm["atmosphere/cosine-gust/startup-duration-sec"] = rise_s
        fdm["atmosphere/cosine-gust/steady-duration-sec"] = hold_s
        fdm["atmosphere/cosine-gust/end-duration-sec"] = rise_s
        fdm["atmosphere/cosine-gust/magnitude-ft_sec"] = mag * FT_PER_M
        fdm["atmosphere/cosine-gust/frame"] = 2  # 2 = local NED frame
        fdm["atmosphere/cosine-gust/X-velocity-ft_sec"] = ned_mps[0] / mag
        fdm["atmosphere/cosine-gust/Y-velocity-ft_sec"] = ned_mps[1] / mag
        fdm["atmosphere/cosine-gust/Z-velocity-ft_sec"] = ned_mps[2] / mag
        fdm["atmosphere/cosine-gust/start"] = 1

    def step(
        self,
        rotor_thrust_n: list[float],
        yaw_torque_nm: float,
        push_ned_n: tuple[float, float, float] = (0.0, 0.0, 0.0),
        force_frd_n: tuple[float, float, float] | None = None,
        moment_frd_nm: tuple[float, float, float] | None = None,
    ) -> None:
        """Apply rotor forces [N], summed yaw torque [N m] and a NED push [N]; advance 1 ms.

        With ``wrench=True``: ``force_frd_n`` [N] at the CG and ``moment_frd_nm`` [N m]
        (x and y; the z moment is ``yaw_torque_nm``), both body FRD, as well."""
        if self._wrench_nodes and force_frd_n is not None and moment_frd_nm is not None:
            nodes = self._wrench_nodes
            for j in range(3):
                nodes[j].set_double_value(force_frd_n[j] * LBS_PER_N)
            nodes[3].set_double_value(moment_frd_nm[0] * LBSFT_PER_NM)
            nodes[4].set_double_value(moment_frd_nm[1] * LBSFT_PER_NM)
        for node, f in zip(self._rotor_nodes, rotor_thrust_n, strict=True):
            node.set_double_value(f * LBS_PER_N)
        self._yaw_node.set_double_value(yaw_torque_nm * LBSFT_PER_NM)
        if push_ned_n != self._push:  # usually zero: skip three property writes per step
            for node, f in zip(self._push_nodes, push_ned_n, strict=True):
                node.set_double_value(f * LBS_PER_N)
            self._push = push_ned_n
        self.fdm.run()
        self.time_usec += 1000
        self._imu_now = None

    def imu_truth(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """Just what the IMU needs, cheaply: (specific force FRD [m/s^2], rates FRD [rad/s])."""
        m = 1.0 / FT_PER_M
        ax, ay, az, p, q, r = self._imu_nodes
        imu = ((ax.get_double_value() * m, ay.get_double_value() * m,
                az.get_double_value() * m),
               (p.get_double_value(), q.get_double_value(), r.get_double_value()))
        self._imu_now = imu
        return imu

    def air_velocity_frd_mps(self) -> tuple[float, float, float]:
        """The body's velocity relative to the air at the CG [m/s, body FRD] (wind and
        turbulence included)."""
        m = 1.0 / FT_PER_M
        u, v, w = self._air_nodes
        return (u.get_double_value() * m, v.get_double_value() * m, w.get_double_value() * m)

    @property
    def air_data(self) -> tuple[float, float]:
        """(static pressure [Pa], temperature [degC]) as of the last 10 ms refresh."""
        return self._slow[2], self._slow[3]

    def truth(self) -> Truth:
        """The current ground truth (see :class:`Truth`); call it once per step."""
        fdm = self.fdm
        m = 1.0 / FT_PER_M
        vn, ve, vd, h, pn, pe, phi, theta, psi = self._truth_nodes
        vel = (
            vn.get_double_value() * m,
            ve.get_double_value() * m,
            vd.get_double_value() * m,
        )
        lv = self._last_vel
        inv_dt = 1.0 / self.DT_S
        self._accel_ned = ((vel[0] - lv[0]) * inv_dt, (vel[1] - lv[1]) * inv_dt,
                           (vel[2] - lv[2]) * inv_dt)
        self._last_vel = vel
        h_ft = h.get_double_value()
        pos = (
            (pn.get_double_value() - self._pos0_neu_ft[0]) * m,
            (pe.get_double_value() - self._pos0_neu_ft[1]) * m,
            -(h_ft - self._ground_ft) * m,
        )
        self._slow_age += 1
        if self._slow_age >= SLOW_EVERY:
            self._slow_age = 0
            self._slow = (fdm["position/lat-geod-deg"], fdm["position/long-gc-deg"],
                          fdm["atmosphere/P-psf"] * PA_PER_PSF,
                          fdm["atmosphere/T-R"] * KELVIN_PER_RANKINE - 273.15,
                          float(fdm["contact/unit/WOW"] or fdm["contact/unit[1]/WOW"]
                                or fdm["contact/unit[2]/WOW"] or fdm["contact/unit[3]/WOW"]))
        lat, lon, pressure, temperature, wow = self._slow
        q = quat_from_euler(phi.get_double_value(), theta.get_double_value(),
                            psi.get_double_value())
        if q[0] < 0.0:  # one hemisphere: JSBSim reports psi in [0, 2 pi)
            q = (-q[0], -q[1], -q[2], -q[3])
        # the same properties as imu_truth() reads, of the same step: its reading when taken
        sf, rates = self._imu_now if self._imu_now is not None else self.imu_truth()
        return Truth(
            time_usec=self.time_usec,
            pos_ned_m=pos,
            vel_ned_mps=vel,
            q_wxyz=q,
            rates_frd_rad_s=rates,
            specific_force_frd_mps2=sf,
            accel_ned_mps2=self._accel_ned,
            lat_deg=lat,
            lon_deg=lon,
            alt_msl_m=h_ft * m,
            pressure_pa=pressure,
            temperature_degc=temperature,
            on_ground=bool(wow),
        )

    def close(self) -> None:
        """Remove the generated aircraft files."""
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None
