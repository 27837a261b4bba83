"""The realism model: sensor effects of a real vehicle, configured by a profile
(``worlds/*.json``, schema ``wire/schemas/realism.schema.json``).

A profile gives every figure as ``{"value": ..., "unit": ..., "source": ...}``: the schema
checks that the unit is the one the field expects and that a source is named, so an invalid
profile is refused naming its field (``worlds/x.json: imu.clipping.accel_full_scale.unit:
'm/s^2' was expected``). Each effect group has its own ``enabled`` switch, so an ablation
can switch one effect off alone.

``--realism ideal`` (:data:`IDEAL`, ``--world ideal``) is no profile at all: the sensors are
exactly :mod:`sim.sensors`' (bit-identical streams on a seed). The realistic world
(:data:`DEFAULT_PROFILE`) is the default of every ``sitl`` run and of ``docker compose up``;
``--world ideal|real`` is the simple switch, ``--realism`` names a profile
(:func:`resolve_world`). A scenario's ``world`` field names the kind of ground
(indoor/outdoor), not this.

IMU (:class:`RealisticImu`, wrapping :class:`sim.sensors.Imu`): per 1 ms step the truth at
the CG (specific force, rates) is carried to the IMU's mount (lever arm: ``alpha x r +
w x (w x r)``, alpha from the rates' difference), rotor vibration is added at the part's
internal rate from each rotor's own shaft angle (integrated from the plant's rotor speeds),
then the part's errors (mounting misalignment, scale factor and cross-axis coupling, gyro
g-sensitivity, Gauss-Markov bias), full-scale clipping, the part's digital low-pass at the
internal rate, and decimation to the 1 kHz output (the newest filtered sample: what is
above the output's Nyquist frequency aliases). The airframe's white noise and random-walk
bias (datasheet output figures) are added last, by the wrapped :class:`sim.sensors.Imu`.

Barometer (:class:`RealisticBaro`, wrapping :class:`sim.sensors.Barometer`): propwash
noise growing with the rotors' thrust, a static-pressure error with the airspeed, dropouts.

Magnetometer (:mod:`sim.mag_realism`, the profile's optional ``mag`` section): the hard and
soft iron a calibration leaves, and interference linear in the motors' current.

Every random draw comes from a generator the caller seeds from the sim's seed: the same
seed gives the same streams bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sim.airframe import resolve_data_file
from sim.camera_realism import (
    CAMERA_EFFECTS,
    CameraRealism,
    GroundRealism,
    camera_from_dict,
    camera_without,
    ground_from_dict,
)
from sim.mag_realism import MAG_EFFECTS, MagRealism, mag_from_dict, mag_without
from sim.sensors import Barometer, Imu
from sim.vehicle import EFFECTS as VEHICLE_EFFECTS
from sim.vehicle import VehicleRealism, vehicle_from_dict
from wire.config import ConfigError, load_validated

Vec3 = tuple[float, float, float]

#: ``--realism`` value meaning no realism model (today's sensors).
IDEAL = "ideal"
#: Where profiles named without a path live (package data ``sim/worlds``, see pyproject).
PROFILE_DIR = "worlds"
#: The realistic world's profile: the default of every ``sitl`` run and of the compose stack.
DEFAULT_PROFILE = "pelican_real"
#: ``--world`` (the simple switch): its names and the ``--realism`` reference each gives.
WORLDS = {"ideal": IDEAL, "real": DEFAULT_PROFILE}


def resolve_world(world: str | None, realism: str | None,
                  default_world: str = "real") -> str:
    """The ``--realism`` reference that ``--world`` and ``--realism`` together give:
    ``default_world``'s profile (:data:`WORLDS`; ``real``, the realistic world
    :data:`DEFAULT_PROFILE`, for every ``sitl`` command) when neither is given, ``--world``'s
    when only it is, ``--realism`` when given. ``--world ideal`` with a profile, or
    ``--world real`` with ``--realism ideal``, contradict each other: a :class:`ConfigError`
    naming both options. An unknown ``--world`` names the choices."""
    for w in (world, default_world):
        if w is not None and w not in WORLDS:
            raise ConfigError(f"--world {w!r}: expected one of {', '.join(WORLDS)} "
                              "(a named or custom profile: --realism NAME|PROFILE.json)")
    if realism is None:
        return WORLDS[world if world is not None else default_world]
    if world is not None and (world == IDEAL) != (str(realism) == IDEAL):
        raise ConfigError(f"--world {world} contradicts --realism {realism}: give one of "
                          "them (--world ideal|real, or --realism ideal|NAME|PROFILE.json)")
    return str(realism)


def add_world_args(p: Any, default_world: str = "real") -> None:
    """``--world ideal|real`` and ``--realism ideal|NAME|PROFILE.json`` on the argparse
    parser ``p``, both defaulting to None: :func:`resolve_world` (given the same
    ``default_world``) decides which world flies."""
    p.add_argument("--world", default=None, choices=list(WORLDS),
                   help=f"the world (default {default_world}): real, the realism profile "
                        f"worlds/{DEFAULT_PROFILE}.json (IMU, barometer, camera, vehicle "
                        "effects), or ideal (datasheet sensor noise only, the nominal plant: "
                        "for debugging)")
    p.add_argument("--realism", default=None, metavar="ideal|NAME|PROFILE.json",
                   help="the world as a realism profile instead: ideal (= --world ideal), a "
                        f"profile in worlds/ by name ({DEFAULT_PROFILE} = --world real) or a "
                        "profile file (schema wire/schemas/realism.schema.json)")


def _v(d: dict[str, Any]) -> float:
    return float(d["value"])


def _v3(d: dict[str, Any]) -> Vec3:
    v = d["value"]
    return (float(v[0]), float(v[1]), float(v[2]))


@dataclass(frozen=True)
class GaussMarkov:
    """First-order Gauss-Markov bias: ``b' = -b / tau + q w`` (q: drive density)."""

    enabled: bool
    accel_random_walk_mps3_per_sqrthz: float
    accel_correlation_time_s: float
    gyro_random_walk_rad_s2_per_sqrthz: float
    gyro_correlation_time_s: float

    @property
    def accel_sigma_mps2(self) -> float:
        """Stationary standard deviation of the accelerometer bias [m/s^2]."""
        return self.accel_random_walk_mps3_per_sqrthz * math.sqrt(
            self.accel_correlation_time_s / 2.0)

    @property
    def gyro_sigma_rad_s(self) -> float:
        """Stationary standard deviation of the gyro bias [rad/s]."""
        return self.gyro_random_walk_rad_s2_per_sqrthz * math.sqrt(
            self.gyro_correlation_time_s / 2.0)


