"""Sensors and state estimators: an IMU, a position/attitude fix, and the estimate the controller reads.

The simulation loop calls :meth:`StateEstimator.update` once per physics step dt, before the controller,
with the TRUE state and the true specific force f_B = R_WB^T (p'' + g e3) [m/s^2] (what an ideal
accelerometer at the centre of mass reads). The driver

1. samples the IMU (:class:`ImuSpec`) every ``round(1 / (rate dt))`` physics steps: gyro and
   accelerometer with white noise and a bias random walk (plus an optional turn-on bias);
2. propagates the filter from its last time to the new sample, with the measurements interpolated
   linearly between the previous sample and this one (a second-order integrator, below);
3. samples the fix (:class:`FixSpec`: motion capture / GNSS-like position and attitude) at its own rate
   and corrects the filter with it (a fix between two IMU samples is fused, at its own time, once the
   second sample has arrived);
4. returns the estimate as a :class:`~quadfl.model.state.QuadState`; between IMU samples it extrapolates
   from the filter with the last sample held.

Two filters (:class:`EstimatorSpec` ``kind``):

* ``"ekf"``: the error-state extended Kalman filter of J. Sola, "Quaternion kinematics for the error-state
  Kalman filter", arXiv:1711.02508 (2017), sec. 5 (IMU-driven nominal and error-state kinematics, in
  discrete time) and sec. 6 (fusing the IMU with a complementary sensor: correction, injection, reset),
  with the local (body-frame) angular error q_true = q (x) Exp(d theta). Nominal state p_W, v_W,
  q_WB (body -> world, Hamilton, (w, x, y, z)), accelerometer bias a_b and gyro bias w_b; 15-dim error
  state dx = (dp, dv, d theta, da_b, dw_b) (Sola's order, without his gravity error dg: g is known).
* ``"complementary"``: attitude from gyro integration pulled toward the fix attitude with a time
  constant; position and velocity from accelerometer-driven prediction pulled toward the fix position
  by a second-order (alpha-beta) correction. Its default time constants are the steady-state Kalman
  gains of the decoupled linear problems (see :func:`complementary_times`).

Random streams: the IMU draws from ``numpy.random.default_rng([seed, 2])``, the fix from
``default_rng([seed, 3])`` (streams 0 and 1 are :mod:`quadfl.sim.realism`'s measurement noise and gusts),
so an estimate is deterministic for a seed.

Pure numpy; imports only :mod:`quadfl.model` and :mod:`quadfl.errors`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from quadfl.errors import ScenarioError, did_you_mean
from quadfl.model.kinematics import Trig, euler_components_from_quat, euler_rates_components, unwrap_near
from quadfl.model.state import QuadState

__all__ = [
    "ImuSpec",
    "FixSpec",
    "EstimatorSpec",
    "ESTIMATOR_KINDS",
    "parse_sensors",
    "steps_per_sample",
    "complementary_times",
    "propagate_nominal",
    "Imu",
    "Fix",
    "ErrorStateEkf",
    "ComplementaryFilter",
    "StateEstimator",
    "IMU_STREAM",
    "FIX_STREAM",
]

IMU_STREAM, FIX_STREAM = 2, 3
"""Second entries of the seed sequences ``[seed, stream]`` of the IMU and the fix generators."""

ESTIMATOR_KINDS = ("ekf", "complementary")

_BLOCK = 256
"""Standard normal samples are drawn in blocks of this many samples (the sequence does not depend on it)."""

# Floors of the EKF's assumed noise: a filter told a sensor is perfect stops listening to the others
# (its covariance collapses); these keep P positive definite and absorb the integrator's O(h^2) error.
_FLOOR_POSITION = 1e-4  # [m]
_FLOOR_ATTITUDE = 1e-4  # [rad]
_FLOOR_GYRO = 1e-5  # [rad/s] per sample
_FLOOR_ACCEL = 1e-4  # [m/s^2] per sample
_FLOOR_GYRO_WALK = 1e-6  # [rad/s/sqrt(s)]
_FLOOR_ACCEL_WALK = 1e-5  # [m/s^2/sqrt(s)]
_FLOOR_GYRO_BIAS = 1e-4  # [rad/s], prior std
_FLOOR_ACCEL_BIAS = 1e-3  # [m/s^2], prior std

# Complementary-filter time constants when the sensor specs give nothing to derive them from [s].
_CF_TIME_DEFAULT = 1.0
_CF_TIME_MAX = 10.0


# ---- specs --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ImuSpec:
    """``[realism.imu]``: a strapdown IMU at the centre of mass, axes along the body axes.

    Attributes
    ----------
    rate : sample rate [Hz]; the IMU samples every ``round(1 / (rate dt))`` physics steps (>= 1).
    gyro_noise : white noise std of each gyro sample [rad/s].
    gyro_bias_walk : gyro bias random walk [rad/s/sqrt(s)]: b_{j+1} = b_j + gyro_bias_walk sqrt(T) xi.
    accel_noise : white noise std of each accelerometer sample [m/s^2].
    accel_bias_walk : accelerometer bias random walk [m/s^2/sqrt(s)].
    gyro_bias_std : std of the turn-on gyro bias [rad/s], drawn per axis once, at the start.
    accel_bias_std : std of the turn-on accelerometer bias [m/s^2].
    """

    rate: float = 500.0
    gyro_noise: float = 0.0
    gyro_bias_walk: float = 0.0
    accel_noise: float = 0.0
    accel_bias_walk: float = 0.0
    gyro_bias_std: float = 0.0
    accel_bias_std: float = 0.0


@dataclass(frozen=True)
class FixSpec:
    """``[realism.fix]``: a position and attitude fix (motion capture / GNSS-like) at its own rate.

    Attributes
    ----------
    rate : sample rate [Hz]; a fix every ``round(1 / (rate dt))`` physics steps (>= 1).
    position_noise : white noise std of each position component [m], world frame.
    attitude_noise : std of each component of a small body-frame rotation [rad]:
        q_fix = q_WB (x) Exp(attitude_noise xi), xi standard normal (3,).
    """

    rate: float = 100.0
    position_noise: float = 0.0
    attitude_noise: float = 0.0


@dataclass(frozen=True)
class EstimatorSpec:
    """``[realism.estimator]``: which filter the controller reads, and its tuning.

    ``None`` means "derived from the sensor specs" (resolved by :class:`StateEstimator`).

    Attributes
    ----------
    kind : ``"ekf"`` (error-state EKF) or ``"complementary"``.

    EKF keys (assumed noise; ``None`` = the sensor spec's value; every assumed noise is floored at the
    value in parentheses, so that the covariance stays positive definite):

    gyro_noise : assumed gyro white noise per sample [rad/s] (default: ``imu.gyro_noise``, >= 1e-5).
    accel_noise : assumed accelerometer white noise per sample [m/s^2] (``imu.accel_noise``, >= 1e-4).
    gyro_bias_walk : assumed gyro bias walk [rad/s/sqrt(s)] (``imu.gyro_bias_walk``, >= 1e-6).
    accel_bias_walk : assumed accelerometer bias walk [m/s^2/sqrt(s)] (``imu.accel_bias_walk``, >= 1e-5).
    position_noise : assumed fix position noise [m] (``fix.position_noise``, >= 1e-4).
    attitude_noise : assumed fix attitude noise [rad] (``fix.attitude_noise``, >= 1e-4).
    initial_position_std : prior std of the initial position [m] (default: the assumed position noise).
    initial_velocity_std : prior std of the initial velocity [m/s].
    initial_attitude_std : prior std of the initial attitude [rad] (default: the assumed attitude noise).
    initial_gyro_bias_std : prior std of the gyro bias [rad/s] (default: ``imu.gyro_bias_std``, >= 1e-4).
    initial_accel_bias_std : prior std of the accelerometer bias [m/s^2] (``imu.accel_bias_std``, >= 1e-3).

    A prior that is given is taken as is (0 pins that block of the error state); only the defaults
    are floored.

    Complementary-filter keys (``None`` = :func:`complementary_times`):

    attitude_time : time constant tau_a [s] of the pull toward the fix attitude.
    position_time : tau_p = 1 / omega_n [s] of the second-order position/velocity correction.
    position_damping : its damping ratio zeta [-].
    """

    kind: str = "ekf"
    gyro_noise: float | None = None
    accel_noise: float | None = None
    gyro_bias_walk: float | None = None
    accel_bias_walk: float | None = None
    position_noise: float | None = None
    attitude_noise: float | None = None
    initial_position_std: float | None = None
    initial_velocity_std: float = 0.1
    initial_attitude_std: float | None = None
    initial_gyro_bias_std: float | None = None
    initial_accel_bias_std: float | None = None
    attitude_time: float | None = None
    position_time: float | None = None
    position_damping: float = 1.0 / math.sqrt(2.0)


_EKF_KEYS = frozenset(
    {
        "gyro_noise",
        "accel_noise",
        "gyro_bias_walk",
        "accel_bias_walk",
        "position_noise",
        "attitude_noise",
        "initial_position_std",
        "initial_velocity_std",
        "initial_attitude_std",
        "initial_gyro_bias_std",
        "initial_accel_bias_std",
    }
)
_CF_KEYS = frozenset({"attitude_time", "position_time", "position_damping"})
_IMU_KEYS = frozenset(f.name for f in fields(ImuSpec))
_FIX_KEYS = frozenset(f.name for f in fields(FixSpec))
_ESTIMATOR_KEYS = frozenset({"kind"}) | _EKF_KEYS | _CF_KEYS


# ---- parsing ------------------------------------------------------------------------------------------


def _show(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


MAX_SENSOR_VALUE = 1e6
"""Largest magnitude of a sensor or filter number (a rate [Hz], a noise, a time constant): far beyond
any sensor (1e6 rad/s of gyro noise), and small enough that squares and products stay finite."""


def _number(value: Any, key: str, *, positive: bool = False) -> float:
    """A finite number >= 0 (> 0 with ``positive``), else a one-line ScenarioError naming ``key``."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ScenarioError(f"{key}: expected a number, got {_show(value)}")
    try:
        finite = math.isfinite(value)
    except OverflowError:  # a TOML integer beyond the float range
        finite = False
    if not finite:
        raise ScenarioError(f"{key}: must be finite, got {_show(value)}")
    value = float(value)
    if abs(value) > MAX_SENSOR_VALUE:  # 1e308 noise would make inf, then NaN, inside the filter
        raise ScenarioError(f"{key}: {value:g} is beyond the {MAX_SENSOR_VALUE:g} a sensor or filter number may reach")
    if positive and value <= 0:
        raise ScenarioError(f"{key}: must be positive, got {value!r}")
    if value < 0:
        raise ScenarioError(f"{key}: must be >= 0, got {value!r}")
    return value


