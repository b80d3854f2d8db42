"""quadfl.sim.plant.estimator: the IMU, the fix, the error-state EKF and the complementary filter.

All on a synthetic trajectory with closed-form p, p', p'', attitude and rates (a banked circle with a
climb), so the true specific force f_B = R^T (p'' + g e3) and body rates are exact: the only errors
are the filters' integration and the sensors' noise.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from scipy import stats
from scipy.spatial.transform import Rotation

from quadfl.errors import ScenarioError
from quadfl.model.kinematics import rotation_matrix
from quadfl.model.state import QuadState
from quadfl.scenario.sensors import EstimatorSpec, FixSpec, ImuSpec, complementary_times, parse_sensors
from quadfl.sim.plant.estimator import Fix, Imu, StateEstimator, _quat_log, _quat_mul

G = 9.81
RADIUS, RATE = 2.0, 1.5  # circle [m], angular rate [rad/s]: 3 m/s, 4.5 m/s^2 centripetal


def truth(t: float) -> tuple[QuadState, np.ndarray]:
    """The true state at t [s] and the true specific force f_B [m/s^2] (closed forms).

    p = (r cos wt, r sin wt, 1 + 0.2 sin 2wt); alpha = (0.3 sin wt, 0.2 cos wt, wt + 0.1) (banked, yawing
    with the circle; the attitude need not be a quadrotor's, the estimator is kinematic).
    """
    w = RATE
    c, s, c2, s2 = math.cos(w * t), math.sin(w * t), math.cos(2 * w * t), math.sin(2 * w * t)
    p = np.array([RADIUS * c, RADIUS * s, 1.0 + 0.2 * s2])
    v = np.array([-RADIUS * w * s, RADIUS * w * c, 0.4 * w * c2])
    a = np.array([-RADIUS * w * w * c, -RADIUS * w * w * s, -0.8 * w * w * s2])
    alpha = np.array([0.3 * s, 0.2 * c, w * t + 0.1])
    alpha_dot = np.array([0.3 * w * c, -0.2 * w * s, w])
    state = QuadState(p, v, alpha, alpha_dot)
    f_B = rotation_matrix(alpha).T @ (a + np.array([0.0, 0.0, G]))
    return state, f_B


def attitude_error(estimate: QuadState, state: QuadState) -> float:
    """Angle [rad] of the rotation between the estimated and the true attitude."""
    q = np.asarray(estimate.quaternion)
    r = np.asarray(state.quaternion)
    return 2.0 * math.acos(min(1.0, abs(float(q @ r))))


def fly(imu: ImuSpec, fix: FixSpec, est: EstimatorSpec, dt: float, T: float, seed: int = 0) -> dict[str, np.ndarray]:
    """Run the estimator on the trajectory over [0, T]; errors at every physics step, and its outputs."""
    estimator = StateEstimator(imu, fix, est, dt, seed, truth(0.0)[0])
    n = int(round(T / dt))
    out: dict[str, list] = {key: [] for key in ("p", "v", "theta", "rate", "p_err", "v_err", "fix_err", "x")}
    for k in range(n + 1):
        state, f_B = truth(k * dt)
        e = estimator.update(k, state, f_B)
        out["p_err"].append(e.position - state.position)
        out["v_err"].append(e.velocity - state.velocity)
        out["p"].append(np.linalg.norm(e.position - state.position))
        out["v"].append(np.linalg.norm(e.velocity - state.velocity))
        out["theta"].append(attitude_error(e, state))
        out["rate"].append(np.linalg.norm(e.attitude_rate - state.attitude_rate))
        assert estimator.last_fix is not None
        out["fix_err"].append(estimator.last_fix[0] - state.position)
        out["x"].append(e.as_vector())
    return {key: np.array(val) for key, val in out.items()}


# ---- 1. noise-free: the integrators' order ------------------------------------------------------------


@functools.cache
def _derivative_bounds(T: float) -> dict[str, float]:
    """Maxima over [0, T] of |a_W'| [m/s^3], |a_W''| [m/s^4], |omega_B'| [rad/s^2], |omega_B''| [rad/s^3],
    |f_B| [m/s^2] and |omega_B| [rad/s] (a_W = R f_B - g e3 = p''), by central differences of the closed forms."""
    e = 1e-3

    def a_W(t: float) -> np.ndarray:
        state, f_B = truth(t)
        return rotation_matrix(state.attitude) @ f_B

    def w(t: float) -> np.ndarray:
        return np.asarray(truth(t)[0].body_rate)

    ts = np.linspace(0.0, T, 401)
    return {
        "jerk": max(np.linalg.norm((a_W(t + e) - a_W(t - e)) / (2 * e)) for t in ts),
        "A": max(np.linalg.norm((a_W(t + e) - 2 * a_W(t) + a_W(t - e)) / e**2) for t in ts),
        "wdot": max(np.linalg.norm((w(t + e) - w(t - e)) / (2 * e)) for t in ts),
        "W": max(np.linalg.norm((w(t + e) - 2 * w(t) + w(t - e)) / e**2) for t in ts),
        "F": max(np.linalg.norm(truth(t)[1]) for t in ts),
        "omega": max(np.linalg.norm(w(t)) for t in ts),
    }


def _inertial_bounds(h: float, T: float) -> dict[str, float]:
    """Leading-order upper bounds on the dead-reckoning error after T [s] at the IMU period h [s].

    The integrator (trapezoidal in a_W and in omega_B, the position exact for a linear a_W) commits a
    local error h^3/12 |a_W''| in v and h^3/12 |omega_B''| in the attitude per step, so after T:
    d theta <= T h^2/12 W; dv <= h^2/12 (T A + F T^2/2 W) (the tilt error turns f_B into a world error);
    dp <= the integral of dv = h^2/12 (T^2/2 A + F T^3/6 W). alpha' = J^-1 omega_B is Lipschitz in alpha
    with constant ~ |omega_B| / cos^2(theta) (theta <= 0.2 rad here): d alpha' <= 1.1 |omega_B| d theta.
    The triangle inequality makes these upper bounds; the neglected terms are O(h^3) (factor 1.5).
    """
    d = _derivative_bounds(T)
    A, W, F, Om = d["A"], d["W"], d["F"], d["omega"]
    c = 1.5 * h * h / 12.0
    theta = c * T * W
    return {
        "theta": theta,
        "v": c * (T * A + F * T * T / 2 * W),
        "p": c * (T * T / 2 * A + F * T**3 / 6 * W),
        "rate": 1.1 / math.cos(0.2) ** 2 * Om * theta,
    }


@pytest.mark.parametrize("kind", ["ekf", "complementary"])
def test_noise_free_dead_reckoning_is_second_order_in_the_imu_period(kind):
    # One fix only (at t = 0, the exact initial state): the estimate is pure IMU integration for 1 s.
    T = 1.0
    errors = {}
    for rate in (250.0, 500.0, 1000.0):
        dt = 1.0 / rate  # the IMU samples every physics step
        run = fly(ImuSpec(rate=rate), FixSpec(rate=0.2), EstimatorSpec(kind=kind), dt, T)
        errors[rate] = {q: run[q][-1] for q in ("p", "v", "theta", "rate")}
        bound = _inertial_bounds(dt, T)
        for q in errors[rate]:
            assert errors[rate][q] <= bound[q], (rate, q, errors[rate][q], bound[q])
    # Second order: halving h divides every error by 4 (a first-order integrator, e.g. a zero-order hold
    # of the IMU or a rotation without its midpoint, would give 2).
    for q in ("p", "v", "theta", "rate"):
        for coarse, fine in ((250.0, 500.0), (500.0, 1000.0)):
            assert 3.8 < errors[coarse][q] / errors[fine][q] < 4.2, (q, coarse, errors[coarse][q] / errors[fine][q])


@pytest.mark.parametrize("kind", ["ekf", "complementary"])
@pytest.mark.parametrize(
    ("dt", "imu_rate", "every", "fix_rate"),
    [
        # IMU every 4 physics steps (the last sample held in between), a fix at every 5th sample.
        (0.0005, 500.0, 4, 100.0),
        # IMU every 3 steps, fix every 5: most fixes fall between two samples and are fused at their time.
        (0.001, 1000.0 / 3, 3, 200.0),
    ],
)
def test_noise_free_filters_track_between_imu_samples_and_fixes(kind, dt, imu_rate, every, fix_rate):
    T = 1.0
    run = fly(ImuSpec(rate=imu_rate), FixSpec(rate=fix_rate), EstimatorSpec(kind=kind), dt, T)
    bound = _inertial_bounds(every * dt, T)
    d = _derivative_bounds(T)
    # A noise-free fix only pulls the estimate toward the truth (a correction with a wrong sign or frame
    # pushes it away and fails this), so at the IMU samples the dead-reckoning bound over the run holds.
    for q in ("p", "v", "theta", "rate"):
        assert run[q][::every].max() <= bound[q], (q, run[q][::every].max(), bound[q])
    # Between samples the estimate is the last sample held for tau <= 3 dt; the error it adds to the
    # sample step's is, to leading order, |a_W'| tau^3 / 6 in p and |a_W'| tau^2 / 2 in v (a constant
    # a_W instead of the true one), plus the sample step's own errors carried over tau
    # (dv tau and f_B d theta tau^2 / 2 in p, f_B d theta tau in v); a factor 1.5 for what is neglected.
    tau = (every - 1) * dt
    growth = {
        "p": 1.5 * (d["jerk"] * tau**3 / 6 + bound["v"] * tau + d["F"] * bound["theta"] * tau**2 / 2),
        "v": 1.5 * (d["jerk"] * tau**2 / 2 + d["F"] * bound["theta"] * tau),
    }
    for q in ("p", "v"):
        err = run[f"{q}_err"]
        step = np.arange(len(err))
        added = np.linalg.norm(err - err[step - step % every], axis=1)
        assert added.max() <= growth[q], (q, added.max(), growth[q])
    # The attitude and its rate over the hold: |omega_B'| tau^2 / 2 and |omega_B'| tau (times 1.1 for J^-1).
    assert run["theta"].max() <= bound["theta"] + d["wdot"] * tau**2 / 2
    assert run["rate"].max() <= bound["rate"] + 1.1 / math.cos(0.2) ** 2 * d["wdot"] * tau


# ---- 2. noise and bias walks: the sensors, and EKF consistency ---------------------------------------


def test_sensor_noise_and_bias_walk_have_their_specified_statistics():
    # Sample std of n normal draws has relative error 1 / sqrt(2 n): 9000 draws -> 0.75 %, so 5 % is
    # > 6 sigma, while a walk scaled by T instead of sqrt(T) (here 22x too small) or noise in the wrong
    # units fails by far.
    T = 0.002
    zero = np.zeros(3)
    imu = Imu(ImuSpec(rate=500.0, gyro_bias_walk=0.01, accel_noise=0.2), T, seed=5)
    samples = [imu.sample(zero, zero) for _ in range(3001)]
    gyro = np.array([g for g, _ in samples])  # zero noise: the bias path itself
    accel = np.array([a for _, a in samples])  # zero bias: the noise itself
    assert np.abs(gyro[0]).max() == 0.0  # the first sample carries the turn-on bias (0 here)
    np.testing.assert_allclose(np.diff(gyro, axis=0).std(), 0.01 * math.sqrt(T), rtol=0.05)
    np.testing.assert_allclose(accel.std(), 0.2, rtol=0.05)
    # Turn-on biases over 300 seeds (900 draws, 2.4 % std error): std = gyro_bias_std.
    turn_on = np.array([Imu(ImuSpec(gyro_bias_std=0.02), T, seed).gyro_bias for seed in range(300)])
    np.testing.assert_allclose(turn_on.std(), 0.02, rtol=0.15)
    # The fix: position noise in the world frame, attitude noise a body-frame rotation vector,
    # R_m = R Exp([n]_x), so n = rotvec(R^T R_m).
    fix = Fix(FixSpec(position_noise=0.03, attitude_noise=0.01), seed=5)
    state = truth(0.7)[0]
    R_true = np.asarray(state.rotation)
    p_err, n = [], []
    for _ in range(3000):
        p_m, q_m = fix.sample(np.asarray(state.position), np.asarray(state.quaternion))
        p_err.append(p_m - state.position)
        R_m = Rotation.from_quat(np.r_[q_m[1:], q_m[0]]).as_matrix()  # scipy's order is (x, y, z, w)
        n.append(Rotation.from_matrix(R_true.T @ R_m).as_rotvec())
    np.testing.assert_allclose(np.std(p_err), 0.03, rtol=0.05)
    np.testing.assert_allclose(np.std(n), 0.01, rtol=0.05)
    assert np.abs(np.mean(n, axis=0)).max() < 5 * 0.01 / math.sqrt(3000)


NOISY_IMU = ImuSpec(
    rate=500.0,
    gyro_noise=0.003,  # [rad/s] per sample
    gyro_bias_walk=1e-4,  # [rad/s/sqrt(s)]
    accel_noise=0.05,  # [m/s^2] per sample
    accel_bias_walk=1e-3,  # [m/s^2/sqrt(s)]
    gyro_bias_std=0.01,  # turn-on bias [rad/s]
    accel_bias_std=0.05,  # [m/s^2]
)
NOISY_FIX = FixSpec(rate=50.0, position_noise=0.02, attitude_noise=0.01)


class CompiledEstimator:
    """The compiled estimator (quadfl.sim.engine.estimator.estimate, the engine's entry point) behind
    StateEstimator's interface: update(k, state, f_B) -> QuadState, filter.P, error_state(state)."""

    def __init__(self, imu, fix, est, dt: float, seed: int, initial: QuadState, g: float = G):
        from types import SimpleNamespace

        from quadfl.sim.engine import K
        from quadfl.sim.engine.cache import load
        from quadfl.sim.plant.estimator import EstimatorSetup

        self.K = K
        setup = EstimatorSetup(SimpleNamespace(imu=imu, fix=fix, estimator=est), dt, g, initial, seed, 20000)
        self.cfg = np.zeros(K.CFG_SIZE)
        self.wk = np.zeros(setup.size)
        setup.attach(self.cfg, self.wk, 0)
        self.filter = self  # .P, as StateEstimator.filter.P
        self._estimate = load().estimate
        self._s = np.zeros(K.STATE_SIZE)

    @property
    def P(self) -> np.ndarray:
        return self.wk[self.K.EW_COV : self.K.EW_COV + 225].reshape(15, 15)

    def update(self, k: int, state: QuadState, f_B: np.ndarray) -> QuadState:
        K, s = self.K, self._s
        s[K.S_P : K.S_P + 3], s[K.S_V : K.S_V + 3] = state.position, state.velocity
        s[K.S_A : K.S_A + 3], s[K.S_AD : K.S_AD + 3] = state.attitude, state.attitude_rate
        s[K.S_R : K.S_R + 9] = np.asarray(state.rotation).ravel()
        s[K.S_Q : K.S_Q + 4], s[K.S_W : K.S_W + 3] = state.quaternion, state.body_rate
        o = self._estimate(k, s, np.ascontiguousarray(f_B, float), self.cfg, self.wk)
        e = self.wk[o : o + K.STATE_SIZE]
        return QuadState.measured(
            e[0:3].copy(), e[3:6].copy(), e[6:9].copy(), e[9:12].copy(), quaternion=e[K.S_Q : K.S_Q + 4].copy()
        )

    def nominal(self) -> np.ndarray:
        """p, v, q, a_b, w_b (16,) of the filter."""
        return self.wk[self.K.EW_P : self.K.EW_BG + 3].copy()

    def error_state(self, state: QuadState) -> np.ndarray:
        K, w = self.K, self.wk
        q_hat = w[K.EW_Q : K.EW_Q + 4]
        conj = np.array([q_hat[0], -q_hat[1], -q_hat[2], -q_hat[3]])
        return np.concatenate(
            [
                np.asarray(state.position, float) - w[K.EW_P : K.EW_P + 3],
                np.asarray(state.velocity, float) - w[K.EW_V : K.EW_V + 3],
                _quat_log(_quat_mul(conj, np.asarray(state.quaternion, float))),
                w[K.EW_TBA : K.EW_TBA + 3] - w[K.EW_BA : K.EW_BA + 3],
                w[K.EW_TBG : K.EW_TBG + 3] - w[K.EW_BG : K.EW_BG + 3],
            ]
        )


@pytest.mark.parametrize("kind", ["ekf", "complementary"])
def test_the_compiled_estimator_equals_the_python_one_to_rounding(kind):
    # The kernels compute what StateEstimator computes with the same samples (the same streams), but
    # sum the covariance products in another order (F P F^T block by block, the Joseph form as
    # P - K (H P) and its transpose) and solve the 6 x 6 innovation by their own LU: each step's
    # results differ by a few ulp of the magnitudes summed, and the solve's by up to ~ n eps cond(S).
    # The filter is stable, so these differences stay at that level instead of growing with the run:
    # bound them by 100 eps cond(S) (measured over 3 s with cond(S) ~ 4: the EKF's covariance 90 eps of
    # max |P|, its state 14 eps, relative; the complementary filter's state 1.3 eps).
    # An off-by-one step, a sample from the wrong row or a wrong block of F is 1e-6 or more.
    dt, T = 0.001, 3.0
    imu = ImuSpec(rate=500.0, gyro_noise=0.002, gyro_bias_walk=1e-4, accel_noise=0.05, accel_bias_walk=1e-3,
                  gyro_bias_std=0.01, accel_bias_std=0.05)  # fmt: skip
    fix = FixSpec(rate=200.0, position_noise=0.02, attitude_noise=0.01)  # between IMU samples: pending fixes
    est = EstimatorSpec(kind=kind)
    py = StateEstimator(imu, fix, est, dt, 5, truth(0.0)[0])
    cc = CompiledEstimator(imu, fix, est, dt, 5, truth(0.0)[0])
    eps = np.finfo(float).eps
    worst_x = worst_p = worst_nominal = 0.0
    cond = 1.0
    for k in range(int(round(T / dt)) + 1):
        state, f_B = truth(k * dt)
        a, b = py.update(k, state, f_B), cc.update(k, state, f_B)
        worst_x = max(worst_x, float(np.max(np.abs(a.as_vector() - b.as_vector()) / (1.0 + np.abs(a.as_vector())))))
        f = py.filter
        nominal = np.concatenate([f.p_W, f.v_W, f.q_WB, f.accel_bias, f.gyro_bias])
        worst_nominal = max(worst_nominal, float(np.max(np.abs(nominal - cc.nominal()) / (1.0 + np.abs(nominal)))))
        if kind == "ekf":
            P = f.P
            worst_p = max(worst_p, float(np.max(np.abs(P - cc.P)) / np.max(np.abs(P))))
            idx = np.r_[0:3, 6:9]
            cond = max(cond, float(np.linalg.cond(P[np.ix_(idx, idx)] + f._R)))
    bound = 100 * eps * cond
    assert worst_x < bound and worst_nominal < bound and worst_p < bound, (worst_x, worst_nominal, worst_p, cond)
    # the two filters read the same samples: the fixes and the IMU's true biases agree exactly
    assert np.array_equal(py.sensor.gyro_bias, cc.wk[cc.K.EW_TBG : cc.K.EW_TBG + 3])
    assert np.array_equal(py.last_fix[0], cc.wk[cc.K.EW_LFIX : cc.K.EW_LFIX + 3])


@pytest.mark.parametrize("which", ["python", "compiled"])
def test_ekf_nees_is_within_the_chi_square_bounds(which):
    # NEES_k = dx^T P^-1 dx of the 15-dim error (true biases included) is chi^2(15) for a consistent
    # filter; its mean over M independent runs is chi^2(15 M) / M. Averaging over time as well only
    # narrows it, so the two-sided 99 % interval of chi^2(15 M) / M is a conservative bound. A process
    # noise with the wrong power of h (sigma^2 h instead of sigma^2 h^2), a missing coupling block in F
    # or a reset with the wrong sign puts the mean far outside it. The compiled filter (the engine's
    # kernels) passes the same test.
    dt, T, M = 0.002, 2.0, 8
    means = []
    make = StateEstimator if which == "python" else CompiledEstimator
    for seed in range(M):
        estimator = make(NOISY_IMU, NOISY_FIX, EstimatorSpec(), dt, seed, truth(0.0)[0])
        nees = []
        for k in range(int(round(T / dt)) + 1):
            state, f_B = truth(k * dt)
            estimator.update(k, state, f_B)
            dx = estimator.error_state(state)
            nees.append(dx @ np.linalg.solve(estimator.filter.P, dx))
        means.append(np.mean(nees))
    lo, hi = stats.chi2.ppf([0.005, 0.995], 15 * M) / M
    assert lo < np.mean(means) < hi, (np.mean(means), lo, hi, means)


def test_ekf_estimates_a_constant_gyro_bias():
    # A turn-on gyro bias of ~0.02 rad/s per axis, no walk: within 4 s the estimate is within 3 sigma of
    # its own covariance and within 10 % of |b_g| (its initial error is 100 %).
    imu = ImuSpec(rate=500.0, gyro_noise=0.003, accel_noise=0.05, gyro_bias_std=0.02)
    fix = FixSpec(rate=50.0, position_noise=0.02, attitude_noise=0.01)
    dt = 0.002
    estimator = StateEstimator(imu, fix, EstimatorSpec(), dt, 7, truth(0.0)[0])
    for k in range(int(round(4.0 / dt)) + 1):
        estimator.update(k, *truth(k * dt))
    b_true = estimator.sensor.gyro_bias
    b_est = estimator.filter.gyro_bias
    sigma = np.sqrt(np.diag(estimator.filter.P)[12:15])
    assert np.linalg.norm(b_true) > 0.02
    assert np.all(np.abs(b_est - b_true) < 3 * sigma), (b_est, b_true, sigma)
    assert np.linalg.norm(b_est - b_true) < 0.1 * np.linalg.norm(b_true), (b_est, b_true)


# ---- 3. the EKF beats the complementary filter and the raw fix ----------------------------------------


def test_ekf_beats_complementary_filter_and_raw_fix_in_position_rms():
    # Same sensors, same seeds (identical samples: the streams do not depend on the filter). RMS of the
    # 3-d position error after a 0.5 s transient; "fix only" is the latest fix held, and also compared at
    # the fix instants alone, where the raw fix is at its best (its noise, 0.02 sqrt(3) m, no lag).
    dt, T = 0.002, 3.0
    skip = int(0.5 / dt)
    every = int(round(1.0 / (NOISY_FIX.rate * dt)))
    rms = {}
    for kind in ("ekf", "complementary"):
        err, fix_err = [], []
        for seed in (0, 1):
            run = fly(NOISY_IMU, NOISY_FIX, EstimatorSpec(kind=kind), dt, T, seed)
            err.append(run["p_err"][skip:])
            fix_err.append(run["fix_err"][skip:])
        rms[kind] = float(np.sqrt(np.mean(np.sum(np.concatenate(err) ** 2, axis=1))))
        rms["fix held"] = float(np.sqrt(np.mean(np.sum(np.concatenate(fix_err) ** 2, axis=1))))
        at_fix = np.concatenate([f[(-skip) % every :: every] for f in fix_err])
        rms["fix at fixes"] = float(np.sqrt(np.mean(np.sum(at_fix**2, axis=1))))
    # Measured (seeds 0, 1): ekf 0.011 m, complementary 0.069 m (no bias estimate: the gyro bias tilts
    # its attitude, the accelerometer bias offsets its position), fix held 0.048 m, at fixes 0.036 m.
    # (With noise but no biases the complementary filter, whose gains are the steady-state Kalman
    # filter's, is as good: 0.005 m against the EKF's 0.008 m over 3 s, 0.008 against 0.007 over 12 s.)
    assert rms["ekf"] < 0.5 * rms["complementary"], rms
    assert rms["ekf"] < 0.5 * rms["fix at fixes"], rms
    assert rms["fix at fixes"] < rms["fix held"], rms


# ---- 4. determinism and the scenario keys -------------------------------------------------------------


def test_estimate_is_deterministic_for_a_seed():
    dt, T = 0.001, 0.3
    for kind in ("ekf", "complementary"):
        a = fly(NOISY_IMU, NOISY_FIX, EstimatorSpec(kind=kind), dt, T, seed=3)["x"]
        b = fly(NOISY_IMU, NOISY_FIX, EstimatorSpec(kind=kind), dt, T, seed=3)["x"]
        c = fly(NOISY_IMU, NOISY_FIX, EstimatorSpec(kind=kind), dt, T, seed=4)["x"]
        np.testing.assert_array_equal(a, b)
        assert np.abs(a - c).max() > 1e-4


def test_parse_sensors_defaults_and_values():
    assert parse_sensors({"seed": 1, "noise": {}}, 0.001) == (None, None, None)
    imu, fix, est = parse_sensors({"imu": {}, "fix": {}, "estimator": {}}, 0.001)
    assert (imu, fix, est) == (ImuSpec(), FixSpec(), EstimatorSpec())
    imu, fix, est = parse_sensors(
        {
            "imu": {"rate": 200, "gyro_noise": 0.01, "accel_bias_walk": 1e-3},
            "fix": {"rate": 50.0, "position_noise": 0.1},
            "estimator": {"kind": "complementary", "position_time": 0.5},
            "rotor_lag": 0.01,
        },
        0.001,
    )
    assert imu == ImuSpec(rate=200.0, gyro_noise=0.01, accel_bias_walk=1e-3)
    assert fix == FixSpec(rate=50.0, position_noise=0.1)
    assert est == EstimatorSpec(kind="complementary", position_time=0.5)
    # The complementary filter's default times are the steady-state Kalman gains: tau_p = (r / q)^(1/4).
    tau_a, tau_p = complementary_times(ImuSpec(rate=500, accel_noise=0.05, gyro_noise=0.003), NOISY_FIX, 0.002)
    assert tau_p == pytest.approx((0.02**2 * 0.02 / (0.05**2 * 0.002)) ** 0.25)
    assert tau_a == 10.0  # sqrt(r_a / q_g) = 10.5 s, clipped to 10 s


@pytest.mark.parametrize(
    ("table", "message"),
    [
        (
            {"imu": {"gyro_nosie": 0.1}, "fix": {}, "estimator": {}},
            r"^realism\.imu\.gyro_nosie: unknown key; did you mean 'gyro_noise'\?",
        ),
        (
            {"imu": {"rate": 5000}, "fix": {}, "estimator": {}},
            r"^realism\.imu\.rate: 5000 Hz is faster than the physics step",
        ),
        ({"imu": {"rate": 0}, "fix": {}, "estimator": {}}, r"^realism\.imu\.rate: must be positive"),
        ({"imu": {}, "fix": {"position_noise": -1}, "estimator": {}}, r"^realism\.fix\.position_noise: must be >= 0"),
        ({"imu": {}, "fix": {"rate": "fast"}, "estimator": {}}, r"^realism\.fix\.rate: expected a number"),
        (
            {"imu": {}, "fix": {}},
            r"^realism\.estimator: .*the controller reads an estimate: add \[realism\.estimator\]",
        ),
        ({"fix": {}, "estimator": {}}, r"^realism\.imu: the estimator needs an IMU and a fix"),
        ({"imu": {}, "estimator": {}}, r"^realism\.fix: the estimator needs"),
        (
            {"imu": {}, "fix": {}, "estimator": {"kind": "ekff"}},
            r"^realism\.estimator\.kind: unknown estimator 'ekff'; did you mean 'ekf'\?",
        ),
        (
            {"imu": {}, "fix": {}, "estimator": {"position_time": 1.0}},
            r"^realism\.estimator\.position_time: a key of the complementary filter",
        ),
        (
            {"imu": {}, "fix": {}, "estimator": {"kind": "complementary", "gyro_noise": 0.1}},
            r"^realism\.estimator\.gyro_noise: a key of the ekf filter",
        ),
        (
            {"imu": {}, "fix": {}, "estimator": {"kind": "complementary", "position_time": 0.005}},
            r"^realism\.estimator\.position_time: .* is unstable",
        ),
        ({"imu": [], "fix": {}, "estimator": {}}, r"^realism\.imu: expected a table"),
    ],
)
def test_parse_sensors_errors_name_the_key(table, message):
    with pytest.raises(ScenarioError, match=message) as info:
        parse_sensors(table, 0.001)
    assert "\n" not in str(info.value)