@dataclass(frozen=True)
class Harmonic:
    """One vibration harmonic per rotor: ``order`` x the shaft frequency, peak amplitude per
    body axis at the mount, before the part's filter."""

    order: int
    accel_amplitude_mps2: Vec3
    gyro_amplitude_rad_s: Vec3


@dataclass(frozen=True)
class ImuRealism:
    """The IMU effects of a profile (units in the names; tolerances are fractions)."""

    part: str
    gauss_markov: GaussMarkov
    scale_enabled: bool
    accel_scale_tolerance: float
    gyro_scale_tolerance: float
    cross_axis_enabled: bool
    accel_cross_axis_tolerance: float
    gyro_cross_axis_tolerance: float
    misalignment_enabled: bool
    misalignment_tolerance_rad: float
    g_sensitivity_enabled: bool
    gyro_g_sensitivity_rad_s_per_mps2: float
    clipping_enabled: bool
    accel_full_scale_mps2: float
    gyro_full_scale_rad_s: float
    lever_arm_enabled: bool
    lever_arm_frd_m: Vec3
    vibration_enabled: bool
    harmonics: tuple[Harmonic, ...]
    filter_enabled: bool
    internal_rate_hz: float
    accel_bandwidth_hz: float
    gyro_bandwidth_hz: float
    filter_order: int
    #: the flight stack's accelerometer calibration: the scale error left per axis is
    #: uniform within +-accel_calibrated_tolerance instead of the part's tolerance (the
    #: gyroscope's stays: calibration finds its offsets only); needs ``scale_enabled``
    accel_calibration_enabled: bool = False
    accel_calibrated_tolerance: float = 0.0


@dataclass(frozen=True)
class BaroRealism:
    """The pressure-sensor effects of a profile."""

    part: str
    propwash_enabled: bool
    propwash_noise_at_hover_pa: float
    airspeed_error_enabled: bool
    airspeed_error_coefficient: float
    dropouts_enabled: bool
    dropout_rate_per_s: float
    dropout_duration_s: float


# effect name -> the ImuRealism / BaroRealism flag that switches it (None: the Gauss-Markov
# bias, switched in its own section)
IMU_EFFECT_FLAGS: dict[str, str | None] = {
    "gauss_markov_bias": None, "scale_factor": "scale_enabled",
    "accel_calibration": "accel_calibration_enabled",
    "cross_axis": "cross_axis_enabled", "misalignment": "misalignment_enabled",
    "g_sensitivity": "g_sensitivity_enabled", "clipping": "clipping_enabled",
    "lever_arm": "lever_arm_enabled", "vibration": "vibration_enabled",
    "sensor_filter": "filter_enabled"}
BARO_EFFECT_FLAGS: dict[str, str] = {
    "propwash": "propwash_enabled", "airspeed_error": "airspeed_error_enabled",
    "dropouts": "dropouts_enabled"}