def _table(value: Any, key: str, allowed: frozenset[str]) -> dict:
    if not isinstance(value, dict):
        raise ScenarioError(f"{key}: expected a table, got {_show(value)}")
    unknown = sorted(map(str, set(value) - allowed))
    if unknown:
        raise ScenarioError(f"{key}.{unknown[0]}: unknown key; {did_you_mean(unknown[0], allowed, 'keys')}")
    return value


def steps_per_sample(rate: float, dt: float, key: str) -> int:
    """Physics steps between two samples of a sensor at ``rate`` [Hz]: round(1 / (rate dt)), at least 1.

    Raises
    ------
    ScenarioError
        ``"{key}: ..."`` when the sensor is faster than the physics step (fewer than one step apart).
    """
    if not rate * dt >= 1e-9:  # also a rate so small that rate * dt underflows to 0
        raise ScenarioError(f"{key}: {rate:g} Hz samples less than once in 1e9 steps of dt = {dt:g} s")
    n = round(1.0 / (rate * dt))
    if n < 1:
        raise ScenarioError(
            f"{key}: {rate:g} Hz is faster than the physics step dt = {dt:g} s (at most {1.0 / dt:g} Hz)"
        )
    return int(n)


def parse_sensors(
    value: dict, dt: float, key: str = "realism"
) -> tuple[ImuSpec | None, FixSpec | None, EstimatorSpec | None]:
    """The optional sub-tables ``imu``, ``fix`` and ``estimator`` of a ``[realism]`` table.

    Other keys of ``value`` are ignored (the rest of ``[realism]`` is parsed elsewhere). An empty table
    takes the defaults. An estimator needs both sensors, and sensors without an estimator feed nothing.

    Parameters
    ----------
    value : the ``[realism]`` table.
    dt : physics step [s] (a sensor may sample at most once per step).
    key : the table's name, the prefix of every message.

    Returns
    -------
    (imu, fix, estimator), all None when none of the three tables is present.

    Raises
    ------
    ScenarioError
        One line naming the offending key (``"realism.imu.rate: ..."``), with the nearest valid names
        for an unknown key.
    """
    if not isinstance(value, dict):
        raise ScenarioError(f"{key}: expected a table, got {_show(value)}")
    present = [name for name in ("imu", "fix", "estimator") if name in value]
    if not present:
        return None, None, None
    if "estimator" not in value:
        raise ScenarioError(
            f"{key}.estimator: [{key}.{present[0]}] feeds nothing; the controller reads an estimate: "
            f"add [{key}.estimator]"
        )
    for name in ("imu", "fix"):
        if name not in value:
            raise ScenarioError(
                f"{key}.{name}: the estimator needs an IMU and a fix: add [{key}.{name}] "
                "(an empty table takes the defaults)"
            )

    imu_table = _table(value["imu"], f"{key}.imu", _IMU_KEYS)
    imu_values = {
        name: _number(imu_table[name], f"{key}.imu.{name}", positive=name == "rate")
        for name in sorted(_IMU_KEYS)
        if name in imu_table
    }
    imu = ImuSpec(**imu_values)
    steps_per_sample(imu.rate, dt, f"{key}.imu.rate")

    fix_table = _table(value["fix"], f"{key}.fix", _FIX_KEYS)
    fix_values = {
        name: _number(fix_table[name], f"{key}.fix.{name}", positive=name == "rate")
        for name in sorted(_FIX_KEYS)
        if name in fix_table
    }
    fix = FixSpec(**fix_values)
    steps_per_sample(fix.rate, dt, f"{key}.fix.rate")

    table = _table(value["estimator"], f"{key}.estimator", _ESTIMATOR_KEYS)
    kind = table.get("kind", "ekf")
    if kind not in ESTIMATOR_KINDS:
        hint = did_you_mean(str(kind), ESTIMATOR_KINDS, "kinds")
        raise ScenarioError(f"{key}.estimator.kind: unknown estimator {_show(kind)}; {hint}")
    foreign = sorted(set(table) & (_CF_KEYS if kind == "ekf" else _EKF_KEYS))
    if foreign:
        other = "complementary" if kind == "ekf" else "ekf"
        raise ScenarioError(
            f"{key}.estimator.{foreign[0]}: a key of the {other} filter, but kind = {kind!r}; "
            f'set kind = "{other}" or remove it'
        )
    tuning = {
        name: _number(table[name], f"{key}.estimator.{name}", positive=name not in _NONNEGATIVE_TUNING)
        for name in sorted(_EKF_KEYS | _CF_KEYS)
        if name in table
    }
    est = EstimatorSpec(kind=kind, **tuning)
    _check_estimator(est, imu, fix, dt, key)
    return imu, fix, est


