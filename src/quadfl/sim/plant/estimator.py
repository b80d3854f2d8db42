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
``default_rng([seed, 3])`` (streams 0 and 1 are :mod:`quadfl.sim.plant.noise`'s measurement noise and gusts),
so an estimate is deterministic for a seed.

The sensor and filter specs are :mod:`quadfl.scenario.sensors`; the same filters compiled are
:mod:`quadfl.sim.engine.estimator`, started from :class:`EstimatorSetup` (built here from this module's
own start). Pure numpy.
"""

from __future__ import annotations

import math

import numpy as np

from quadfl.model.kinematics import Trig, euler_components_from_quat, euler_rates_components, unwrap_near
from quadfl.model.state import QuadState
from quadfl.scenario.sensors import (
    EstimatorSpec,
    FixSpec,
    ImuSpec,
    alpha_beta_gains,
    check_estimator,
    complementary_times,
    steps_per_sample,
)
from quadfl.sim.engine import FIX_STREAM, IMU_STREAM, NoiseStream, noise_table, stream_generator
from quadfl.sim.engine import kernels as K

__all__ = [
    "propagate_nominal",
    "Imu",
    "Fix",
    "ErrorStateEkf",
    "ComplementaryFilter",
    "StateEstimator",
    "EstimatorSetup",
    "IMU_STREAM",
    "FIX_STREAM",
]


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
        self._normals = NoiseStream(seed, IMU_STREAM, 12)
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
        self._normals = NoiseStream(seed, FIX_STREAM, 6)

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
        alpha, beta = alpha_beta_gains(tau_p, zeta, t_fix)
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
        check_estimator(est, imu, fix, dt, "realism")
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


# ---- the estimator's configuration, work block and streams ------------------------------------------


def _stream_rows(samples: int) -> int:
    """Rows of a stream table holding ``samples`` rows, whole blocks of K.EST_BLOCK."""
    return -(-max(int(samples), 1) // K.EST_BLOCK) * K.EST_BLOCK


class EstimatorSetup:
    """One simulation's compiled estimator: its configuration ``ecfg`` (K.ECFG_SIZE, cfg[C_E:]), its
    kind (K.EST_EKF, K.EST_CF) and its initial work block ``block`` (without the stream tables'
    numbers when ``refill``), built from :class:`StateEstimator`'s own start
    (its turn-on biases, priors, assumed noise and gains), so the kernels start where it starts.

    ``steps``: the run's physics steps (full tables: every sample's numbers drawn at once);
    ``refill``: tables of that many blocks each, refilled as the simulation reads on
    (:class:`EstimatorStreams`)."""

    def __init__(self, realism, dt: float, g: float, initial: QuadState, seed: int, steps: int, refill: int = 0):
        est = StateEstimator(realism.imu, realism.fix, realism.estimator, dt, seed, initial, g=g)
        self.seed = int(seed)
        f = est.filter
        c = np.zeros(K.ECFG_SIZE)
        c[K.EC_IMUSTEPS], c[K.EC_FIXSTEPS], c[K.EC_DT], c[K.EC_G] = est.imu_steps, est.fix_steps, dt, g
        imu, fix = realism.imu, realism.fix
        c[K.EC_GN], c[K.EC_AN] = imu.gyro_noise, imu.accel_noise
        c[K.EC_WG], c[K.EC_WA] = est.sensor._walk_g, est.sensor._walk_a
        c[K.EC_PN], c[K.EC_QN] = fix.position_noise, fix.attitude_noise
        if isinstance(f, ComplementaryFilter):
            self.kind = K.EST_CF
            c[K.EC_KA], c[K.EC_ALPHA], c[K.EC_BETA] = f._k_a, f._alpha, f._beta_per_s
        else:
            self.kind = K.EST_EKF
            c[K.EC_SG], c[K.EC_SA], c[K.EC_SGW], c[K.EC_SAW] = f._sg, f._sa, f._sgw, f._saw
            c[K.EC_RP], c[K.EC_RA] = f._R[0, 0], f._R[3, 3]
        npend = est.imu_steps // est.fix_steps + 1  # fixes between two IMU samples, at most
        if refill:
            imu_rows = fix_rows = refill * K.EST_BLOCK
        else:
            imu_rows = _stream_rows(steps // est.imu_steps + 2)  # row 0: the turn-on biases
            fix_rows = _stream_rows(steps // est.fix_steps + 1)
        c[K.EC_IMUROWS], c[K.EC_FIXROWS], c[K.EC_NPEND], c[K.EC_REFILL] = imu_rows, fix_rows, npend, 1.0 * bool(refill)
        self.ecfg = c
        self.imu_base = K.EW_PEND + 8 * npend
        self.fix_base = self.imu_base + 12 * imu_rows
        self.size = self.fix_base + 6 * fix_rows
        b = np.zeros(self.size)
        b[K.EW_K0] = -1.0
        b[K.EW_JIMU] = 1.0  # row 0 gave the turn-on biases
        b[K.EW_YAW] = est._yaw
        b[K.EW_TBG : K.EW_TBG + 3] = est.sensor.gyro_bias
        b[K.EW_TBA : K.EW_TBA + 3] = est.sensor.accel_bias
        b[K.EW_P : K.EW_P + 3], b[K.EW_V : K.EW_V + 3], b[K.EW_Q : K.EW_Q + 4] = f.p_W, f.v_W, f.q_WB
        if not isinstance(f, ComplementaryFilter):  # the EKF's prior covariance
            b[K.EW_COV : K.EW_COV + 225] = f.P.ravel()
        if not refill:
            b[self.imu_base : self.fix_base] = noise_table(seed, IMU_STREAM, 12, imu_rows).ravel()
            b[self.fix_base :] = noise_table(seed, FIX_STREAM, 6, fix_rows).ravel()
        self.block = b

    def attach(self, cfg: np.ndarray, wk: np.ndarray, base: int) -> None:
        """Point ``cfg`` at the block written into ``wk`` at offset ``base``."""
        cfg[K.C_EST], cfg[K.C_EOFF] = self.kind, base
        cfg[K.C_E : K.C_E + K.ECFG_SIZE] = self.ecfg
        wk[base : base + self.size] = self.block


class EstimatorStreams:
    """The IMU and fix streams of N simulations' estimators (``wk`` (N, ...), their blocks at
    ``base``), refilled block by block as each reads on: a table of ``slots`` blocks holds blocks
    b .. b + slots - 1 around the next row; :meth:`refill` draws the next ones of each simulation
    whose reading moved into a new block (one simulation reads at most one row a physics step, so
    between two refills it reads at most ``slots - 1`` blocks: ``slots`` = 2 + rows a call may read
    / K.EST_BLOCK)."""

    def __init__(self, setups: list[EstimatorSetup], wk: np.ndarray, base: int, slots: int):
        self.wk, self.base, self.slots = wk, base, slots
        self.imu_base = base + setups[0].imu_base if setups else 0
        self.fix_base = base + setups[0].fix_base if setups else 0
        n = len(setups)
        self._rng = [[stream_generator(s.seed, IMU_STREAM), stream_generator(s.seed, FIX_STREAM)] for s in setups]
        self._drawn = np.zeros((n, 2), dtype=np.int64)
        for i in range(n):
            self.restart(i, setups[i].seed)

    def restart(self, i: int, seed: int) -> None:
        """Simulation i's streams from their start (a reset of its block): its first ``slots`` blocks."""
        self._rng[i] = [stream_generator(seed, IMU_STREAM), stream_generator(seed, FIX_STREAM)]
        self._drawn[i] = 0
        for _ in range(self.slots):
            self._draw(i, 0)
            self._draw(i, 1)

    def _draw(self, i: int, which: int) -> None:
        dim, base = (12, self.imu_base) if which == 0 else (6, self.fix_base)
        b = int(self._drawn[i, which])
        o = base + (b % self.slots) * K.EST_BLOCK * dim
        view = self.wk[i, o : o + K.EST_BLOCK * dim].reshape(K.EST_BLOCK, dim)
        self._rng[i][which].standard_normal(out=view)
        self._drawn[i, which] = b + 1

    def refill(self) -> None:
        """Draw each simulation's next blocks where its next row moved past a block boundary."""
        nxt = self.wk[:, [self.base + K.EW_JIMU, self.base + K.EW_JFIX]].astype(np.int64) // K.EST_BLOCK
        need = nxt + self.slots > self._drawn
        if not need.any():
            return
        for i, which in zip(*np.nonzero(need)):
            while self._drawn[i, which] < nxt[i, which] + self.slots:
                self._draw(int(i), int(which))