@dataclass(frozen=True)
class RealismProfile:
    """A realism profile: its name, and the IMU and barometer effects; the camera and
    ground effects (:mod:`sim.camera_realism`) when the profile has those sections; the
    rotor and airframe effects (:mod:`sim.vehicle`) when it has a ``vehicle`` section."""

    name: str
    imu: ImuRealism
    baro: BaroRealism
    source: str = ""
    camera: CameraRealism | None = None
    ground: GroundRealism | None = None
    vehicle: VehicleRealism | None = None
    mag: MagRealism | None = None

    def without(self, *effects: str) -> RealismProfile:
        """This profile with the named effects switched off (for ablations and tests):
        ``imu.vibration``, ``imu.clipping``, ..., ``baro.propwash``, ...,
        ``vehicle.battery``, ... (:data:`sim.vehicle.EFFECTS`) or ``vehicle`` (all of them),
        ``mag.hard_iron``, ... (:data:`sim.mag_realism.MAG_EFFECTS`) or ``mag``."""
        from dataclasses import replace

        imu, baro, cam, vehicle = self.imu, self.baro, self.camera, self.vehicle
        mag = self.mag
        imu_flags, baro_flags = IMU_EFFECT_FLAGS, BARO_EFFECT_FLAGS
        for e in effects:
            group, _, name = e.partition(".")
            if group == "imu" and name in imu_flags:
                flag = imu_flags[name]
                off: dict[str, Any] = ({"gauss_markov": replace(imu.gauss_markov, enabled=False)}
                                       if flag is None else {flag: False})
                imu = replace(imu, **off)
            elif group == "baro" and name in baro_flags:
                off = {baro_flags[name]: False}
                baro = replace(baro, **off)
            elif group == "camera" and cam is not None:
                cam = camera_without(cam, name)
            elif group == "vehicle" and (name in VEHICLE_EFFECTS or not name):
                if vehicle is not None:
                    vehicle = vehicle.without(*([name] if name else VEHICLE_EFFECTS))
            elif group == "mag" and (name in MAG_EFFECTS or not name):
                for n in ([name] if name else MAG_EFFECTS):
                    mag = None if mag is None else mag_without(mag, n)
            else:
                raise ValueError(f"unknown realism effect {e!r}")
        return replace(self, imu=imu, baro=baro, camera=cam, vehicle=vehicle, mag=mag)

    def effects(self) -> list[str]:
        """Every effect this profile can switch (``group.name``), in a fixed order: the
        IMU's, the barometer's, the camera's, the vehicle's and the magnetometer's when it
        has those sections."""
        names = [f"imu.{n}" for n in IMU_EFFECT_FLAGS] + [f"baro.{n}" for n in BARO_EFFECT_FLAGS]
        if self.camera is not None:
            names += [f"camera.{n}" for n in CAMERA_EFFECTS]
        if self.vehicle is not None:
            names += [f"vehicle.{n}" for n in VEHICLE_EFFECTS]
        if self.mag is not None:
            names += [f"mag.{n}" for n in MAG_EFFECTS]
        return names

    def expand(self, *effects: str) -> list[str]:
        """The effects named, a group name (``imu``, ``baro``, ``camera``, ``vehicle``, ``mag``)
        standing for all of its effects; an unknown name is a ValueError naming it."""
        known = self.effects()
        out: list[str] = []
        for e in effects:
            group = [k for k in known if k.startswith(e + ".")] if "." not in e else []
            if e not in known and not group:
                raise ValueError(f"realism effect {e!r}: not one of {', '.join(known)} "
                                 "(or a group: imu, baro, camera, vehicle, mag)")
            out += group or [e]
        return out

    def only(self, *effects: str) -> RealismProfile:
        """This profile with every effect off but the named ones (effects or groups, see
        :meth:`expand`): an ablation's row."""
        keep = set(self.expand(*effects))
        return self.without(*[e for e in self.effects() if e not in keep])


