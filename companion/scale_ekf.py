"""Visual-scale EKF: height, climb rate, VSLAM scale and pressure bias (paper Sec. IV-C, eq. 1-6).

A monocular VSLAM map has an unknown scale. This EKF recovers it from the
accelerometers and the pressure sensor, and estimates the pressure sensor's offset and drift
at the same time. Pure core: no I/O, no clock; every call carries a ``time_usec`` (int, one
clock for all inputs, e.g. sim time).

Model (paper eq. 1-6)
---------------------
The paper's state (eq. 2) is ``[p_z, v_z, lambda, b]``: height above the VSLAM origin
[m, up], climb rate [m/s, up], visual scale [map units per metre], pressure-height bias [m]
(the pressure height at ``p_z = 0``; the origin is where the first keyframe was taken).
Input (eq. 1): world vertical acceleration ``a_z`` [m/s^2, up, gravity removed]; see
:func:`vertical_accel_up_mps2`. Process (eq. 3): ``p' = v``, ``v' = a_z + n_a``,
``lambda' = n_lambda``, ``b' = n_b``. Measurements: VSLAM height ``h_v = p_z lambda``
[map units] (eq. 5) and pressure height ``h_p = p_z + b`` [m] (eq. 6).

This filter estimates the same quantities in an equivalent parametrisation,
``x = [m, w, mu, b]`` with

- ``m = lambda p_z``: the height in map units, ``w = lambda v_z``: the climb rate in map
  units per second,
- ``mu = ln(lambda)``,
- ``b`` as in the paper.

so that eq. 3, 5 and 6 become ::

    m' = w      w' = lambda a_z + lambda n_a      mu' = n_mu      b' = b + n_b
    h_v(x) = m                                                   (eq. 5, now linear)
    h_p(x) = m exp(-mu) + b = p_z + b                            (eq. 6)

Why not the paper's form: (1) ``lambda`` must stay positive. With ``mu = ln(lambda)`` in
the state, ``lambda = exp(mu) > 0`` after any update, however large the innovation; in the
paper's form a poor initial pair or a glitch can push ``lambda`` through zero, after which
``h_v`` flips sign and the filter diverges. The random walk of ``mu`` is relative
(``q_mu`` [1/sqrt(s)] is a fraction of lambda per sqrt(s)), which is how a VSLAM scale
drifts; a scale step stretches the map at fixed metric height, i.e. moves ``m`` and ``w``
with ``mu`` (the process noise acts along ``[m, w, 1, 0]``). (2) Hover consistency. In
hover the scale is not observable: eq. 5 and 6 fix ``lambda p_z`` and ``p_z + b``, not each
term. Measured on 60 s noisy hovers (1 cm vision at 10 Hz, 0.1 m pressure at 50 Hz), an
EKF on ``[p_z, v_z, ln(lambda), b]`` (``h_v = p_z exp(mu)``, nonlinear in the precise
measurement) drifted to -4 .. -28 % scale error while reporting a 5 % std: each vision
update, linearised at a slightly different point, adds spurious information along the
unobservable direction. With the precise measurement linear (``h_v = m``) and the
nonlinearity moved to the 10x noisier pressure, the same hovers keep the error of their
initial pair (no drift), within 2 sigma of the reported 9-12 % std, and moving flights
converge as fast.

Outputs are metric: ``height = m exp(-mu)``, ``climb = w exp(-mu)``, ``scale = exp(mu)``,
with variances by the delta method (``scale_var = lambda^2 var(mu)``, so
``sigma_lambda / lambda = sigma_mu``). ``mu`` is clamped to ``[ln scale_min, ln scale_max]``
only to keep the numbers finite under adversarial input.

Discretisation, zero-order-hold input over each IMU interval ``dt`` (exact for the
kinematics): ``m += w dt + lambda a dt^2 / 2``, ``w += lambda a dt``; Jacobian
``F = I + [[0, dt, lambda a dt^2/2, 0], [0, 0, lambda a dt, 0], 0, 0]``; process noise
``lambda^2 q_a^2 [[dt^3/3, dt^2/2], [dt^2/2, dt]]`` on ``(m, w)``,
``q_mu^2 dt u u^T`` with ``u = [m, w, 1, 0]``, ``q_b^2 dt`` on ``b``.

Outlier gate: each innovation ``y`` with variance ``S = H P H^T + R`` is accepted only if
the normalised innovation squared ``NIS = y^2 / S`` is at most ``gate_nis`` (chi-square with
1 degree of freedom: 9.0 is the 3-sigma gate, 99.73 % of good measurements pass). A
pressure update that would move ``mu`` by more than ``_IEKF_MIN_STEP`` or fails the gate is
iterated (IEKF) and gated on its MAP cost instead (see ``_apply_measurement``).

After ``rejects_before_reset`` rejections of one kind in a row the filter concludes that its
own state, not the sensor, is wrong (a bad initial pair, a VSLAM jump, a pressure step) and
re-initialises from the next gated measurement of that kind (``_reinit_from``): vision sets
``m = h_v`` and widens ln(lambda) to ``reinit_log_scale_std``, so that the next vertical
motion re-estimates the scale; pressure with a converged scale, or whose innovation jumped
more than any scale error could make of the height change since the last accepted reading,
takes it for a pressure step and sets ``b = h_p - p_z``; pressure otherwise (an unconverged
scale) suspects the scale and sets ``lambda = m / (h_p - b)``. Each uses the linearised
covariance of its formula. Measured from initial pairs wrong by 0.1x .. 10x (map height or
baro climb), the scale is back within 1 % after 8 s of +-0.3 m climbs.

Delays and asynchrony: the filter keeps a time-ordered log of every input (IMU samples,
measurements, initialise and scale-reset events) over the last ``history_s`` with the state
after each. A measurement stamped in the past is inserted at its timestamp, the state
stored just before it is restored and the log after it is replayed (out-of-sequence
measurements by re-propagation). The result depends only on the inputs and their
timestamps, not on their arrival order. An IMU sample ``predict(t, a)`` integrates ``a``
over ``(t_prev, t]``; a measurement stamped inside that interval is applied at its exact
time, reached with that sample's ``a``. Events with the same timestamp are ordered IMU,
pressure, vision, then scale resets and initialisations in the order they were called: a
reset or an initialisation takes effect after the measurements of its instant, so a
vision height stamped at or before a reset belongs to the old map and one stamped after
it to the new. A measurement
older than ``history_s`` (or than the oldest logged input), or later than the newest IMU
sample, is refused with a reason.

Initialisation (Sec. IV-B/IV-C): the VSLAM origin is the first keyframe; the second view is
taken after a climb. :meth:`ScaleEkf.initialise` takes the map height of the second view
``h_v``, the pressure height there ``h_p`` and the pressure height at the origin
``h_p_origin``: ``p_z = h_p - h_p_origin``, ``lambda = h_v / p_z``, ``b = h_p_origin``,
with the linearised covariance of these formulas for independent readings
(``pressure_noise_m``, ``vision_noise_map``), the relative scale std floored at
``init_scale_rel_std_min``.

Convergence: ``converged`` needs (a) observability: vertical travel since the last scale
(re)initialisation of at least ``converge_travel_m`` (the path length of the height,
counted from map-height steps larger than ``travel_deadband_m`` so that hover jitter does
not add up), and (b) ``sigma_lambda / lambda < converge_rel_std``. A hover-only flight
never reports convergence from its prior alone, however tight the prior.

Beyond the paper: a fifth state ``beta`` [m/s^2], the vertical accelerometer bias left
after the input's own correction (the companion subtracts the mean it read at rest), added
by the sensor: ``w' = lambda (a_z - beta) + lambda n_a``, ``beta' = n_beta``. The paper's
eq. 3 has no such term, and a residual bias integrates into the height during the initial
climb, where the scale is learnt: measured on the camera hover's replays, a 0.004-0.006
m/s^2 residual (what one second at rest leaves at the MPU-6000's noise) put 1-1.5 % into
the scale. In hover the vision pins ``lambda (a_z - beta)`` and so ``beta``; the bias is
told from the accelerometer's white noise only over time (its std falls as
``q_a / sqrt(T)``), so in the first seconds after the map it trades its bias error for
variance. ``accel_bias_std_mps2 = 0`` and a zero random walk give the paper's 4-state
filter exactly (``beta`` stays 0 with no variance). The process model and Jacobian below
gain ``-lambda dt^2 / 2`` and ``-lambda dt`` in the ``beta`` column.

A sixth state ``eps`` [-], the accelerometer's relative scale error: the sensor reads
``(1 + eps)`` times each change of specific force (the MPU-6000's sensitivity tolerance is
+-3 %, and the rest-mean correction removes ``eps g`` with the bias, not the gain), so
eq. 3 becomes ``w' = lambda ((1 - eps) a_z - beta) + lambda n_a`` (first order in eps),
``eps' = 0``. Without it every climb that teaches lambda (the vision's map climb against
the accelerometer's metric climb) carries the gain error straight into lambda. With it,
the product ``lambda (1 - eps)`` is what the vision and the accelerometer fix, and the
pressure's metric climbs (eq. 6) split it (``python -m companion --scale-states 6``;
measured in the README's realism section). The
Jacobian gains ``-lambda a dt^2 / 2`` and ``-lambda a dt`` in the ``eps`` column, and the
``mu`` column uses ``lambda ((1 - eps) a - beta)``. ``accel_scale_std = 0`` (the default
of these parameters) keeps ``eps`` at 0 with no variance: the 5-state filter exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

GRAVITY_MPS2 = 9.80665

# event kinds; for IMU and measurements the value is also the tie-break rank at equal
# timestamps; resets and initialisations share one rank after them (then by arrival)
_IMU, _PRESSURE, _VISION, _RESET_SCALE, _INIT = 0, 1, 2, 3, 4
_RANK_STATE_EVENT = 3
# outcome of a logged measurement
_NONE, _ACCEPTED, _REJECTED, _REFUSED, _REINIT = 0, 1, 2, 3, 4
_IEKF_ITERATIONS = 8
_IEKF_MIN_STEP = 0.01     # ln(lambda) step above which the pressure update iterates


def vertical_accel_up_mps2(
    q_wxyz: tuple[float, float, float, float] | list[float],
    accel_frd_mps2: tuple[float, float, float] | list[float],
) -> float:
    """World vertical acceleration [m/s^2, up positive] from attitude and specific force (eq. 1).

    ``q_wxyz``: attitude, body (FRD) to local NED, ``[w, x, y, z]`` (normalised here).
    ``accel_frd_mps2``: accelerometer specific force in the body FRD frame [m/s^2]
    (a vehicle at rest reads ``R^T [0, 0, -g]``).
    Returns ``-((R f)_down + g)``: 0 at rest, positive when accelerating upwards.
    """
    w, x, y, z = (float(c) for c in q_wxyz)
    fx, fy, fz = (float(c) for c in accel_frd_mps2)
    n2 = w * w + x * x + y * y + z * z
    if not n2 > 0.0:
        raise ValueError(f"quaternion has zero norm: {q_wxyz!r}")
    # third row of the rotation matrix body->NED, times |q|^2
    r20 = 2.0 * (x * z - w * y)
    r21 = 2.0 * (y * z + w * x)
    r22 = w * w - x * x - y * y + z * z
    return -((r20 * fx + r21 * fy + r22 * fz) / n2 + GRAVITY_MPS2)


@dataclass(frozen=True)
class ScaleEkfParams:
    """Parameters of :class:`ScaleEkf` (defaults: MPU-6000-class IMU, MS5611-class baro).

    accel_noise_mps2_per_sqrthz: white noise density of the input a_z [m/s^2/sqrt(Hz)]
        (5x the MPU-6000's 0.0039 for vibration and attitude error).
    bias_random_walk_m_per_sqrts: pressure-bias random walk [m/sqrt(s)]: the airframe's
        MS5611 drift, 0.15 Pa/sqrt(s), over 11.5 Pa/m (the air's rho g at the scenarios'
        488 m, rho 1.17 kg/m^3; 12.0 Pa/m at sea level gives 0.0125).
    log_scale_random_walk_per_sqrts: random walk of ln(lambda) [1/sqrt(s)] (relative drift
        of the VSLAM scale, fraction of lambda per sqrt(s)).
    pressure_noise_m: white noise of one pressure-height reading [m]: the MS5611's
        1.2 Pa RMS at its highest resolution (datasheet, OSR 4096) over the same 11.5 Pa/m.
        These two were 0.15 m and 0.02 m/sqrt(s), 1.5x and 1.5x the part's figures, until
        the realistic world's outdoor hovers showed the cost (README, the scale and the
        pressure bias over 20 seeds).
    vision_noise_map: white noise of one VSLAM height [map units].
    init_climb_std_mps: std of v_z at the first initialisation [m/s].
    init_scale_rel_std_min: floor of sigma_lambda / lambda at initialisation [-].
    init_min_climb_m: smallest |h_p - h_p_origin| accepted by initialise [m].
    gate_nis: outlier gate on the normalised innovation squared [-] (chi-square, 1 dof;
        9.0 = 3 sigma; math.inf disables gating).
    rejects_before_reset: gated measurements of one kind in a row after which the next
        gated one re-initialises the state from it (see the module docstring) [count].
    reinit_log_scale_std: std of ln(lambda) after such a vision re-initialisation [-]
        (1.5: a factor 4.5 either way at 1 sigma; the scale is then all but unknown).
    step_scale_error_max: the largest relative scale error [-] a run of pressure
        rejections is put down to: when the innovation has jumped since the last accepted
        reading by more than this times the metric height change since then (plus 3 sigma
        of one reading), no scale error explains it and the run is a pressure step (b),
        whether or not the scale has converged (9.0: a scale wrong by 10x).
    history_s: length of the input log for delayed measurements [s].
    converge_rel_std: convergence threshold on sigma_lambda / lambda [-].
    converge_travel_m: vertical travel since the last scale (re)init needed before
        convergence can be reported [m].
    travel_deadband_m: height step below which motion is not counted as travel [m].
    accel_bias_std_mps2: prior std of the residual vertical accelerometer bias beta at the
        first initialise [m/s^2] (what the input's own bias correction left: the mean of
        about a second at rest is 0.004 m/s^2 off at the MPU-6000's noise); initialise's
        ``accel_bias_std_mps2`` overrides it.
    accel_bias_random_walk_mps2_per_sqrts: random walk of beta [m/s^2/sqrt(s)] (10x an
        MPU-6000-class bias instability, for vibration rectification and attitude error).
    accel_scale_std: prior std of the accelerometer's relative scale error eps [-] (a sixth
        state, see the module docstring; 0: no such state, the 5-state filter exactly).
    observable_climb_mps: below this climb rate [m/s] the pressure update leaves lambda
        alone (Schmidt-considered: hover makes it unobservable, see _schmidt_pressure).
    scale_min: lower clamp of lambda [map units / m].
    scale_max: upper clamp of lambda [map units / m].
    """

    accel_noise_mps2_per_sqrthz: float = 0.02
    bias_random_walk_m_per_sqrts: float = 0.013
    log_scale_random_walk_per_sqrts: float = 1e-3
    pressure_noise_m: float = 0.104
    vision_noise_map: float = 0.01
    init_climb_std_mps: float = 0.2
    init_scale_rel_std_min: float = 0.05
    init_min_climb_m: float = 0.2
    gate_nis: float = 9.0
    rejects_before_reset: int = 10
    reinit_log_scale_std: float = 1.5
    step_scale_error_max: float = 9.0
    history_s: float = 1.0
    converge_rel_std: float = 0.01
    converge_travel_m: float = 0.5
    travel_deadband_m: float = 0.1
    observable_climb_mps: float = 0.1
    accel_bias_std_mps2: float = 0.01
    accel_bias_random_walk_mps2_per_sqrts: float = 1e-3
    accel_scale_std: float = 0.0
    scale_min: float = 1e-6
    scale_max: float = 1e6

    def __post_init__(self) -> None:
        positive = ("pressure_noise_m", "vision_noise_map", "gate_nis", "history_s",
                    "converge_rel_std", "scale_min", "init_min_climb_m",
                    "reinit_log_scale_std", "step_scale_error_max")
        non_negative = ("accel_noise_mps2_per_sqrthz", "bias_random_walk_m_per_sqrts",
                        "log_scale_random_walk_per_sqrts", "init_climb_std_mps",
                        "init_scale_rel_std_min", "converge_travel_m", "travel_deadband_m",
                        "accel_bias_std_mps2", "accel_bias_random_walk_mps2_per_sqrts",
                        "accel_scale_std")
        for name in positive:
            v = getattr(self, name)
            if not v > 0.0:
                raise ValueError(f"ScaleEkfParams.{name} must be > 0, got {v!r}")
        for name in non_negative:
            v = getattr(self, name)
            if not 0.0 <= v < math.inf:
                raise ValueError(f"ScaleEkfParams.{name} must be finite and >= 0, got {v!r}")
        if not (self.scale_max > self.scale_min and math.isfinite(self.scale_max)):
            raise ValueError("ScaleEkfParams.scale_max must be finite and > scale_min")
        if self.rejects_before_reset < 1:
            raise ValueError("ScaleEkfParams.rejects_before_reset must be >= 1")


@dataclass(frozen=True)
class UpdateResult:
    """Outcome of one measurement or initialisation.

    accepted: the state was corrected with it (at its first application; a later replay
        re-evaluates it and :meth:`ScaleEkf.counts` follows the latest outcome).
    innovation: measurement minus prediction [m for pressure, map units for vision]
        (NaN when not computed).
    nis: normalised innovation squared y^2 / S [-] (NaN when not computed).
    reason: "accepted", "initialised", or why not / what else happened.
    """

    accepted: bool
    innovation: float
    nis: float
    reason: str


@dataclass(frozen=True)
class ScaleEkfState:
    """Estimate at ``time_usec``.

    time_usec: time of the newest input [us] (-1 before any input).
    height_m: p_z above the VSLAM origin [m, up] (NaN before the first initialise).
    climb_mps: v_z [m/s, up] (NaN before the first initialise).
    scale: lambda [map units / m] (NaN while not initialised).
    scale_var: variance of lambda by the delta method [(map units / m)^2] (NaN likewise).
    bias_m: pressure-height bias b [m] (NaN before the first initialise).
    bias_var: variance of b [m^2].
    height_var: variance of p_z [m^2].
    travel_m: vertical travel counted since the last scale (re)init [m].
    converged: scale observable (travel) and sigma_lambda / lambda below the threshold.
    initialised: lambda initialised (False before initialise and after reset_scale).
    accel_bias_mps2: residual vertical accelerometer bias beta [m/s^2, up, added by the
        sensor] (NaN before the first initialise).
    accel_bias_var: variance of beta [(m/s^2)^2].
    accel_scale_error: the vertical acceleration's relative scale error eps [-] (the sensor
        reads ``(1 + eps)`` times the true change of specific force; NaN before the first
        initialise); accel_scale_error_var: its variance [-].
    """

    time_usec: int
    height_m: float
    climb_mps: float
    scale: float
    scale_var: float
    bias_m: float
    bias_var: float
    height_var: float
    travel_m: float
    converged: bool
    initialised: bool
    accel_bias_mps2: float = math.nan
    accel_bias_var: float = math.nan
    accel_scale_error: float = math.nan
    accel_scale_error_var: float = math.nan


@dataclass(frozen=True)
class MeasurementCounts:
    """Measurements by kind and latest outcome [count].

    *_accepted: used to correct the state; *_rejected: gated as outliers; *_refused:
    unusable (too old, in the future, not finite, state not initialised).
    vision_reinits / pressure_reinits: automatic re-initialisations after a run of rejections
    (also counted as accepted).
    """

    pressure_accepted: int
    pressure_rejected: int
    pressure_refused: int
    vision_accepted: int
    vision_rejected: int
    vision_refused: int
    vision_reinits: int
    pressure_reinits: int


class _Event:
    """One logged input and the filter snapshot just after it."""

    __slots__ = ("key", "kind", "time", "v0", "v1", "v2", "v3", "v4", "v5", "snap",
                 "outcome")

    def __init__(self, key: tuple[int, int, int], kind: int, time_usec: int,
                 v0: float, v1: float = 0.0, v2: float = 0.0, v3: float = math.nan,
                 v4: float = math.nan, v5: float = math.nan) -> None:
        self.key = key
        self.kind = kind
        self.time = time_usec
        self.v0 = v0
        self.v1 = v1
        self.v2 = v2
        self.v3 = v3
        self.v4 = v4
        self.v5 = v5
        self.snap: tuple = ()
        self.outcome = _NONE


class ScaleEkf:
    """Scale EKF (eq. 1-6, plus an accelerometer-bias state) with delayed, asynchronous
    measurements by replay.

    Call :meth:`predict` for every IMU sample in time order (~100 Hz),
    :meth:`update_pressure` / :meth:`update_vision` for each measurement with its capture
    time, :meth:`initialise` once the VSLAM has its two initial views. See the module
    docstring for the model and the design choices.
    """

    def __init__(self, params: ScaleEkfParams | None = None) -> None:
        self.params = params if params is not None else ScaleEkfParams()
        pr = self.params
        self._qa2 = pr.accel_noise_mps2_per_sqrthz ** 2
        self._qmu2 = pr.log_scale_random_walk_per_sqrts ** 2
        self._qb2 = pr.bias_random_walk_m_per_sqrts ** 2
        self._qbeta2 = pr.accel_bias_random_walk_mps2_per_sqrts ** 2
        self._rp = pr.pressure_noise_m ** 2
        self._rv = pr.vision_noise_map ** 2
        self._hist_usec = int(round(pr.history_s * 1e6))
        self._mu_min = math.log(pr.scale_min)
        self._mu_max = math.log(pr.scale_max)
        self._deadband = pr.travel_deadband_m
        self.reset()

    # -- lifecycle ------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget everything: state, covariance, input log, counters."""
        self._log: list[_Event] = []
        self._seq = 0
        self._t_imu: int | None = None       # newest IMU sample time
        self._counts = [0] * 8
        self._clear_state()

    def _clear_state(self) -> None:
        self._t: int | None = None            # time the state refers to
        # x = [m, w, mu, b, beta, eps]; P its 6x6 covariance. Both are replaced, never changed in
        # place, so a snapshot can hold them without a copy.
        self._x = np.zeros(6)
        self._P = np.zeros((6, 6))
        self._hv = False                       # height / climb / bias valid
        self._sv = False                       # scale valid
        self._travel = 0.0                     # [m]
        self._anchor = 0.0                     # map height of the last counted step
        self._vrun = 0                         # vision rejections in a row
        self._prun = 0                         # pressure rejections in a row
        # (metric height m exp(-mu) [m], innovation [m]) at the last accepted pressure
        self._pok = (math.nan, math.nan)

    def _snapshot(self) -> tuple:
        return (self._t, self._x, self._P, self._hv, self._sv,
                self._travel, self._anchor, self._vrun, self._prun, self._pok)

    def _restore(self, s: tuple) -> None:
        (self._t, self._x, self._P, self._hv, self._sv,
         self._travel, self._anchor, self._vrun, self._prun, self._pok) = s

    # -- outputs --------------------------------------------------------------------------
    def state(self) -> ScaleEkfState:
        """The current estimate, metric (see :class:`ScaleEkfState`)."""
        nan = math.nan
        t = self._t if self._t is not None else -1
        if not self._hv:
            return ScaleEkfState(t, nan, nan, nan, nan, nan, nan, nan, 0.0, False, False)
        P = self._P
        m, w, mu, b, beta, eps = (float(v) for v in self._x)
        sg = math.exp(-mu)
        height_var = sg * sg * (P[0, 0] - 2.0 * m * P[0, 2] + m * m * P[2, 2])
        if self._sv:
            lam = 1.0 / sg
            scale, scale_var = lam, lam * lam * float(P[2, 2])
            converged = (self._travel >= self.params.converge_travel_m
                         and math.sqrt(P[2, 2]) < self.params.converge_rel_std)
        else:
            scale = scale_var = nan
            converged = False
        return ScaleEkfState(t, m * sg, w * sg, scale, scale_var, b, float(P[3, 3]),
                             float(height_var), self._travel, converged, self._sv,
                             beta, float(P[4, 4]), eps, float(P[5, 5]))

    def counts(self) -> MeasurementCounts:
        """Measurement counters by kind and outcome."""
        return MeasurementCounts(*self._counts)

    def internal_covariance(self) -> list[list[float]]:
        """6x6 covariance of the internal state ``[m, w, ln(lambda), b, beta, eps]``.

        Units: map units, map units/s, 1, m, m/s^2, 1.
        """
        return [[float(v) for v in row] for row in self._P]

    # -- inputs ---------------------------------------------------------------------------
    def predict(self, time_usec: int, accel_up_mps2: float) -> None:
        """Propagate with one IMU sample (eq. 3).

        ``time_usec``: sample time [us], strictly increasing. ``accel_up_mps2``: world
        vertical acceleration [m/s^2, up, gravity removed] over ``(t_prev, time_usec]``
        (see :func:`vertical_accel_up_mps2`). Before :meth:`initialise` only the input log
        advances. Raises ValueError on a non-increasing time or a non-finite input.
        """
        t = int(time_usec)
        a = float(accel_up_mps2)
        if self._t_imu is not None and t <= self._t_imu:
            raise ValueError(f"predict: time_usec {t} not after the previous sample "
                             f"{self._t_imu}")
        if not math.isfinite(a):
            raise ValueError(f"predict: acceleration is not finite ({a!r})")
        log = self._log
        if log and log[-1].time > t:
            raise ValueError(f"predict: time_usec {t} before an event already logged "
                             f"({log[-1].time})")
        self._t_imu = t
        if log and log[-1].time == t:
            # initialise came before the first IMU sample, at this time: keep the order
            self._insert(_Event((t, _IMU, 0), _IMU, t, a))
        else:
            self._propagate(t, a)
            ev = _Event((t, _IMU, 0), _IMU, t, a)
            ev.snap = self._snapshot()
            log.append(ev)
        cutoff = t - self._hist_usec
        while len(log) > 1 and log[1].time <= cutoff:
            log.pop(0)

    def update_pressure(self, time_usec: int, h_p_m: float) -> UpdateResult:
        """Pressure height ``h_p = p_z + b`` [m, up] captured at ``time_usec`` (eq. 6)."""
        return self._measure(_PRESSURE, int(time_usec), float(h_p_m))

    def update_vision(self, time_usec: int, h_v_map: float,
                      std_map: float = math.nan) -> UpdateResult:
        """VSLAM height ``h_v = p_z lambda`` [map units, up] captured at ``time_usec`` (eq. 5).

        ``std_map``: this measurement's standard deviation [map units], e.g. from the
        tracker's pose covariance; NaN or not > 0: ``vision_noise_map``.
        """
        sd = float(std_map)
        var = sd * sd if sd > 0.0 and math.isfinite(sd) else math.nan
        return self._measure(_VISION, int(time_usec), float(h_v_map), var)

    def initialise(self, time_usec: int, h_v_map: float, h_p_m: float,
                   h_p_origin_m: float, pressure_std_m: float = math.nan,
                   origin_std_m: float = math.nan,
                   accel_bias_std_mps2: float = math.nan) -> UpdateResult:
        """Initialise (or re-initialise) lambda, p_z and b from the VSLAM's two initial views.

        ``pressure_std_m``: std of ``h_p`` when the caller averaged it [m] (default: one
        reading, ``pressure_noise_m``); ``origin_std_m``: std of ``h_p_origin`` [m] (default:
        the same as ``h_p``), e.g. the ground's pressure altitude averaged at rest, widened by
        the sensor's drift since. ``accel_bias_std_mps2``: std of the residual accelerometer
        bias [m/s^2] at the first initialise (default ``params.accel_bias_std_mps2``; a
        re-initialisation keeps the filter's own estimate and variance unless given).

        ``time_usec``: capture time of the second view [us]; ``h_v_map``: its map height
        [map units, up] (the origin, the first keyframe, is at map height 0); ``h_p_m``:
        pressure height at the second view [m]; ``h_p_origin_m``: pressure height at the
        first keyframe [m]. Sets ``p_z = h_p - h_p_origin``, ``lambda = h_v / p_z``,
        ``b = h_p_origin``; ``v_z`` is kept if already valid, else 0. Refused (state
        unchanged) if ``|p_z| < init_min_climb_m``, ``h_v / p_z <= 0`` or the time is out
        of the log's range. Convergence starts over (travel 0).
        """
        t = int(time_usec)
        hv, hp, hp0 = float(h_v_map), float(h_p_m), float(h_p_origin_m)
        if not all(math.isfinite(x) for x in (hv, hp, hp0)):
            return UpdateResult(False, math.nan, math.nan, "refused: not finite")
        climb = hp - hp0
        if abs(climb) < self.params.init_min_climb_m:
            return UpdateResult(False, math.nan, math.nan,
                                f"refused: climb {climb:.3f} m below init_min_climb_m")
        if not hv / climb > 0.0:
            return UpdateResult(False, math.nan, math.nan,
                                "refused: map height and climb have opposite signs")
        key = (t, _RANK_STATE_EVENT, self._seq + 1)
        if self._log:
            why = self._check_time(key)
            if why:
                return UpdateResult(False, math.nan, math.nan, why)
        self._seq += 1
        self._insert(_Event(key, _INIT, t, hv, hp, hp0, float(pressure_std_m),
                            float(origin_std_m), float(accel_bias_std_mps2)))
        return UpdateResult(True, math.nan, math.nan, "initialised")

    def reset_scale(self) -> None:
        """VSLAM reset: lambda back to uninitialised (its covariance cleared), p_z, v_z, b kept.

        Takes effect at the newest input time; vision is refused until :meth:`initialise`.
        """
        if not self._log:
            self._apply_reset_scale()
            return
        t = self._log[-1].time
        self._seq += 1
        self._insert(_Event((t, _RANK_STATE_EVENT, self._seq), _RESET_SCALE, t, 0.0))

    # -- internals ------------------------------------------------------------------------
    def _check_time(self, key: tuple[int, int, int]) -> str:
        """Why an event with ``key`` cannot be logged ("" if it can)."""
        t = key[0]
        log = self._log
        if self._t_imu is None:
            # before the first IMU sample only initialise is logged, in time order
            if key[1] != _RANK_STATE_EVENT:
                return "refused: no IMU input yet"
            if t < log[-1].time:
                return "refused: before an event already logged"
            return ""
        newest = self._t_imu
        if t > newest:
            return f"refused: in the future ({t - newest} us after the newest input)"
        if t < newest - self._hist_usec or key < log[0].key:
            return f"refused: older than the history ({newest - t} us before the newest input)"
        return ""

    def _measure(self, kind: int, t: int, z: float, var: float = math.nan) -> UpdateResult:
        ci = 0 if kind == _PRESSURE else 3
        why = "refused: not finite" if not math.isfinite(z) else ""
        key = (t, kind, self._seq + 1)
        if not why:
            why = self._check_time(key) if self._log else "refused: no IMU input yet"
        if why:
            self._counts[ci + 2] += 1
            return UpdateResult(False, math.nan, math.nan, why)
        self._seq += 1
        return self._insert(_Event(key, kind, t, z, var))

    def _insert(self, ev: _Event) -> UpdateResult:
        """Insert ``ev`` in time order, replay the log from it; return the result of ``ev``."""
        log = self._log
        key = ev.key
        n = len(log)
        k = n
        while k > 0 and log[k - 1].key > key:
            k -= 1
        log.insert(k, ev)
        if k == 0:
            self._clear_state()
        elif k < n:
            self._restore(log[k - 1].snap)            # else: the state is log[-1]'s already
        res: tuple[int, float, float, str] = (_ACCEPTED, math.nan, math.nan, "")
        for i in range(k, n + 1):
            e = log[i]
            kind = e.kind
            if kind == _IMU:
                self._propagate(e.time, e.v0)
            else:
                if self._t is None:
                    self._t = e.time
                elif e.time > self._t:
                    # reach the event's time with the acceleration of the IMU sample whose
                    # interval holds it (the next IMU event in the log)
                    j = i + 1
                    while log[j].kind != _IMU:
                        j += 1
                    self._propagate(e.time, log[j].v0)
                if kind == _INIT:
                    self._apply_init(e.v0, e.v1, e.v2, e.v3, e.v4, e.v5)
                elif kind == _RESET_SCALE:
                    self._apply_reset_scale()
                else:
                    r = self._apply_measurement(kind, e.v0, e.v1)
                    if r[0] != e.outcome:
                        self._recount(kind, e.outcome, r[0])
                        e.outcome = r[0]
                    if e is ev:
                        res = r
            e.snap = self._snapshot()
        return UpdateResult(res[0] in (_ACCEPTED, _REINIT), res[1], res[2], res[3])

    def _recount(self, kind: int, old: int, new: int) -> None:
        if old == new:
            return
        c = self._counts
        base = 0 if kind == _PRESSURE else 3
        extra = 7 if kind == _PRESSURE else 6       # pressure / vision re-inits
        for outcome, sign in ((old, -1), (new, 1)):
            if outcome == _ACCEPTED:
                c[base] += sign
            elif outcome == _REJECTED:
                c[base + 1] += sign
            elif outcome == _REFUSED:
                c[base + 2] += sign
            elif outcome == _REINIT:
                c[base] += sign
                c[extra] += sign

    def _propagate(self, t: int, a: float) -> None:
        """Advance state and covariance to ``t`` with acceleration ``a`` [m/s^2] (eq. 3)."""
        t0 = self._t
        self._t = t
        if t0 is None or not self._hv or t <= t0:
            return
        dt = (t - t0) * 1e-6
        m0, w0, mu, b, beta, eps = (float(v) for v in self._x)
        lam = math.exp(mu)
        # the bias is added by the sensor, the scale error multiplies what it reads
        la = lam * ((1.0 - eps) * a - beta)
        dt2 = dt * dt
        m = m0 + w0 * dt + 0.5 * la * dt2
        w = w0 + la * dt
        self._x = np.array([m, w, mu, b, beta, eps])
        F = np.eye(6)
        F[0, 1] = dt
        F[0, 2] = 0.5 * la * dt2                      # d m' / d mu
        F[1, 2] = la * dt                             # d w' / d mu
        F[0, 4] = -0.5 * lam * dt2                    # d m' / d beta
        F[1, 4] = -lam * dt                           # d w' / d beta
        F[0, 5] = -0.5 * lam * a * dt2                # d m' / d eps
        F[1, 5] = -lam * a * dt                       # d w' / d eps
        P = F @ self._P @ F.T
        qa = self._qa2 * lam * lam * dt
        P[0, 0] += qa * dt2 / 3.0
        P[0, 1] += 0.5 * qa * dt
        P[1, 0] += 0.5 * qa * dt
        P[1, 1] += qa
        if self._sv:
            u = np.array([m, w, 1.0, 0.0, 0.0, 0.0])  # a scale step stretches m and w
            P += (self._qmu2 * dt) * np.outer(u, u)
        P[3, 3] += self._qb2 * dt
        P[4, 4] += self._qbeta2 * dt
        self._P = P
        if self._sv:
            d = (m - self._anchor) / lam
            if d > self._deadband or d < -self._deadband:
                self._travel += abs(d)
                self._anchor = m

    def _apply_measurement(self, kind: int, z: float,
                           var: float = math.nan) -> tuple[int, float, float, str]:
        """Scalar EKF update (eq. 5 or 6) with gate; returns (outcome, y, nis, reason).

        Vision (eq. 5, linear in this parametrisation): the standard update, gated on
        ``NIS = y^2 / S``. Pressure (eq. 6, nonlinear in ln(lambda)): the standard update
        when it passes the gate and moves ln(lambda) by at most ``_IEKF_MIN_STEP``;
        otherwise (far-off scale, e.g. after a re-initialisation) an iterated EKF update
        (Gauss-Newton on the linearisation point, at most ``_IEKF_ITERATIONS``) gated on its
        MAP cost ``J = r^2 / R + dx^T P^-1 dx = r^2 S / R^2`` (``r`` the residual at the
        solution), which equals ``y^2 / S`` for a linear measurement; one linearisation at
        a far-off ln(lambda) would misjudge both the step and the gate. (Iterating every
        update was measured to bias a long hover: -13 .. -22 % in 120 s, along the
        unobservable direction; the single step does not.)
        """
        nan = math.nan
        if not self._hv:
            return (_REFUSED, nan, nan, "refused: not initialised")
        x0 = self._x
        m0, w0, mu0, b0 = (float(v) for v in x0[:4])
        P = self._P
        if kind == _PRESSURE:
            r = self._rp
            gate = self.params.gate_nis
            x = x0
            y = z - (m0 * math.exp(-mu0) + b0)                  # eq. 6, at the prior
            nis = nan
            for it in range(_IEKF_ITERATIONS):
                m, mu, b = float(x[0]), float(x[2]), float(x[3])
                sg = math.exp(-mu)
                h = np.array([sg, 0.0, -m * sg, 1.0, 0.0, 0.0])
                c = P @ h
                s = float(h @ c) + r
                # innovation of the linearisation at x, referred to the prior
                e = z - (m * sg + b) - float(h @ (x0 - x))
                g = e / s
                x_new = x0 + c * g
                x_new[2] = min(max(x_new[2], self._mu_min), self._mu_max)
                step = abs(float(x_new[2]) - mu)
                x = x_new
                if it == 0 and step <= _IEKF_MIN_STEP and y * y / s <= gate:
                    nis = y * y / s                             # plain EKF suffices
                    climb = abs(w0 * sg)
                    if climb < self.params.observable_climb_mps and self._sv:
                        # Hover: the scale is not observable (h_v and h_p fix lambda p_z
                        # and p_z + b, not each term), and the curvature of exp(-mu)
                        # turns pressure noise into a slow drift of lambda along that
                        # unobservable direction. Update with lambda as a considered
                        # (Schmidt) state: its gain is zero, its covariance stays right.
                        return self._schmidt(y, nis, h, r, vision=False)
                    break
                if step < 1e-9:
                    break
            if nis != nis:
                res = z - (float(x[0]) * math.exp(-float(x[2])) + float(x[3]))
                nis = res * res * s / (r * r)
        else:
            if not self._sv:
                return (_REFUSED, nan, nan, "refused: scale not initialised")
            r = var if var > 0.0 else self._rv                  # NaN > 0 is False
            y = z - m0                                          # eq. 5
            h = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
            c = P[:, 0]
            s = float(P[0, 0]) + r
            nis = y * y / s
            if (nis <= self.params.gate_nis
                    and abs(w0 * math.exp(-mu0)) < self.params.observable_climb_mps):
                # hover: lambda unobservable, considered (see the pressure update)
                return self._schmidt(y, nis, h, r, vision=True)
            x = x0 + c * (y / s)
            x[2] = min(max(x[2], self._mu_min), self._mu_max)
        gate = self.params.gate_nis
        if not nis <= gate:
            run = (self._prun if kind == _PRESSURE else self._vrun) + 1
            if run > self.params.rejects_before_reset:
                what = self._reinit_from(kind, z, r)
                return (_REINIT, y, nis, f"re-initialised {what} after {run - 1} rejections")
            if kind == _PRESSURE:
                self._prun = run
            else:
                self._vrun = run
            return (_REJECTED, y, nis, f"rejected: NIS {nis:.3g} > gate {gate:g}")
        if kind == _PRESSURE:
            self._prun = 0
            self._pok = (m0 * math.exp(-mu0), y)
        else:
            self._vrun = 0
        self._x = x
        self._P = P - np.outer(c, c) / s
        return (_ACCEPTED, y, nis, "accepted")

    def _schmidt(self, y: float, nis: float, h: np.ndarray, r: float,
                 vision: bool) -> tuple[int, float, float, str]:
        """Update with a zero gain on ln(lambda) (Schmidt consider state, Joseph form)."""
        p = self._P
        ph = p @ h
        s = float(h @ ph) + r
        k = ph / s
        k[2] = 0.0
        m_prior = float(self._x[0])
        self._x = self._x + k * y
        a = np.eye(6) - np.outer(k, h)
        self._P = a @ p @ a.T + r * np.outer(k, k)
        if vision:
            self._vrun = 0
        else:
            self._prun = 0
            self._pok = (m_prior * math.exp(-float(self._x[2])), y)
        return (_ACCEPTED, y, nis, "accepted (scale considered)")

    def _pressure_jumped(self, z: float) -> bool:
        """True if the pressure innovation ``z - (p_z + b)`` has jumped since the last
        accepted reading by more than any scale error up to ``step_scale_error_max`` could
        make of the metric height change since then, plus 3 sigma of one reading's noise: a
        wrong scale grows the innovation with vertical motion, a sensor step at once."""
        p_ok, y_ok = self._pok
        if not (math.isfinite(p_ok) and math.isfinite(y_ok)):
            return False
        p_now = float(self._x[0]) * math.exp(-float(self._x[2]))
        jump = abs(z - (p_now + float(self._x[3])) - y_ok)
        return jump > (self.params.step_scale_error_max * abs(p_now - p_ok)
                       + 3.0 * math.sqrt(self._rp))

    def _reinit_from(self, kind: int, z: float, r: float = math.nan) -> str:
        """Re-initialise after a run of rejections; returns what was reset.

        Vision: ``m = h_v`` (independent, var R) and ln(lambda) widened to
        ``reinit_log_scale_std`` (uncorrelated), so that the next vertical motion
        re-estimates it. Pressure, if the scale is trusted (the convergence test holds) or
        the innovation jumped (``_pressure_jumped``: no scale error explains it): a
        pressure step, ``b = h_p - p_z`` with its linearised covariance. Pressure with an
        untrusted scale (e.g. a bad initial pair): the metric height is the suspect, so
        ``lambda = m / (h_p - b)`` with its linearised covariance when ``h_p - b`` is a
        usable height (same sign as ``m``, at least ``init_min_climb_m``), else ``b`` is
        reset as above with ln(lambda) widened, which pins ``p_z + b`` and leaves their
        split, unobservable in hover, to the next motion. All but the pressure step restart
        the travel count. The accelerometer bias keeps its estimate and its covariance with
        the states that are not reset.
        """
        P = self._P.copy()
        x = self._x.copy()
        m, mu, b = float(x[0]), float(x[2]), float(x[3])
        pr = self.params
        wide = pr.reinit_log_scale_std ** 2
        jumped = kind == _PRESSURE and self._pressure_jumped(z)
        self._pok = (math.nan, math.nan)  # the innovations after this start afresh
        if kind == _VISION:
            x[0] = z
            rv = r if r > 0.0 else self._rv  # the measurement's own variance
            p22 = max(float(P[2, 2]), wide)
            P[0, :] = P[:, 0] = 0.0           # m: the measurement, independent
            P[2, :] = P[:, 2] = 0.0           # mu: widened, independent
            P[0, 0], P[2, 2] = rv, p22
            self._x, self._P = x, P
            self._vrun = 0
            self._travel = 0.0
            self._anchor = z
            return "m"
        self._prun = 0
        trusted = (self._travel >= pr.converge_travel_m
                   and math.sqrt(P[2, 2]) < pr.converge_rel_std)
        p_new = z - b
        if not trusted and jumped:
            trusted = True  # a step in the sensor, not the scale: take it into b, keep lambda
        if not trusted and abs(p_new) >= pr.init_min_climb_m and m / p_new > 0.0:
            # mu' = ln m - ln(z - b): gradient over x [1/m, 0, 0, 1/p', 0], plus the
            # reading's noise R / p'^2; the floor keeps it from overconfidence
            gm, gb = 1.0 / m, 1.0 / p_new
            var = gm * gm * P[0, 0] + 2.0 * gm * gb * P[0, 3] + gb * gb * (P[3, 3] + self._rp)
            floor = pr.init_scale_rel_std_min ** 2
            x[2] = min(max(math.log(m / p_new), self._mu_min), self._mu_max)
            row = gm * P[0, :] + gb * P[3, :]
            P[2, :] = P[:, 2] = row
            P[2, 2] = max(float(var), floor)
            self._x, self._P = x, P
            self._travel = 0.0
            self._anchor = m
            return "lambda"
        sg = math.exp(-mu)
        x[3] = z - m * sg
        if trusted:
            # b' = z - m exp(-mu): gradient over x [-sg, 0, m sg, 0, 0], the reading
            # independent
            var = sg * sg * (P[0, 0] - 2.0 * m * P[0, 2] + m * m * P[2, 2]) + self._rp
            row = -sg * P[0, :] + m * sg * P[2, :]
            P[3, :] = P[:, 3] = row
            P[3, 3] = var
            self._x, self._P = x, P
            return "b"
        W = max(float(P[2, 2]), wide)
        P[2, :] = P[:, 2] = 0.0                  # mu widened, independent of the rest
        P[2, 2] = W
        row = -sg * P[0, :]                      # b' = z - m exp(-mu) with that mu
        row[2] = m * sg * W
        P[3, :] = P[:, 3] = row
        P[3, 3] = sg * sg * P[0, 0] + m * m * sg * sg * W + self._rp
        self._x, self._P = x, P
        self._travel = 0.0
        self._anchor = m
        return "b, widened lambda"

    def _apply_init(self, hv: float, hp: float, hp0: float, pressure_std_m: float = math.nan,
                    origin_std_m: float = math.nan,
                    accel_bias_std_mps2: float = math.nan) -> None:
        """State and covariance from the initial pair (linearised, independent readings)."""
        rv = self._rv
        rp = pressure_std_m ** 2 if pressure_std_m > 0 else self._rp
        rp0 = origin_std_m ** 2 if origin_std_m > 0 else rp
        p = hp - hp0
        mu = math.log(hv / p)
        mu = min(max(mu, self._mu_min), self._mu_max)
        lam = math.exp(mu)
        if self._hv:
            # keep the metric climb rate, the accelerometer bias and their variances
            P = self._P
            m_old, w_old, mu_old, _, beta, eps = (float(v) for v in self._x)
            sg_old = math.exp(-mu_old)
            v = w_old * sg_old
            var_v = sg_old * sg_old * (P[1, 1] - 2.0 * w_old * P[1, 2]
                                       + w_old * w_old * P[2, 2])
            var_beta = float(P[4, 4])
            var_eps = float(P[5, 5])
        else:
            v = 0.0
            var_v = self.params.init_climb_std_mps ** 2
            beta = 0.0
            var_beta = self.params.accel_bias_std_mps2 ** 2
            eps = 0.0
            var_eps = self.params.accel_scale_std ** 2
        if accel_bias_std_mps2 >= 0.0:
            var_beta = accel_bias_std_mps2 ** 2      # the caller's own prior (NaN: not set)
        # Jacobian of (m, mu, b) w.r.t. (h_v, h_p, h_p0): [1,0,0], [1/hv,-1/p,1/p], [0,0,1]
        var_mu = rv / (hv * hv) + (rp + rp0) / (p * p)
        floor = self.params.init_scale_rel_std_min ** 2
        if var_mu < floor:
            var_mu = floor
        self._x = np.array([hv, lam * v, mu, hp0, beta, eps])
        P = np.zeros((6, 6))
        P[0, 0] = rv
        P[0, 2] = P[2, 0] = rv / hv
        P[1, 1] = lam * lam * var_v
        P[2, 2] = var_mu
        P[2, 3] = P[3, 2] = rp0 / p
        P[3, 3] = rp0
        P[4, 4] = var_beta
        P[5, 5] = var_eps
        self._P = P
        self._hv = True
        self._sv = True
        self._travel = 0.0
        self._anchor = hv
        self._vrun = 0
        self._prun = 0
        self._pok = (math.nan, math.nan)

    def _apply_reset_scale(self) -> None:
        """Scale unknown: keep metric height/climb/biases, drop every covariance with
        ln(lambda).

        ``lambda`` stays frozen internally (m = lambda p_z at the frozen value), so the
        metric covariance is ``G P G^T`` with ``G`` rows ``[1,0,-m,0,0]``, ``[0,1,-w,0,0]``,
        ``0``, ``[0,0,0,1,0]``, ``[0,0,0,0,1]`` and the ln(lambda) row and column zero.
        """
        m, w = float(self._x[0]), float(self._x[1])
        G = np.eye(6)
        G[0, 2] = -m
        G[1, 2] = -w
        G[2, 2] = 0.0
        self._P = G @ self._P @ G.T
        self._sv = False
        self._travel = 0.0
        self._vrun = 0
        self._pok = (math.nan, math.nan)
