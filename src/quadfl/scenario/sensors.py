"""The sensors and the state estimator of a scenario: the ``[realism.imu]``, ``[realism.fix]`` and
``[realism.estimator]`` tables, parsed and checked (:func:`parse_sensors`).

:class:`ImuSpec` is the IMU (gyro and accelerometer: rate, white noise, bias random walk, turn-on bias),
:class:`FixSpec` the position/attitude fix (motion capture or GNSS-like: rate and noise), and
:class:`EstimatorSpec` the filter the controller reads (``kind`` ``"ekf"`` or ``"complementary"``, its
assumed noise and time constants). The filters that run them are :mod:`quadfl.sim.plant.estimator`
(Python) and :mod:`quadfl.sim.engine.estimator` (compiled). Part of the scenario file format; imports
only :mod:`quadfl.model` and :mod:`quadfl.errors`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

from quadfl.errors import ScenarioError, did_you_mean

__all__ = [
    "ImuSpec",
    "FixSpec",
    "EstimatorSpec",
    "ESTIMATOR_KINDS",
    "parse_sensors",
    "steps_per_sample",
    "complementary_times",
    "alpha_beta_gains",
    "check_estimator",
]

ESTIMATOR_KINDS = ("ekf", "complementary")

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

    def sensor(name: str, keys, spec):
        """The ``[key.name]`` table as ``spec`` (its numbers checked, the rate positive and whole steps of dt)."""
        table = _table(value[name], f"{key}.{name}", keys)
        values = {k: _number(table[k], f"{key}.{name}.{k}", positive=k == "rate") for k in sorted(keys) if k in table}
        out = spec(**values)
        steps_per_sample(out.rate, dt, f"{key}.{name}.rate")
        return out

    imu = sensor("imu", _IMU_KEYS, ImuSpec)
    fix = sensor("fix", _FIX_KEYS, FixSpec)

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
    check_estimator(est, imu, fix, dt, key)
    return imu, fix, est


# Tuning keys that may be 0 (an assumed noise of 0 is floored; a prior of 0 on the velocity is not useful
# but harmless in the Joseph form). Time constants and the damping must be positive.
_NONNEGATIVE_TUNING = _EKF_KEYS


def check_estimator(est: EstimatorSpec, imu: ImuSpec, fix: FixSpec, dt: float, key: str) -> None:
    """Reject an unknown kind and complementary tunings that are unstable (discrete alpha-beta conditions);
    ``key`` is the ``[realism]`` table's name."""
    if est.kind not in ESTIMATOR_KINDS:
        hint = did_you_mean(str(est.kind), ESTIMATOR_KINDS, "kinds")
        raise ScenarioError(f"{key}.estimator.kind: unknown estimator {_show(est.kind)}; {hint}")
    if est.kind != "complementary":
        return
    t_fix = steps_per_sample(fix.rate, dt, f"{key}.fix.rate") * dt
    tau_p = est.position_time if est.position_time is not None else complementary_times(imu, fix, dt)[1]
    alpha, beta = alpha_beta_gains(tau_p, est.position_damping, t_fix)
    # The alpha-beta filter's error dynamics are stable iff 0 < alpha, 0 < beta, 2 alpha + beta < 4
    # (Jury's test on z^2 - (2 - alpha - beta) z + (1 - alpha)).
    if not 2.0 * alpha + beta < 4.0:
        raise ScenarioError(
            f"{key}.estimator.position_time: tau_p = {tau_p:g} s with damping {est.position_damping:g} is "
            f"unstable at the fix period {t_fix:g} s (alpha = {alpha:.3g}, beta = {beta:.3g}; need "
            "2 alpha + beta < 4)"
        )


def alpha_beta_gains(tau_p: float, zeta: float, t_fix: float) -> tuple[float, float]:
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