def realism_from_dict(data: dict[str, Any], source: str = "<realism>") -> RealismProfile:
    """Validate (schema ``realism``: units and sources checked) and convert a profile."""
    from wire.config import validate

    validate(data, "realism", source)
    i, b = data["imu"], data["baro"]
    gm, sf, ca = i["gauss_markov_bias"], i["scale_factor"], i["cross_axis"]
    mis, gs, cl, la = i["misalignment"], i["g_sensitivity"], i["clipping"], i["lever_arm"]
    vib, flt = i["vibration"], i["sensor_filter"]
    imu = ImuRealism(
        part=i["part"],
        gauss_markov=GaussMarkov(gm["enabled"], _v(gm["accel_random_walk"]),
                                 _v(gm["accel_correlation_time"]), _v(gm["gyro_random_walk"]),
                                 _v(gm["gyro_correlation_time"])),
        scale_enabled=sf["enabled"], accel_scale_tolerance=_v(sf["accel_tolerance"]),
        gyro_scale_tolerance=_v(sf["gyro_tolerance"]),
        cross_axis_enabled=ca["enabled"], accel_cross_axis_tolerance=_v(ca["accel_tolerance"]),
        gyro_cross_axis_tolerance=_v(ca["gyro_tolerance"]),
        misalignment_enabled=mis["enabled"], misalignment_tolerance_rad=_v(mis["tolerance"]),
        g_sensitivity_enabled=gs["enabled"], gyro_g_sensitivity_rad_s_per_mps2=_v(gs["gyro"]),
        clipping_enabled=cl["enabled"], accel_full_scale_mps2=_v(cl["accel_full_scale"]),
        gyro_full_scale_rad_s=_v(cl["gyro_full_scale"]),
        lever_arm_enabled=la["enabled"], lever_arm_frd_m=_v3(la["position_frd"]),
        vibration_enabled=vib["enabled"],
        harmonics=tuple(Harmonic(int(h["order"]["value"]), _v3(h["accel_amplitude"]),
                                 _v3(h["gyro_amplitude"])) for h in vib["harmonics"]),
        filter_enabled=flt["enabled"], internal_rate_hz=_v(flt["internal_rate"]),
        accel_bandwidth_hz=_v(flt["accel_bandwidth"]), gyro_bandwidth_hz=_v(flt["gyro_bandwidth"]),
        filter_order=int(flt["order"]["value"]),
        **_accel_calibration(i.get("accel_calibration")),
    )
    pw, ae, do = b["propwash"], b["airspeed_error"], b["dropouts"]
    baro = BaroRealism(
        part=b["part"], propwash_enabled=pw["enabled"],
        propwash_noise_at_hover_pa=_v(pw["noise_at_hover"]),
        airspeed_error_enabled=ae["enabled"], airspeed_error_coefficient=_v(ae["coefficient"]),
        dropouts_enabled=do["enabled"], dropout_rate_per_s=_v(do["rate"]),
        dropout_duration_s=_v(do["duration"]),
    )
    nyq = 0.5 * imu.internal_rate_hz
    if imu.filter_enabled and max(imu.accel_bandwidth_hz, imu.gyro_bandwidth_hz) >= nyq:
        raise ConfigError(f"{source}: imu.sensor_filter: a bandwidth at or above half the "
                          f"internal rate ({nyq:g} Hz)")
    camera = camera_from_dict(data["camera"]) if "camera" in data else None
    ground = ground_from_dict(data["ground"]) if "ground" in data else None
    if camera is not None and camera.auto_exposure.min_exposure_s >= \
            camera.auto_exposure.max_exposure_s:
        raise ConfigError(f"{source}: camera.auto_exposure: min_exposure must be below "
                          f"max_exposure")
    vehicle = vehicle_from_dict(data["vehicle"]) if "vehicle" in data else None
    mag = mag_from_dict(data["mag"]) if "mag" in data else None
    return RealismProfile(name=data["name"], imu=imu, baro=baro, source=source, camera=camera,
                          ground=ground, vehicle=vehicle, mag=mag)


def _accel_calibration(section: dict[str, Any] | None) -> dict[str, Any]:
    """ImuRealism's calibration fields from a profile's ``imu.accel_calibration`` (absent:
    an uncalibrated part, as profiles before it had)."""
    if section is None:
        return {}
    return {"accel_calibration_enabled": section["enabled"],
            "accel_calibrated_tolerance": _v(section["temperature_coefficient"])
            * _v(section["temperature_change"])}


def select_effects(profile: RealismProfile | None, only: list[str] | tuple[str, ...] = (),
                   off: list[str] | tuple[str, ...] = ()) -> RealismProfile | None:
    """``profile`` with only the ``only`` effects on (all when empty), then the ``off`` ones
    switched off: the ``--realism-only`` / ``--realism-off`` options. An unknown effect, or
    either option without a profile, is a :class:`ConfigError` that names it."""
    if not only and not off:
        return profile
    if profile is None:
        raise ConfigError("--realism-only/--realism-off need a realism profile (--realism NAME)")
    try:
        sel = profile.only(*only) if only else profile
        return sel.without(*sel.expand(*off)) if off else sel
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def profile_path(ref: str | Path) -> Path:
    """Where the profile ``ref`` is: a bare name (``pelican_real``) is
    ``worlds/<name>.json``; anything else a path, found by :func:`resolve_data_file`."""
    s = str(ref)
    if "/" not in s and "\\" not in s and not s.endswith(".json"):
        s = f"{PROFILE_DIR}/{s}.json"
    return resolve_data_file(s)


def load_realism(ref: str | Path | None) -> RealismProfile | None:
    """The profile ``ref`` names (:func:`profile_path`); None for ``ideal`` or None.
    Raises ``ConfigError`` naming the file and the field."""
    if ref is None or str(ref) == IDEAL:
        return None
    path = profile_path(ref)
    return realism_from_dict(load_validated(path, "realism"), str(path))


# ----------------------------------------------------------------------------- the IMU
def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rotation_from_small_angles(a: np.ndarray) -> np.ndarray:
    """The rotation matrix of the rotation vector ``a`` [rad] (Rodrigues)."""
    th = float(np.linalg.norm(a))
    if th == 0.0:
        return np.eye(3)
    k = _skew(a / th)
    return np.eye(3) + math.sin(th) * k + (1.0 - math.cos(th)) * (k @ k)