# Tuning keys that may be 0 (an assumed noise of 0 is floored; a prior of 0 on the velocity is not useful
# but harmless in the Joseph form). Time constants and the damping must be positive.
_NONNEGATIVE_TUNING = _EKF_KEYS


def _check_estimator(est: EstimatorSpec, imu: ImuSpec, fix: FixSpec, dt: float, key: str) -> None:
    """Reject an unknown kind and complementary tunings that are unstable (discrete alpha-beta conditions);
    ``key`` is the ``[realism]`` table's name."""
    if est.kind not in ESTIMATOR_KINDS:
        hint = did_you_mean(str(est.kind), ESTIMATOR_KINDS, "kinds")
        raise ScenarioError(f"{key}.estimator.kind: unknown estimator {_show(est.kind)}; {hint}")
    if est.kind != "complementary":
        return
    t_fix = steps_per_sample(fix.rate, dt, f"{key}.fix.rate") * dt
    tau_p = est.position_time if est.position_time is not None else complementary_times(imu, fix, dt)[1]
    alpha, beta = _alpha_beta(tau_p, est.position_damping, t_fix)
    # The alpha-beta filter's error dynamics are stable iff 0 < alpha, 0 < beta, 2 alpha + beta < 4
    # (Jury's test on z^2 - (2 - alpha - beta) z + (1 - alpha)).
    if not 2.0 * alpha + beta < 4.0:
        raise ScenarioError(
            f"{key}.estimator.position_time: tau_p = {tau_p:g} s with damping {est.position_damping:g} is "
            f"unstable at the fix period {t_fix:g} s (alpha = {alpha:.3g}, beta = {beta:.3g}; need "
            "2 alpha + beta < 4)"
        )


def _alpha_beta(tau_p: float, zeta: float, t_fix: float) -> tuple[float, float]:
    """Discrete gains of the position correction: alpha = 2 zeta T / tau_p, beta = (T / tau_p)^2.

    They sample the continuous observer p' = v + l1 e, v' = a + l2 e (e = p_fix - p) with l1 = 2 zeta omega_n,
    l2 = omega_n^2, omega_n = 1 / tau_p, at the fix period T: p += alpha e, v += (beta / T) e.
    """
    return 2.0 * zeta * t_fix / tau_p, (t_fix / tau_p) ** 2