class RealisticImu:
    """The airframe's IMU (:class:`sim.sensors.Imu`) with a profile's effects in front.

    ``update(dt_s, specific_force_frd_mps2, rates_frd_rad_s, rotor_omega_rad_s)`` takes the
    truth at the CG and the rotors' actual speeds [rad/s]; returns (accel, gyro) as
    :meth:`sim.sensors.Imu.update` does. ``rotor_signs`` (+1/-1, the spin) set each rotor's
    shaft-angle direction. ``rng`` draws the per-seed errors and the Gauss-Markov noise.
    """

    GM_BLOCK = 1000

    def __init__(self, base: Imu, cfg: ImuRealism, rng: np.random.Generator,
                 n_rotors: int, rate_hz: float = 1000.0,
                 vibration_ref_omega_rad_s: float = math.nan) -> None:
        self.base = base
        # the vibration amplitudes are the source's at this rotor speed (the hover's: the
        # source measured at half throttle); each rotor's scales with (omega / ref)^2, as an
        # imbalance force (m e omega^2) and the blade-pass load (thrust, k omega^2) do, so a
        # stopped rotor shakes nothing. NaN: the amplitudes as given at any speed.
        self._vib_ref_omega2 = vibration_ref_omega_rad_s ** 2
        self.cfg = cfg
        self._rng = rng
        self._rate_hz = rate_hz
        u = lambda tol, shape: rng.uniform(-tol, tol, shape)  # noqa: E731
        # per-seed constants, always drawn in this order (so switching one effect off does
        # not change the others' draws)
        mis = u(cfg.misalignment_tolerance_rad, 3)
        s_a, s_g = u(cfg.accel_scale_tolerance, 3), u(cfg.gyro_scale_tolerance, 3)
        c_a, c_g = u(cfg.accel_cross_axis_tolerance, (3, 3)), u(
            cfg.gyro_cross_axis_tolerance, (3, 3))
        g_sign = np.where(rng.random(3) < 0.5, -1.0, 1.0)
        n_h = len(cfg.harmonics)
        phases = rng.uniform(0.0, 2.0 * math.pi, (n_rotors, n_h, 6))
        self.shaft_angle_rad = rng.uniform(0.0, 2.0 * math.pi, n_rotors)
        self._gm_sigma = np.array([cfg.gauss_markov.accel_sigma_mps2] * 3
                                  + [cfg.gauss_markov.gyro_sigma_rad_s] * 3)
        gm0 = rng.standard_normal(6) * self._gm_sigma
        self.misalignment = (rotation_from_small_angles(mis) if cfg.misalignment_enabled
                             else np.eye(3))
        ma = np.eye(3)
        mg = np.eye(3)
        if cfg.scale_enabled:
            if cfg.accel_calibration_enabled and cfg.accel_scale_tolerance > 0.0:
                # what the calibration leaves: the same uniform draw on the narrower
                # interval (no draw of its own, so the other effects' draws stay as they
                # were with the raw part)
                s_a = s_a * (cfg.accel_calibrated_tolerance / cfg.accel_scale_tolerance)
            ma = ma + np.diag(s_a)
            mg = mg + np.diag(s_g)
        if cfg.cross_axis_enabled:
            off = ~np.eye(3, dtype=bool)
            ma = ma + np.where(off, c_a, 0.0)
            mg = mg + np.where(off, c_g, 0.0)
        #: accel and gyro: sensor = M @ (body vector); both include the misalignment
        self.accel_matrix = ma @ self.misalignment
        self.gyro_matrix = mg @ self.misalignment
        #: gyro g-sensitivity [rad/s per m/s^2] on the sensor's own axes
        self.g_sensitivity = (np.diag(cfg.gyro_g_sensitivity_rad_s_per_mps2 * g_sign)
                              if cfg.g_sensitivity_enabled else np.zeros((3, 3)))
        # the combined linear map of the 6-vector (f, w) at the mount to the sensor's
        # 6 channels, applied row-wise: x @ self._lin.T
        lin = np.zeros((6, 6))
        lin[:3, :3] = self.accel_matrix
        lin[3:, 3:] = self.gyro_matrix
        lin[3:, :3] = self.g_sensitivity @ self.accel_matrix
        self._lin_t = lin.T.copy()
        self._lever = cfg.lever_arm_frd_m if cfg.lever_arm_enabled else None
        self._last_rates: Vec3 | None = None
        # vibration: sin(k theta_i + psi) = sin(k theta_i) cos(psi) + cos(k theta_i) sin(psi),
        # so per step two (sub, rotor x harmonic) @ (rotor x harmonic, 6) products
        amp = np.array([[*h.accel_amplitude_mps2, *h.gyro_amplitude_rad_s]
                        for h in cfg.harmonics]).reshape(n_h, 6)
        self._orders = np.array([h.order for h in cfg.harmonics], dtype=float)
        a3 = np.broadcast_to(amp, (n_rotors, n_h, 6))
        self._vib_cos = (a3 * np.cos(phases)).reshape(n_rotors * n_h, 6)
        self._vib_sin = (a3 * np.sin(phases)).reshape(n_rotors * n_h, 6)
        self._vibrate = cfg.vibration_enabled and n_h > 0 and bool(np.any(amp != 0.0))
        # the part's internal rate and its filter, as one block-diagonal state space over the
        # 6 channels, stepped ``sub`` internal samples per output sample in closed form
        self._sub = 1
        if cfg.filter_enabled or self._vibrate:
            self._sub = max(1, int(round(cfg.internal_rate_hz / rate_hz)))
        self._sub_t = np.arange(1, self._sub + 1) / self._sub  # (sub,)
        self._ss = self._filter_matrices(self._sub * rate_hz, cfg.filter_enabled)
        self._state = np.zeros(self._ss[0].shape[0])
        self._settled = False
        self._fast = self._fast_matrix(lin, n_rotors * n_h if self._vibrate else 0)
        # clipping bounds: the linear path is exact while no internal sample can reach full
        # scale (|lin (x + v)| <= |lin|_inf (|x|_inf + sum |v|)), else the explicit path runs
        vib_sum = np.abs(amp).sum(axis=0) * n_rotors if self._vibrate else np.zeros(6)
        self._norm_a = float(np.abs(lin[:3]).sum(axis=1).max())
        self._norm_g = float(np.abs(lin[3:]).sum(axis=1).max())
        self._vib_a = float(vib_sum[:3].max())
        self._vib_g = float(vib_sum[3:].max())
        # Gauss-Markov bias, drawn in blocks
        self._gm = gm0 if cfg.gauss_markov.enabled else np.zeros(6)
        self._gm_rows: list[list[float]] = []
        self._gm_i = 0
        self._buffers()
        # the compiled step, imported here: numba's import costs about half a CPU-second,
        # which only a process that flies the realistic IMU should pay
        from sim.realism_kernels import imu_step

        self._imu_step = imu_step

    @property
    def gauss_markov_bias(self) -> np.ndarray:
        """The current Gauss-Markov bias (accel [m/s^2] x3, gyro [rad/s] x3)."""
        if self._gm_i == 0 or not self._gm_rows:
            return self._gm.copy()
        return np.array(self._gm_rows[self._gm_i - 1])

    def _refill_gm(self, dt_s: float) -> None:
        g = self.cfg.gauss_markov
        tau = np.array([g.accel_correlation_time_s] * 3 + [g.gyro_correlation_time_s] * 3)
        phi = np.exp(-dt_s / tau)
        drive = self._gm_sigma * np.sqrt(1.0 - phi * phi)
        w = self._rng.standard_normal((self.GM_BLOCK, 6)) * drive
        out = np.empty((self.GM_BLOCK, 6))
        from scipy import signal  # here, not at the top (see the filter's import below)

        for c in range(6):  # b[k] = phi b[k-1] + w[k], exactly, as a first-order IIR
            y, _ = signal.lfilter([1.0], [1.0, -phi[c]], w[:, c], zi=[phi[c] * self._gm[c]])
            out[:, c] = y
        self._gm = out[-1].copy()
        self._gm_rows = out.tolist()
        self._gm_i = 0

    def mount_truth(self, dt_s: float, f: Vec3, w: Vec3) -> np.ndarray:
        """The truth at the IMU's mount as a 6-vector (specific force, rates): the lever
        arm's ``alpha x r + w x (w x r)`` added to the CG's specific force."""
        return np.array(self._mount(dt_s, f, w))

    def _mount(self, dt_s: float, f: Vec3, w: Vec3) -> list[float]:
        fx, fy, fz = f
        if self._lever is not None:
            p, q, r = w
            lp, lq, lr = self._last_rates if self._last_rates is not None else w
            ax, ay, az = (p - lp) / dt_s, (q - lq) / dt_s, (r - lr) / dt_s
            rx, ry, rz = self._lever
            # alpha x r
            fx += ay * rz - az * ry
            fy += az * rx - ax * rz
            fz += ax * ry - ay * rx
            # w x (w x r) = w (w . r) - r |w|^2
            wr = p * rx + q * ry + r * rz
            ww = p * p + q * q + r * r
            fx += p * wr - rx * ww
            fy += q * wr - ry * ww
            fz += r * wr - rz * ww
            self._last_rates = w
        return [fx, fy, fz, w[0], w[1], w[2]]

    def _buffers(self) -> None:
        """The work arrays of :meth:`update` (:func:`sim.realism_kernels.imu_step`), made
        once: the chain's input z, the mount truth and bias, the rotor speeds, the output,
        the full-scale bounds; the sines and cosines in z as (sub, rotor, harmonic) views
        for the explicit path."""
        ns, n_rot, n_h = self._state.size, self.shaft_angle_rad.size, self._orders.size
        m = self._sub * n_rot * n_h if self._vibrate else 0
        rows = self._sub if m else 0
        self._z = np.zeros(ns + 12 + 2 * m)
        self._z_sin = self._z[ns + 12:ns + 12 + m].reshape(rows, n_rot, n_h)
        self._z_cos = self._z[ns + 12 + m:].reshape(rows, n_rot, n_h)
        self._x = np.zeros(12)
        self._om = np.zeros(n_rot)
        self._out = np.zeros(6)
        self._bounds = np.array([self._norm_a, self._norm_g, self._vib_a, self._vib_g,
                                 self.cfg.accel_full_scale_mps2, self.cfg.gyro_full_scale_rad_s])

    def update(self, dt_s: float, specific_force_frd_mps2: Vec3, rates_frd_rad_s: Vec3,
               rotor_omega_rad_s: Sequence[float] = ()) -> tuple[Vec3, Vec3]:
        """One 1 ms output sample (accel [m/s^2], gyro [rad/s])."""
        cfg = self.cfg
        xl = self._mount(dt_s, specific_force_frd_mps2, rates_frd_rad_s)
        if cfg.gauss_markov.enabled:
            if self._gm_i >= len(self._gm_rows):
                self._refill_gm(dt_s)
            gml = self._gm_rows[self._gm_i]
            self._gm_i += 1
        else:
            gml = [0.0] * 6
        x = self._x
        x[:] = xl + gml
        om = self._om
        if len(rotor_omega_rad_s) == om.size:
            om[:] = rotor_omega_rad_s
        else:
            k = min(len(rotor_omega_rad_s), om.size)
            om[:k] = rotor_omega_rad_s[:k]
            om[k:] = 0.0
        if not self._settled:  # start settled on the first input (no start-up transient)
            self._state[:] = self._ss[4] @ (x[:6] @ self._lin_t + x[6:])
            self._settled = True
        if self._imu_step(self._fast, self._z, self._state, self.shaft_angle_rad, om, dt_s,
                          self._sub_t, self._orders, self._vibrate, self._vib_ref_omega2,
                          cfg.clipping_enabled, self._bounds, x, self._out):
            o = self._out.tolist()
        else:  # an internal sample may reach full scale: each one through the clip
            n = self._sub
            xs = np.broadcast_to(x[:6], (n, 6))
            if self._vibrate:
                m = self._z_sin.size // n
                xs = xs + (self._z_sin.reshape(n, m) @ self._vib_cos
                           + self._z_cos.reshape(n, m) @ self._vib_sin)
            ys = xs @ self._lin_t + x[6:]
            self._clip(ys)
            phi, g, h, kk, _ = self._ss
            u = ys.reshape(-1)
            o = (h @ self._state + kk @ u).tolist()
            self._state[:] = phi @ self._state + g @ u
        return self.base.update(dt_s, (o[0], o[1], o[2]), (o[3], o[4], o[5]))

    def _fast_matrix(self, lin: np.ndarray, n_rh: int) -> np.ndarray:
        """One matrix for the whole linear chain over one output period: ``[out; state'] =
        W [state; x; gm; sin(k theta); cos(k theta)]`` (x the mount truth, gm the
        Gauss-Markov bias, the sines and cosines per internal sample and rotor x harmonic)."""
        phi, g, h, k, _ = self._ss
        n = self._sub
        ns = phi.shape[0]
        lin_blocks = [lin] * n
        def through(m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                             np.ndarray, np.ndarray]:
            blocks = [m[:, 6 * j:6 * (j + 1)] for j in range(n)]
            mx = sum(b @ lb for b, lb in zip(blocks, lin_blocks, strict=True))
            mgm = sum(blocks)
            if n_rh:
                ms = np.hstack([b @ lin @ self._vib_cos.T for b in blocks])
                mc = np.hstack([b @ lin @ self._vib_sin.T for b in blocks])
            else:
                ms = mc = np.zeros((m.shape[0], 0))
            return mx, np.asarray(mgm), ms, mc, m, m  # type: ignore[return-value]
        hx, hgm, hs, hc, _, _ = through(k)
        gx, ggm, gs, gc, _, _ = through(g)
        top = np.hstack([h, hx, hgm, hs, hc])
        bottom = np.hstack([phi, gx, ggm, gs, gc]) if ns else np.zeros((0, top.shape[1]))
        return np.vstack([top, bottom])

    def _filter_matrices(self, fs_hz: float, enabled: bool) -> tuple[np.ndarray, ...]:
        """The low-pass over one output period in closed form: with the filter state s and
        the ``sub`` internal inputs U (flattened row-major), the state after the period is
        ``Phi s + G U`` and the output (the newest filtered sample) ``H s + K U``. Without
        the filter the state is empty and the output is the newest internal sample."""
        cfg = self.cfg
        n = self._sub
        if not enabled:
            k = np.zeros((6, 6 * n))
            k[:, 6 * (n - 1):] = np.eye(6)
            return (np.zeros((0, 0)), np.zeros((0, 6 * n)), np.zeros((6, 0)), k,
                    np.zeros((0, 6)))
        # scipy.signal imported only here and in _refill_gm, by the effects that use it:
        # importing it costs ~1.1 CPU-s, and every process that imports this module (the
        # sim, the launcher) paid it in every flight, ideal or not (bench_flight_cpu)
        from scipy import signal

        blocks = []
        for c in range(6):
            fc = cfg.accel_bandwidth_hz if c < 3 else cfg.gyro_bandwidth_hz
            b, a = signal.butter(cfg.filter_order, fc, fs=fs_hz)
            blocks.append(signal.tf2ss(b, a))
        m = cfg.filter_order
        A = np.zeros((6 * m, 6 * m))
        B = np.zeros((6 * m, 6))
        C = np.zeros((6, 6 * m))
        D = np.zeros((6, 6))
        for c, (ac, bc, cc, dc) in enumerate(blocks):
            sl = slice(c * m, (c + 1) * m)
            A[sl, sl], B[sl, c], C[c, sl], D[c, c] = ac, bc[:, 0], cc[0], dc[0, 0]
        pw = [np.eye(6 * m)]
        for _ in range(n):
            pw.append(A @ pw[-1])
        G = np.hstack([pw[n - 1 - j] @ B for j in range(n)])
        K = np.hstack([C @ pw[n - 2 - j] @ B for j in range(n - 1)] + [D])
        H = C @ pw[n - 1]
        settle = np.linalg.solve(np.eye(6 * m) - A, B)  # steady state per unit input
        return pw[n], G, H, K, settle

    def _clip(self, y: np.ndarray) -> None:
        fa, fg = self.cfg.accel_full_scale_mps2, self.cfg.gyro_full_scale_rad_s
        np.clip(y[..., :3], -fa, fa, out=y[..., :3])
        np.clip(y[..., 3:], -fg, fg, out=y[..., 3:])


# ----------------------------------------------------------------------- the barometer
class RealisticBaro:
    """The airframe's pressure sensor (:class:`sim.sensors.Barometer`) with a profile's
    effects: propwash noise (white, its standard deviation ``noise_at_hover`` times the
    rotors' total thrust over the weight), a static-pressure error of ``coefficient`` times
    the dynamic pressure ``rho v^2 / 2`` of the airspeed, and dropouts (starting at
    ``rate`` per second, as a Poisson process while none is on, each ``duration`` long: no
    new sample, the last one held, while the sensor's drift goes on). The wrapped sensor's
    white noise and drift stay as they are.
    """

    def __init__(self, base: Barometer, cfg: BaroRealism, rng: np.random.Generator) -> None:
        self.base = base
        self.cfg = cfg
        self._rng = rng
        self._dropout_until_usec = -1
        self.dropouts = 0
        self.static_error_pa = 0.0

    def due(self, time_usec: int) -> bool:
        """True when a sample is due at ``time_usec`` (the wrapped sensor's schedule)."""
        return self.base.due(time_usec)

    @property
    def in_dropout(self) -> bool:
        """True while a dropout holds the last sample."""
        return self.base._next_usec <= self._dropout_until_usec

    def update(self, time_usec: int, true_pressure_pa: float, true_temperature_degc: float,
               thrust_over_weight: float = 1.0, airspeed_mps: float = 0.0,
               air_density_kg_m3: float = 1.225) -> bool:
        """Take a new sample if one is due; True when a new one was taken (not during a
        dropout). The same random draws happen whichever effects are on."""
        if not self.base.due(time_usec):
            return False
        cfg = self.cfg
        n_pw, u_do = self._rng.standard_normal(), self._rng.random()
        period_s = self.base._period_usec * 1e-6
        held = (self.base.pressure_pa, self.base.temperature_degc)
        p = true_pressure_pa
        self.static_error_pa = 0.0
        if cfg.airspeed_error_enabled:
            self.static_error_pa = (cfg.airspeed_error_coefficient * 0.5 * air_density_kg_m3
                                    * airspeed_mps * airspeed_mps)
            p += self.static_error_pa
        self.base.update(time_usec, p, true_temperature_degc)
        if cfg.propwash_enabled:
            self.base.pressure_pa += (cfg.propwash_noise_at_hover_pa
                                      * max(0.0, thrust_over_weight) * n_pw)
        if cfg.dropouts_enabled:
            if time_usec <= self._dropout_until_usec:
                self.base.pressure_pa, self.base.temperature_degc = held
                return False
            if u_do < -math.expm1(-cfg.dropout_rate_per_s * period_s):
                self._dropout_until_usec = time_usec + int(round(cfg.dropout_duration_s * 1e6))
                self.dropouts += 1
                self.base.pressure_pa, self.base.temperature_degc = held
                return False
        return True