def complementary_times(imu: ImuSpec, fix: FixSpec, dt: float) -> tuple[float, float]:
    """Default time constants (tau_a, tau_p) [s] of the complementary filter from the sensor specs.

    Each is the steady-state Kalman filter of the decoupled, linear, bias-free problem, in continuous
    time with the white-noise power spectral densities of the sampled sensors (per-sample variance times
    the sample period): gyro q_g = sigma_g^2 T_imu [rad^2/s], accelerometer q_a = sigma_a^2 T_imu
    [m^2/s^3], fix attitude r_a = sigma_att^2 T_fix [rad^2 s] and position r_p = sigma_p^2 T_fix [m^2 s].

    * Attitude, a single integrator theta' = omega + w with measurement theta + n: the Riccati equation
      gives the gain sqrt(q_g / r_a), so tau_a = sqrt(r_a / q_g).
    * Position, a double integrator p'' = a + w with measurement p + n: the gains are l1 = sqrt(2) omega_n,
      l2 = omega_n^2 with omega_n = (q_a / r_p)^(1/4) (critically placed at zeta = 1/sqrt(2)), so
      tau_p = (r_p / q_a)^(1/4). (E.g. Brown and Hwang, "Introduction to Random Signals and Applied Kalman
      Filtering", the steady-state filter of the position-velocity model.)

    The times are clipped to [shortest, 10 s], shortest = T_fix for tau_a and 2 T_fix for tau_p (stable
    discrete gains): a perfect fix (noise 0) gives the shortest, a perfect IMU the longest, neither
    noise 1 s.
    """
    t_imu = steps_per_sample(imu.rate, dt, "realism.imu.rate") * dt
    t_fix = steps_per_sample(fix.rate, dt, "realism.fix.rate") * dt

    def clipped(r: float, q: float, power: float, shortest: float) -> float:
        if r == 0 and q == 0:
            raw = _CF_TIME_DEFAULT
        elif q == 0:
            raw = _CF_TIME_MAX
        else:
            raw = (r / q) ** power
        return max(min(raw, _CF_TIME_MAX), shortest)

    tau_a = clipped(fix.attitude_noise**2 * t_fix, imu.gyro_noise**2 * t_imu, 0.5, t_fix)
    tau_p = clipped(fix.position_noise**2 * t_fix, imu.accel_noise**2 * t_imu, 0.25, 2.0 * t_fix)
    return tau_a, tau_p


# ---- quaternion and rotation helpers (Hamilton, (w, x, y, z), body -> world) --------------------------


def _skew(v: np.ndarray) -> np.ndarray:
    """[v]_x, the cross-product matrix: [v]_x u = v x u."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b of two 3-vectors (np.cross is slow on one pair)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a (x) b (Sola 2017, sec. 1.2, eq. of the quaternion product)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def _quat_exp(theta: np.ndarray) -> np.ndarray:
    """Exp(theta) = (cos(|theta|/2), sin(|theta|/2) theta/|theta|), a rotation vector [rad] to a unit
    quaternion (Sola 2017, sec. 2.4, the exponential map); a Taylor series near 0."""
    angle = math.sqrt(float(theta @ theta))
    if angle < 1e-6:
        # cos(a/2) = 1 - a^2/8 + O(a^4), sin(a/2)/a = 1/2 - a^2/48 + O(a^4): exact to double precision here.
        return np.concatenate([[1.0 - angle * angle / 8.0], theta * (0.5 - angle * angle / 48.0)])
    return np.concatenate([[math.cos(0.5 * angle)], theta * (math.sin(0.5 * angle) / angle)])


def _quat_log(q: np.ndarray) -> np.ndarray:
    """Log(q): the rotation vector [rad] of a unit quaternion, angle in [0, pi] (q and -q agree)."""
    if q[0] < 0:
        q = -q
    s = math.sqrt(float(q[1:] @ q[1:]))
    if s < 1e-9:
        return 2.0 * q[1:] / q[0]
    return q[1:] * (2.0 * math.atan2(s, q[0]) / s)


def _quat_conj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def _quat_rotation(q: np.ndarray) -> np.ndarray:
    """R{q}, body -> world (Sola 2017, sec. 2, the rotation matrix of a unit quaternion)."""
    w, x, y, z = q
    return np.array(
        [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
            [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
            [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
        ]
    )


def _normalized(q: np.ndarray) -> np.ndarray:
    q = q / math.sqrt(float(q @ q))
    return -q if q[0] < 0 else q


def propagate_nominal(
    p_W: np.ndarray,
    v_W: np.ndarray,
    q_WB: np.ndarray,
    omega0_B: np.ndarray,
    omega1_B: np.ndarray,
    f0_B: np.ndarray,
    f1_B: np.ndarray,
    h: float,
    g: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The nominal kinematics over one interval h [s], the (bias-corrected) IMU linear in time across it.

    p' = v, v' = R{q} f_B - g e3, q' = q (x) (0, omega_B / 2) (Sola 2017, sec. 5.3.1, the nominal state
    kinematics), integrated to second order in h with omega_B, f_B linear from (omega0, f0) at the start
    to (omega1, f1) at the end:

    * q1 = q0 (x) Exp(h (omega0 + omega1) / 2 + h^2 / 12 omega0 x omega1): the midpoint rotation plus the
      commutation (coning) term of a linearly varying rate; Sola 2017, sec. 4.6.2, the first-order
      quaternion integrator, q (x) (q{omega_bar h} + h^2/24 (0, omega0 x omega1)), whose vector part is
      half this rotation vector's correction;
    * a_W = R f_B - g e3 at both ends (R0 = R{q0}, R1 = R{q1}), then the trapezoidal rule
      v1 = v0 + h (a0 + a1) / 2 and p1 = p0 + h v0 + h^2 (2 a0 + a1) / 6 (exact for an a_W linear in t).

    Global error O(h^2) in p, v and the attitude.

    Returns
    -------
    (p1_W [m], v1_W [m/s], q1_WB, R0_WB): R0 for the error-state Jacobian.
    """
    dtheta = 0.5 * h * (omega0_B + omega1_B) + (h * h / 12.0) * _cross(omega0_B, omega1_B)
    q1 = _normalized(_quat_mul(q_WB, _quat_exp(dtheta)))
    R0, R1 = _quat_rotation(q_WB), _quat_rotation(q1)
    gravity_W = np.array([0.0, 0.0, -g])
    a0_W = R0 @ f0_B + gravity_W
    a1_W = R1 @ f1_B + gravity_W
    v1 = v_W + 0.5 * h * (a0_W + a1_W)
    p1 = p_W + h * v_W + (h * h / 6.0) * (2.0 * a0_W + a1_W)
    return p1, v1, q1, R0


# ---- sensors ------------------------------------------------------------------------------------------


class _Normals:
    """Standard normal vectors (dim,) from ``default_rng([seed, stream])``, drawn in blocks."""

    def __init__(self, seed: int, stream: int, dim: int) -> None:
        self._rng = np.random.default_rng([int(seed), stream])
        self._dim = dim
        self._block = np.empty((0, dim))
        self._i = 0

    def next(self) -> np.ndarray:
        if self._i == len(self._block):
            self._block = self._rng.standard_normal((_BLOCK, self._dim))
            self._i = 0
        out = self._block[self._i]
        self._i += 1
        return out


class Imu:
    """The IMU's true biases and its samples; stream ``[seed, 2]``.

    The first draw (6 of 12 numbers used) gives the turn-on biases b_g,0 = gyro_bias_std xi,
    b_a,0 = accel_bias_std xi; each sample then draws 12: gyro and accelerometer noise, then the two
    bias-walk increments.

    Sample j: from the second sample on the biases first walk, b_j = b_{j-1} + walk sqrt(T) xi (a Wiener
    process sampled at the period T [s]); then omega_m = omega_B + b_g,j + gyro_noise xi and
    f_m = f_B + b_a,j + accel_noise xi (the discrete IMU model of Sola 2017, sec. 5.4.3).

    Attributes
    ----------
    gyro_bias : the true gyro bias b_g (3,) [rad/s] of the latest sample (the turn-on bias before any).
    accel_bias : the true accelerometer bias b_a (3,) [m/s^2] of the latest sample.
    """

    def __init__(self, spec: ImuSpec, period: float, seed: int) -> None:
        self.spec = spec
        self.period = period
        self._normals = _Normals(seed, IMU_STREAM, 12)
        xi = self._normals.next()
        self.gyro_bias = spec.gyro_bias_std * xi[0:3]
        self.accel_bias = spec.accel_bias_std * xi[3:6]
        self._walk_g = spec.gyro_bias_walk * math.sqrt(period)
        self._walk_a = spec.accel_bias_walk * math.sqrt(period)
        self._samples = 0

    def sample(self, omega_B: np.ndarray, f_B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(omega_m [rad/s], f_m [m/s^2]) for the true body rate and specific force."""
        xi = self._normals.next()
        if self._samples:
            self.gyro_bias = self.gyro_bias + self._walk_g * xi[6:9]
            self.accel_bias = self.accel_bias + self._walk_a * xi[9:12]
        self._samples += 1
        s = self.spec
        gyro = omega_B + self.gyro_bias + s.gyro_noise * xi[0:3]
        accel = f_B + self.accel_bias + s.accel_noise * xi[3:6]
        return gyro, accel


class Fix:
    """Position and attitude fixes; stream ``[seed, 3]``, 6 draws a fix (position, then attitude).

    p_m = p_W + position_noise xi, q_m = q_WB (x) Exp(attitude_noise xi) (a body-frame small rotation).
    """

    def __init__(self, spec: FixSpec, seed: int) -> None:
        self.spec = spec
        self._normals = _Normals(seed, FIX_STREAM, 6)

    def sample(self, p_W: np.ndarray, q_WB: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(p_m [m], q_m (w, x, y, z)) of the true position and attitude."""
        xi = self._normals.next()
        p = p_W + self.spec.position_noise * xi[0:3]
        q = _normalized(_quat_mul(q_WB, _quat_exp(self.spec.attitude_noise * xi[3:6])))
        return p, q


# ---- filters ------------------------------------------------------------------------------------------

_P, _V, _TH, _BA, _BG = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
"""Blocks of the error state dx = (dp, dv, d theta, da_b, dw_b) (Sola 2017, sec. 5.3, without dg)."""


class ErrorStateEkf:
    """The error-state EKF (Sola 2017, secs. 5-6), local angular error; one IMU interval at a time.

    Attributes
    ----------
    p_W [m], v_W [m/s], q_WB (w, x, y, z), accel_bias [m/s^2], gyro_bias [rad/s] : the nominal state.
    P : (15, 15) covariance of dx = (dp, dv, d theta [rad, body frame], da_b, dw_b).
    """

    def __init__(
        self,
        p_W: np.ndarray,
        v_W: np.ndarray,
        q_WB: np.ndarray,
        g: float,
        noise: tuple[float, float, float, float],
        measurement: tuple[float, float],
        prior: tuple[float, float, float, float, float],
    ) -> None:
        """``noise`` = (gyro [rad/s], accel [m/s^2] per sample, gyro walk [rad/s/sqrt(s)], accel walk
        [m/s^2/sqrt(s)]); ``measurement`` = (position [m], attitude [rad]) std of a fix; ``prior`` =
        initial std of (p, v, theta, a_b, w_b)."""
        self.p_W = np.array(p_W, dtype=float)
        self.v_W = np.array(v_W, dtype=float)
        self.q_WB = _normalized(np.array(q_WB, dtype=float))
        self.accel_bias = np.zeros(3)
        self.gyro_bias = np.zeros(3)
        self.g = g
        self._sg, self._sa, self._sgw, self._saw = noise
        sp, sa = measurement
        self._R = np.diag([sp * sp] * 3 + [sa * sa] * 3)
        std = np.repeat(np.asarray(prior, dtype=float), 3)
        self.P = np.diag(std * std)
        self._diag = np.diag_indices(15)
        self._blocks: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    def propagate(self, h: float, gyro0: np.ndarray, gyro1: np.ndarray, accel0: np.ndarray, accel1: np.ndarray) -> None:
        """Advance by h [s] with the raw IMU linear from (gyro0, accel0) to (gyro1, accel1).

        Nominal state: :func:`propagate_nominal` with omega = omega_m - w_b, f = f_m - a_b (biases constant).
        Covariance: P <- F P F^T + Q with Sola 2017, sec. 5.4.3 (the error-state Jacobian and perturbation
        matrices), evaluated at the interval's start attitude R0 and mean corrected measurements:

            F = [[I, I h, 0,              0,     0   ],
                 [0, I,  -R0 [f]_x h,    -R0 h,  0   ],
                 [0, 0,   R{omega h}^T,  0,     -I h ],
                 [0, 0,   0,              I,     0   ],
                 [0, 0,   0,              0,     I   ]]
            Q = diag(0, sigma_a^2 h^2 I, sigma_g^2 h^2 I, sigma_aw^2 h I, sigma_gw^2 h I)

        (sigma_a, sigma_g: per-sample white noise; sigma_aw, sigma_gw: random walks per sqrt(s)).
        """
        w0, w1 = gyro0 - self.gyro_bias, gyro1 - self.gyro_bias
        f0, f1 = accel0 - self.accel_bias, accel1 - self.accel_bias
        self.p_W, self.v_W, q1, R0 = propagate_nominal(self.p_W, self.v_W, self.q_WB, w0, w1, f0, f1, h, self.g)
        self.q_WB = q1
        w_mean, f_mean = 0.5 * (w0 + w1), 0.5 * (f0 + f1)
        F, q_diag = self._constant_blocks(h)
        F[_V, _TH] = -R0 @ _skew(f_mean) * h
        F[_V, _BA] = -R0 * h
        F[_TH, _TH] = _quat_rotation(_quat_exp(w_mean * h)).T
        P = F @ self.P @ F.T
        P[self._diag] += q_diag
        self.P = 0.5 * (P + P.T)

    def _constant_blocks(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        """F with its h-only blocks (a fresh copy, the state-dependent blocks to fill) and diag(Q), per h."""
        cached = self._blocks.get(h)
        if cached is None:
            F = np.eye(15)
            F[_P, _V] = np.eye(3) * h
            F[_TH, _BG] = -np.eye(3) * h
            q = np.repeat([0.0, (self._sa * h) ** 2, (self._sg * h) ** 2, self._saw**2 * h, self._sgw**2 * h], 3)
            cached = self._blocks[h] = (F, q)
        return cached[0].copy(), cached[1]

    def correct(self, p_fix_W: np.ndarray, q_fix_WB: np.ndarray) -> None:
        """Fuse a fix (position and attitude), then inject the error and reset (Sola 2017, sec. 6).

        Observation (sec. 6.1): y = (p_fix - p, Log(q^* (x) q_fix)) = H dx + noise, H = [[I, 0, 0, 0, 0],
        [0, 0, I, 0, 0]] (the attitude innovation as a body-frame rotation vector, the local error's
        measurement); K = P H^T (H P H^T + V)^-1, dx = K y, P <- (I - K H) P (I - K H)^T + K V K^T (Joseph
        form). Injection (sec. 6.2): p += dp, v += dv, q <- q (x) Exp(d theta), a_b += da_b, w_b += dw_b.
        Reset (sec. 6.3): P <- G P G^T with G = diag(I, I, I - [d theta / 2]_x, I, I).
        """
        y = np.concatenate([p_fix_W - self.p_W, _quat_log(_quat_mul(_quat_conj(self.q_WB), q_fix_WB))])
        # H selects the position and attitude blocks: H P H^T and P H^T are sub-blocks of P.
        idx = np.r_[0:3, 6:9]
        PHt = self.P[:, idx]
        S = PHt[idx, :] + self._R
        K = np.linalg.solve(S, PHt.T).T  # S is symmetric: K = P H^T S^-1
        dx = K @ y
        IKH = np.eye(15)
        IKH[:, idx] -= K
        P = IKH @ self.P @ IKH.T + K @ self._R @ K.T
        self.p_W = self.p_W + dx[_P]
        self.v_W = self.v_W + dx[_V]
        self.q_WB = _normalized(_quat_mul(self.q_WB, _quat_exp(dx[_TH])))
        self.accel_bias = self.accel_bias + dx[_BA]
        self.gyro_bias = self.gyro_bias + dx[_BG]
        G = np.eye(15)
        G[_TH, _TH] -= _skew(0.5 * dx[_TH])
        P = G @ P @ G.T
        self.P = 0.5 * (P + P.T)


class ComplementaryFilter:
    """Attitude from the gyro pulled toward the fix attitude; position and velocity from the accelerometer
    pulled toward the fix position (second order). No bias estimate: a bias leaves a steady offset.

    * Prediction: :func:`propagate_nominal` with the raw IMU (the same integrator as the EKF's).
    * Attitude correction at a fix (a first-order filter on SO(3), as in Mahony, Hamel and Pflimlin,
      "Nonlinear complementary filters on the special orthogonal group", IEEE TAC 2008, proportional
      term, applied discretely): q <- q (x) Exp(k_a Log(q^* (x) q_fix)), k_a = 1 - exp(-T_fix / tau_a).
    * Position correction at a fix (the alpha-beta filter, the sampled observer p' = v + l1 e,
      v' = a + l2 e, l1 = 2 zeta / tau_p, l2 = 1 / tau_p^2): e = p_fix - p, p += alpha e,
      v += (beta / T_fix) e, alpha = 2 zeta T_fix / tau_p, beta = (T_fix / tau_p)^2.

    Attributes
    ----------
    p_W [m], v_W [m/s], q_WB (w, x, y, z) : the estimate; gyro_bias, accel_bias : zeros (not estimated).
    """

    def __init__(
        self,
        p_W: np.ndarray,
        v_W: np.ndarray,
        q_WB: np.ndarray,
        g: float,
        tau_a: float,
        tau_p: float,
        zeta: float,
        t_fix: float,
    ) -> None:
        self.p_W = np.array(p_W, dtype=float)
        self.v_W = np.array(v_W, dtype=float)
        self.q_WB = _normalized(np.array(q_WB, dtype=float))
        self.gyro_bias = np.zeros(3)
        self.accel_bias = np.zeros(3)
        self.g = g
        self._k_a = 1.0 - math.exp(-t_fix / tau_a)
        alpha, beta = _alpha_beta(tau_p, zeta, t_fix)
        self._alpha, self._beta_per_s = alpha, beta / t_fix

    def propagate(self, h: float, gyro0: np.ndarray, gyro1: np.ndarray, accel0: np.ndarray, accel1: np.ndarray) -> None:
        """Advance by h [s] with the IMU linear from (gyro0, accel0) to (gyro1, accel1)."""
        self.p_W, self.v_W, self.q_WB, _ = propagate_nominal(
            self.p_W, self.v_W, self.q_WB, gyro0, gyro1, accel0, accel1, h, self.g
        )

    def correct(self, p_fix_W: np.ndarray, q_fix_WB: np.ndarray) -> None:
        """Pull the attitude and the position/velocity toward a fix (the gains above)."""
        e_theta = _quat_log(_quat_mul(_quat_conj(self.q_WB), q_fix_WB))
        self.q_WB = _normalized(_quat_mul(self.q_WB, _quat_exp(self._k_a * e_theta)))
        e = p_fix_W - self.p_W
        self.p_W = self.p_W + self._alpha * e
        self.v_W = self.v_W + self._beta_per_s * e


# ---- the driver ---------------------------------------------------------------------------------------


class StateEstimator:
    """IMU, fix and filter, stepped once per physics step; the controller reads :meth:`update`'s estimate.

    Parameters
    ----------
    imu, fix, est : the specs (:func:`parse_sensors`).
    dt : physics step [s].
    seed : seed of the sensor streams (``[seed, 2]`` IMU, ``[seed, 3]`` fix).
    initial : the filter's initial estimate, the state at the first :meth:`update`'s time.
    g : gravity [m/s^2], world -z.

    Sampling is anchored at the first call: the IMU samples at step k0 and every ``imu_steps`` steps
    after, the fix at k0 and every ``fix_steps`` steps.

    Attributes
    ----------
    imu_steps, fix_steps : physics steps per IMU sample and per fix.
    sensor : the :class:`Imu` (its true biases); fixer : the :class:`Fix`.
    filter : the :class:`ErrorStateEkf` or :class:`ComplementaryFilter`.
    last_fix : (p_m [m], q_m) of the latest fix, or None.
    """

    def __init__(
        self,
        imu: ImuSpec,
        fix: FixSpec,
        est: EstimatorSpec,
        dt: float,
        seed: int,
        initial: QuadState,
        g: float = 9.81,
    ) -> None:
        self.imu_steps = steps_per_sample(imu.rate, dt, "realism.imu.rate")
        self.fix_steps = steps_per_sample(fix.rate, dt, "realism.fix.rate")
        _check_estimator(est, imu, fix, dt, "realism")
        self.dt = dt
        self.g = g
        self.spec = est
        t_imu, t_fix = self.imu_steps * dt, self.fix_steps * dt
        self.sensor = Imu(imu, t_imu, seed)
        self.fixer = Fix(fix, seed)
        p0 = np.array(initial.position, dtype=float)
        v0 = np.array(initial.velocity, dtype=float)
        q0 = np.array(initial.quaternion, dtype=float)
        self.filter: ErrorStateEkf | ComplementaryFilter
        if est.kind == "ekf":

            def assumed(value: float | None, spec_value: float, floor: float) -> float:
                """The tuning value, else the sensor spec's; never below the floor."""
                return max(spec_value if value is None else value, floor)

            sp = assumed(est.position_noise, fix.position_noise, _FLOOR_POSITION)
            sa = assumed(est.attitude_noise, fix.attitude_noise, _FLOOR_ATTITUDE)
            noise = (
                assumed(est.gyro_noise, imu.gyro_noise, _FLOOR_GYRO),
                assumed(est.accel_noise, imu.accel_noise, _FLOOR_ACCEL),
                assumed(est.gyro_bias_walk, imu.gyro_bias_walk, _FLOOR_GYRO_WALK),
                assumed(est.accel_bias_walk, imu.accel_bias_walk, _FLOOR_ACCEL_WALK),
            )
            # Priors: a value given is taken as is (0 pins that block); the defaults are floored.
            prior = (
                sp if est.initial_position_std is None else est.initial_position_std,
                est.initial_velocity_std,
                sa if est.initial_attitude_std is None else est.initial_attitude_std,
                max(imu.accel_bias_std, _FLOOR_ACCEL_BIAS)
                if est.initial_accel_bias_std is None
                else est.initial_accel_bias_std,
                max(imu.gyro_bias_std, _FLOOR_GYRO_BIAS)
                if est.initial_gyro_bias_std is None
                else est.initial_gyro_bias_std,
            )
            self.filter = ErrorStateEkf(p0, v0, q0, g, noise, (sp, sa), prior)
        else:
            tau_a, tau_p = complementary_times(imu, fix, dt)
            tau_a = est.attitude_time if est.attitude_time is not None else tau_a
            tau_p = est.position_time if est.position_time is not None else tau_p
            self.filter = ComplementaryFilter(p0, v0, q0, g, tau_a, tau_p, est.position_damping, t_fix)
        self.last_fix: tuple[np.ndarray, np.ndarray] | None = None
        self._k0: int | None = None
        self._k_filter = 0  # step of the filter's state
        self._k_sample = 0  # step of the last IMU sample
        self._sample: tuple[np.ndarray, np.ndarray] | None = None  # last raw (gyro, accel)
        self._pending: list[tuple[int, np.ndarray, np.ndarray]] = []  # fixes since the last sample
        self._yaw = float(np.asarray(initial.attitude, dtype=float)[2])

    def update(self, k: int, state: QuadState, specific_force_B: np.ndarray) -> QuadState:
        """The estimate at physics step k (time k dt), from the true state and specific force f_B [m/s^2].

        Call it once per physics step, k increasing (a sample draws from the streams).

        At an IMU step: sample, and propagate the filter from its step to k with the IMU linear between
        the previous sample and this one. At a fix step: sample the fix and correct the filter, at once
        when an IMU sample came at k too, else when the next IMU sample arrives (the filter then
        propagates to the fix's step, corrects, and propagates on: second order as well). Returns the
        filter's state at k, or between IMU samples its extrapolation with the last sample held (not
        stored: the next sample integrates the interval again).

        Returns
        -------
        QuadState with position, velocity, Euler attitude (yaw continuous), attitude_rate
        J(alpha)^-1 (omega_m - w_b) [rad/s], and the quaternion, rotation and body rate it came from.
        """
        f = self.filter
        if self._k0 is None:
            self._k0 = self._k_filter = self._k_sample = k
        phase = k - self._k0
        if phase % self.imu_steps == 0:
            gyro, accel = self.sensor.sample(np.asarray(state.body_rate, float), np.asarray(specific_force_B, float))
            if self._sample is not None and k > self._k_filter:
                g_prev, a_prev = self._sample
                k_prev = self._k_sample

                def measured_at(j: int) -> tuple[np.ndarray, np.ndarray]:
                    # The IMU at step j, linear between the previous sample and this one.
                    s = (j - k_prev) / (k - k_prev)
                    return g_prev + s * (gyro - g_prev), a_prev + s * (accel - a_prev)

                # Fixes that came between the samples: propagate to each, correct, go on.
                for k_fix, p_m, q_m in self._pending:
                    (g0, a0), (g1, a1) = measured_at(self._k_filter), measured_at(k_fix)
                    f.propagate((k_fix - self._k_filter) * self.dt, g0, g1, a0, a1)
                    f.correct(p_m, q_m)
                    self._k_filter = k_fix
                g0, a0 = measured_at(self._k_filter)
                f.propagate((k - self._k_filter) * self.dt, g0, gyro, a0, accel)
            self._pending = []
            self._sample, self._k_sample, self._k_filter = (gyro, accel), k, k
        if phase % self.fix_steps == 0:
            p_m, q_m = self.fixer.sample(np.asarray(state.position, float), np.asarray(state.quaternion, float))
            self.last_fix = (p_m, q_m)
            if k == self._k_filter:
                f.correct(p_m, q_m)
            else:
                # Between IMU samples: fused when the next sample brackets it (the estimate meanwhile
                # is the held extrapolation, without this fix: a delay of less than one IMU period).
                self._pending.append((k, p_m, q_m))
        return self._estimate(k)

    def _estimate(self, k: int) -> QuadState:
        f = self.filter
        p, v, q = f.p_W, f.v_W, f.q_WB
        omega = np.zeros(3) if self._sample is None else self._sample[0] - f.gyro_bias
        if k > self._k_filter and self._sample is not None:
            # Hold the last sample: q (x) Exp(omega tau), v + a tau, p + v tau + a tau^2 / 2.
            tau = (k - self._k_filter) * self.dt
            a_W = _quat_rotation(q) @ (self._sample[1] - f.accel_bias) - np.array([0.0, 0.0, self.g])
            p = p + v * tau + 0.5 * tau * tau * a_W
            v = v + a_W * tau
            q = _normalized(_quat_mul(q, _quat_exp(omega * tau)))
        # kinematics' component formulas on floats (the scalar path of euler_from_quat and
        # euler_rates_from_body_rates): one vehicle, no array overhead.
        w, x, y, z = q.tolist()
        phi, theta, psi = euler_components_from_quat(w, x, y, z)
        psi = unwrap_near(psi, self._yaw)
        self._yaw = psi
        rates = euler_rates_components(Trig(phi, theta, psi), *omega.tolist())
        return QuadState.measured(
            p.copy(),
            v.copy(),
            np.array([phi, theta, psi]),
            np.array(rates),
            rotation=_quat_rotation(q),
            quaternion=q.copy(),
            body_rate=omega,
        )

    def error_state(self, state: QuadState) -> np.ndarray:
        """dx (15,) of the true ``state`` and the true IMU biases against the filter (the EKF's error
        convention: p - p_hat, v - v_hat, Log(q_hat^* (x) q), b_a - b_a_hat, b_g - b_g_hat), for NEES.

        The true biases are those of the latest IMU sample; call it right after :meth:`update` at an IMU
        step.
        """
        f = self.filter
        q_true = np.asarray(state.quaternion, float)
        return np.concatenate(
            [
                np.asarray(state.position, float) - f.p_W,
                np.asarray(state.velocity, float) - f.v_W,
                _quat_log(_quat_mul(_quat_conj(f.q_WB), q_true)),
                self.sensor.accel_bias - f.accel_bias,
                self.sensor.gyro_bias - f.gyro_bias,
            ]
        )
