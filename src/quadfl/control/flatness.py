"""Differential flatness of the paper's model, and the feasibility verdict of ``quadfl check``.

The flat outputs are (p, psi). Given p and its derivatives up to the 4th, and psi up to the 2nd, the
model of eqs. (3)-(4) (z up, m p'' = -m g k + R k u) fixes everything else, in closed form:

* thrust and tilt, eq. (4): m (p'' + g k) = R k u, so u = m |p'' + g k| and R k = (p'' + g k) / |.|.
  In the XYZ convention R k = (sin theta, -cos theta sin phi, cos theta cos phi) does not involve psi,
  so theta = asin(R k_x) (cos theta > 0) and phi = atan2(-R k_y, R k_z); psi = psi_r;
* rates, from m p''' = H alpha' u + R k u': the columns u H_1, u H_2, R k of N are orthogonal with
  norms |u cos theta|, |u| and 1, so phi' = H_1 . m p''' / (u cos^2 theta), theta' = H_2 . m p''' / u,
  u' = R k . m p'''; psi' = psi_r';
* accelerations, eq. (12) with V = p'''': gamma = (phi'', theta'', u'') = N^-1 (m p'''' - H' alpha' u
  - 2 H alpha' u'); psi'' = psi_r'';
* torque, eq. (7) with the full inertia tensor: tau = I (J alpha'' + J' alpha') + omega x (I omega),
  omega = J alpha' (the body angular velocity, eq. 2); rotor forces f = B^-1 (u, tau) (eq. 1).

This is the law of :func:`~quadfl.control.paper.feedback_linearization_law` evaluated with zero tracking
error (``tests/test_flatness.py`` checks the forces agree to ~1e-12).

Two uses:

* along the reference: what the rotors must give to fly p_r, psi_r exactly (:func:`flat_inputs`);
* from the initial error: in continuous time the paper's closed loop obeys eq. (15) exactly, so
  p(t) = p_r(t) + e_p(t) with e(t) = expm((A - B K) t) e(0) (eq. 16) and psi = psi_r + e_psi (eq. 9).
  Inverting that predicted (p, psi) gives the commands over the transient
  (:func:`predicted_closed_loop`); at t = 0 they equal what the law asks from the scenario's initial
  state with the dynamic extension at hover (u = m g, u' = 0). The prediction is the unsaturated law
  on the paper's model: realism toggles (lag, noise, wind, clipping) are not in it, and a sampled
  (held) loop departs from it by O(dt).

:func:`check_feasibility` compares both with the vehicle's rotor limits (the scenario's
``realism.rotor_limits``: its ``[realism]`` table, else the simulated vehicle's actuator limits), and
names a vehicle whose rotors cannot hold its weight (:func:`hover_shortfall`: "cannot hover: 4 x f_max
= 1.2 N < m g = 11.8 N"). A vehicle or reference whose numbers give a non-finite weight or prediction
gets no verdict: :class:`~quadfl.errors.ScenarioError` naming the quantity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from quadfl.control.gains import Gains, error_system
from quadfl.control.paper import SINGULAR_TOLERANCE, FeedbackLinearizationController, feedback_linearization_law
from quadfl.errors import ScenarioError
from quadfl.model.kinematics import (
    Trig,
    euler_jacobian_dot_rows,
    euler_jacobian_rows,
    thrust_jacobian_columns,
    thrust_jacobian_dot_columns,
)
from quadfl.model.params import PAPER_PARAMS, QuadParams
from quadfl.model.state import QuadState
from quadfl.trajectory.reference import ReferenceSample

__all__ = [
    "FlatTrajectory",
    "Extremes",
    "Feasibility",
    "flat_inputs",
    "reference_inputs",
    "initial_error",
    "predicted_error",
    "predicted_closed_loop",
    "flat_start",
    "FlatStartController",
    "rotor_limits",
    "scenario_params",
    "Violation",
    "check_feasibility",
    "hover_shortfall",
    "MAX_SAMPLES",
]

MAX_SAMPLES = 40_001
"""The verdict samples the scenario's own step grid, thinned to at most this many samples."""

MIN_WEIGHT = 1e-100
"""[N] A weight m g below this (an underflow: no vehicle weighs 1e-100 N) gets no verdict; the law
divides by u = m g."""

FORCE_TOLERANCE = 1e-9
"""[N] Forces within this of a limit count as within it (rounding of the exact inversion)."""


@dataclass(frozen=True)
class FlatTrajectory:
    """Inputs and state that fly a given (p, psi) exactly on the paper's model; arrays over time.

    Attributes (leading axis n: one row per time in ``t``)
    ----------
    t : (n,) [s].
    position : (n, 5, 3) p, p', p'', p''', p'''' [m, m/s, ...], world frame (what was inverted).
    yaw : (n, 3) psi, psi', psi'' [rad, rad/s, rad/s^2].
    thrust, thrust_rate, thrust_accel : (n,) u [N], u' [N/s], u'' [N/s^2] (the dynamic extension).
    attitude, attitude_rate, attitude_accel : (n, 3) alpha [rad], alpha' [rad/s], alpha'' [rad/s^2].
    body_rate : (n, 3) omega_B = J alpha' [rad/s], body frame.
    torque : (n, 3) tau_B [N m], body frame, about the COM.
    rotor_forces : (n, 4) f_1..f_4 [N] = B^-1 (u, tau).
    tilt : (n,) angle between body z and world z [rad].
    singular : (n,) bool: u ~ 0 or cos(theta) ~ 0 (as the law's test); the other outputs there are
        finite but meaningless.
    """

    t: np.ndarray
    position: np.ndarray
    yaw: np.ndarray
    thrust: np.ndarray
    thrust_rate: np.ndarray
    thrust_accel: np.ndarray
    attitude: np.ndarray
    attitude_rate: np.ndarray
    attitude_accel: np.ndarray
    body_rate: np.ndarray
    torque: np.ndarray
    rotor_forces: np.ndarray
    tilt: np.ndarray
    singular: np.ndarray

    UNITS = {
        "t": "s",
        "position": "m, m/s, m/s^2, m/s^3, m/s^4",
        "yaw": "rad, rad/s, rad/s^2",
        "thrust": "N",
        "thrust_rate": "N/s",
        "thrust_accel": "N/s^2",
        "attitude": "rad",
        "attitude_rate": "rad/s",
        "attitude_accel": "rad/s^2",
        "body_rate": "rad/s",
        "torque": "N m",
        "rotor_forces": "N",
        "tilt": "rad",
        "singular": "bool",
    }

    def state(self, k: int = 0) -> QuadState:
        """The rigid-body state at row k (alpha' in Euler rates)."""
        return QuadState(
            self.position[k, 0].copy(),
            self.position[k, 1].copy(),
            self.attitude[k].copy(),
            self.attitude_rate[k].copy(),
        )


def _safe(x: float | np.ndarray, bad: np.ndarray) -> np.ndarray:
    return np.where(bad, 1.0, x)


def flat_inputs(
    ref: ReferenceSample, params: QuadParams = PAPER_PARAMS, t: np.ndarray | None = None, *, cos_sign: float = 1.0
) -> FlatTrajectory:
    """Invert the model along (p, psi) = ``ref`` (position (n, 5, 3), yaw (n, 3)); vectorised over n.

    ``cos_sign`` picks the Euler branch: +1 (default) for cos(theta) > 0, -1 for the other branch
    (a vehicle started with |theta| > 90 deg stays on it until the law goes singular). u > 0 always:
    a law that starts with u = m g > 0 cannot change its sign without passing u = 0 (singular).
    """
    P = np.asarray(ref.position, dtype=float)
    Y = np.asarray(ref.yaw, dtype=float)
    if P.ndim == 2:
        P, Y = P[None], Y[None]
    n = P.shape[0]
    t = np.arange(n, dtype=float) if t is None else np.asarray(t, dtype=float)
    m, g = params.mass, params.g
    acc = P[:, 2].copy()
    acc[:, 2] += g
    norm = np.linalg.norm(acc, axis=1)
    u = m * norm
    zero_u = u < SINGULAR_TOLERANCE * params.hover_thrust
    zb = acc / _safe(norm, zero_u)[:, None]
    zb[zero_u] = (0.0, 0.0, 1.0)
    st = np.clip(zb[:, 0], -1.0, 1.0)
    ct = cos_sign * np.sqrt(np.maximum(0.0, 1.0 - st * st))
    theta = np.arctan2(st, ct)
    phi = np.arctan2(-zb[:, 1] * cos_sign, zb[:, 2] * cos_sign)
    psi = Y[:, 0]
    c = Trig(phi, theta, psi)
    Rk = (c.st, -c.ct * c.sf, c.ct * c.cf)
    singular = zero_u | (np.abs(c.ct) < SINGULAR_TOLERANCE)
    u_s = _safe(u, singular)
    cos2_s = _safe(c.ct * c.ct, singular)
    H1, H2 = thrust_jacobian_columns(c)

    def dot(a, b):
        return a[0] * b[..., 0] + a[1] * b[..., 1] + a[2] * b[..., 2]

    # m p''' = H alpha' u + R k u' (N's columns orthogonal).
    b3 = m * P[:, 3]
    dphi = dot(H1, b3) / (u_s * cos2_s)
    dtheta = dot(H2, b3) / u_s
    du = dot(Rk, b3)
    dpsi = Y[:, 1]
    # Eq. (12) with V = p'''': gamma = N^-1 (m p'''' - H' alpha' u - 2 H alpha' u').
    dH1, dH2 = thrust_jacobian_dot_columns(c, dphi, dtheta)
    Had = np.stack([H1[i] * dphi + H2[i] * dtheta for i in range(3)], axis=-1)
    dHad = np.stack([dH1[i] * dphi + dH2[i] * dtheta for i in range(3)], axis=-1)
    b4 = m * P[:, 4] - dHad * u[:, None] - 2.0 * Had * du[:, None]
    ddphi = dot(H1, b4) / (u_s * cos2_s)
    ddtheta = dot(H2, b4) / u_s
    ddu = dot(Rk, b4)
    ddpsi = Y[:, 2]
    # Eq. (7), full inertia: tau = I (J alpha'' + J' alpha') + omega x (I omega), omega = J alpha'.
    alpha = np.stack([phi, theta, psi], axis=-1)
    ad = np.stack([dphi, dtheta, dpsi], axis=-1)
    add = np.stack([ddphi, ddtheta, ddpsi], axis=-1)
    J = np.stack([np.stack(np.broadcast_arrays(*row), axis=-1) for row in euler_jacobian_rows(c)], axis=-2)
    Jd = np.stack(
        [np.stack(np.broadcast_arrays(*row), axis=-1) for row in euler_jacobian_dot_rows(c, dtheta, dpsi)], axis=-2
    )
    omega = np.einsum("nij,nj->ni", J, ad)
    omega_dot = np.einsum("nij,nj->ni", J, add) + np.einsum("nij,nj->ni", Jd, ad)
    inertia = np.asarray(params.inertia, dtype=float)
    tau = omega_dot @ inertia.T + np.cross(omega, omega @ inertia.T)
    forces = params.rotor_forces(u, tau)
    tilt = np.arccos(np.clip(zb[:, 2], -1.0, 1.0))
    return FlatTrajectory(
        t=t,
        position=P,
        yaw=Y,
        thrust=u,
        thrust_rate=du,
        thrust_accel=ddu,
        attitude=alpha,
        attitude_rate=ad,
        attitude_accel=add,
        body_rate=omega,
        torque=tau,
        rotor_forces=forces,
        tilt=tilt,
        singular=singular,
    )


def _grid(scenario, max_samples: int = MAX_SAMPLES) -> np.ndarray:
    """The scenario's step grid 0, dt, ..., duration, thinned to at most ``max_samples`` (keeps the end)."""
    n = scenario.n_steps
    stride = max(1, math.ceil(n / (max_samples - 1)))
    k = np.arange(0, n + 1, stride)
    if k[-1] != n:
        k = np.append(k, n)
    return k * scenario.dt


def reference_inputs(scenario, params: QuadParams | None = None, t: np.ndarray | None = None) -> FlatTrajectory:
    """:func:`flat_inputs` along the scenario's reference, on its step grid (or ``t``)."""
    params = scenario_params(scenario) if params is None else params
    t = _grid(scenario) if t is None else np.asarray(t, dtype=float)
    return flat_inputs(scenario.reference.sample(t), params, t)


def initial_error(scenario, params: QuadParams | None = None, gains: Gains | None = None):
    """(e (12,), e_psi (2,), law output at t = 0) from the scenario's initial state, u = m g, u' = 0.

    e = (e_p, e_p', e_p'', e_p''') of eq. (16) (e_p'' and e_p''' model-based, as the law has them).
    """
    gains = scenario.gains if gains is None else gains
    params = scenario_params(scenario) if params is None else params
    r0 = scenario.reference.sample(0.0)
    out = feedback_linearization_law(scenario.initial, params.hover_thrust, 0.0, r0, gains, params)
    e = np.asarray(out.position_error, dtype=float).reshape(12)
    a0, ad0 = np.asarray(scenario.initial.attitude, float), np.asarray(scenario.initial.attitude_rate, float)
    e_psi = np.array([a0[2] - r0.yaw[0], ad0[2] - r0.yaw[1]])
    return e, e_psi, out


def _propagate(M: np.ndarray, x0: np.ndarray, t: np.ndarray) -> np.ndarray:
    """x(t) = expm(M t) x0 at the times t (t[0] = 0), shape (n, len(x0)).

    On a uniform grid t_k = k h: x_k = Phi^k x0 with Phi = expm(M h), filled by doubling (x_{j+m} =
    Phi^m x_j with Phi^m squared up), log2(n) matrix products. Samples off the uniform grid (the end of
    a thinned grid) get expm(M t_k) x0 directly.
    """
    t = np.asarray(t, dtype=float)
    x0 = np.asarray(x0, dtype=float)
    n = len(t)
    out = np.empty((n, len(x0)))
    out[0] = x0
    if n == 1:
        return out
    import scipy.linalg  # here, not at import: only a transient prediction needs it (not every run)

    h = float(t[1] - t[0])
    P = scipy.linalg.expm(M * h)
    filled = 1
    while filled < n:
        m = min(filled, n - filled)
        out[filled : filled + m] = out[:m] @ P.T
        P = P @ P
        filled += m
    off = np.nonzero(np.abs(t - h * np.arange(n)) > 1e-9 * max(h, 1.0))[0]
    for k in off:
        out[k] = scipy.linalg.expm(M * t[k]) @ x0
    return out


def predicted_error(gains: Gains, e0: np.ndarray, e_psi0: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """e_p and its derivatives (n, 5, 3) by eq. (15)-(16), and e_psi (n, 3) by eq. (9), from t[0] = 0."""
    A, B = error_system()
    M = A - B @ gains.K_matrix
    e = _propagate(M, np.asarray(e0, float), t)  # (n, 12): e_p, e_p', e_p'', e_p'''
    e4 = e @ M.T  # (e_p', ..., e_p'''')
    pos = np.concatenate([e.reshape(-1, 4, 3), e4[:, 9:12].reshape(-1, 1, 3)], axis=1)
    k1, k2 = gains.k_psi
    My = np.array([[0.0, 1.0], [-k1, -k2]])
    ey = _propagate(My, np.asarray(e_psi0, float), t)
    yaw = np.column_stack([ey, ey @ My.T[:, 1]])
    return pos, yaw


def predicted_closed_loop(scenario, params: QuadParams | None = None, t: np.ndarray | None = None) -> FlatTrajectory:
    """The paper's continuous closed loop from the scenario's initial state, predicted without simulating.

    p = p_r + e_p and psi = psi_r + e_psi with the error of eqs. (15)/(9) from the law's initial error,
    inverted by :func:`flat_inputs`. Row 0 equals the law's commands at t = 0.
    """
    params = scenario_params(scenario) if params is None else params
    t = _grid(scenario) if t is None else np.asarray(t, dtype=float)
    if t[0] != 0.0:
        raise ValueError("the predicted closed loop starts at t = 0")
    e0, ey0, _ = initial_error(scenario, params)
    ref = scenario.reference.sample(t)
    e_pos, e_yaw = predicted_error(scenario.gains, e0, ey0, t)
    cos_sign = 1.0 if math.cos(float(scenario.initial.attitude[1])) >= 0 else -1.0
    return flat_inputs(
        ReferenceSample(position=ref.position + e_pos, yaw=ref.yaw + e_yaw), params, t, cos_sign=cos_sign
    )


def flat_start(reference, params: QuadParams = PAPER_PARAMS, t0: float = 0.0) -> tuple[QuadState, float, float]:
    """(state, u, u') that put a vehicle exactly on ``reference`` at t0, dynamic extension included."""
    f = flat_inputs(reference.sample(np.array([float(t0)])), params, np.array([float(t0)]))
    return f.state(0), float(f.thrust[0]), float(f.thrust_rate[0])


class FlatStartController(FeedbackLinearizationController):
    """The paper's controller whose dynamic extension starts at (u0, u0') instead of hover.

    :func:`~quadfl.sim.run.simulate.simulate` calls ``reset()`` before a run; here that restores (u0, u0').
    """

    def __init__(self, gains: Gains, params: QuadParams, thrust: float, thrust_rate: float):
        self._u0, self._du0 = float(thrust), float(thrust_rate)
        super().__init__(gains, params)

    def reset(self, thrust=None, thrust_rate=None) -> None:
        super().reset(self._u0 if thrust is None else thrust, self._du0 if thrust_rate is None else thrust_rate)


# ---- the verdict ------------------------------------------------------------------------------


def scenario_params(scenario) -> QuadParams:
    """The law's model of the vehicle: the scenario's ``[vehicle]`` (the paper's by default)."""
    vehicle = getattr(scenario, "vehicle", None)
    return getattr(vehicle, "params", None) or PAPER_PARAMS


def rotor_limits(scenario, params: QuadParams | None = None) -> tuple[np.ndarray | None, str]:
    """(limits (4, 2) [N] or None, where they come from).

    The scenario's ``realism.rotor_limits`` (its ``[realism]`` table, or the simulated vehicle's
    actuator limits, an MJCF's ctrlrange included, which the scenario parser puts there), else
    ``params.rotor_limits``.
    """
    lim = getattr(getattr(scenario, "realism", None), "rotor_limits", None)
    if lim is not None:
        source = (
            f"the {scenario.plant_vehicle.name} vehicle's own"
            if getattr(scenario, "vehicle_limits", False)
            else "realism.rotor_limits"
        )
        return np.broadcast_to(np.asarray(lim, float), (4, 2)).copy(), source
    lim = getattr(params if params is not None else scenario_params(scenario), "rotor_limits", None)
    if lim is not None:
        return np.broadcast_to(np.asarray(lim, float), (4, 2)).copy(), "vehicle rotor_limits"
    return None, "none"


def _two(a: float, b: float, digits: int = 3) -> tuple[str, str]:
    """``a`` and ``b`` with ``digits`` significant digits, more where that would print them equal."""
    for d in range(digits, 17):
        sa, sb = f"{a:.{d}g}", f"{b:.{d}g}"
        if sa != sb or a == b:
            return sa, sb
    return sa, sb


def hover_shortfall(params: QuadParams, limits: np.ndarray | None) -> str | None:
    """Why the rotors cannot hold the vehicle still, in words, or None when they can (or no limits).

    Hover needs the actuator commands f_h = B^-1 (m g, 0, 0, 0) (:attr:`QuadParams.hover_forces`;
    m g / 4 each on a symmetric frame). Where B's thrust row is all ones (u = f_1 + ... + f_4) the
    totals are compared first: "cannot hover: 4 x f_max = 1.2 N < m g = 2.9 N" (or the sum of the
    f_max, or the f_min sum above m g); otherwise (unequal arms, an MJCF's B) the rotor whose hover
    command is beyond its limit is named.
    """
    if limits is None:
        return None
    lim = np.broadcast_to(np.asarray(limits, float), (4, 2))
    mg = float(params.mass * params.g)
    f_h = np.asarray(params.hover_forces, float)
    if not (math.isfinite(mg) and np.all(np.isfinite(f_h))):
        return None  # check_feasibility refuses non-finite vehicles before this
    lo, hi = lim[:, 0], lim[:, 1]
    uniform = bool(np.all(lim == lim[0]))
    if np.allclose(params.mixer[0], 1.0, rtol=0.0, atol=1e-12):
        top, bottom = float(hi.sum()), float(lo.sum())
        if top < mg - FORCE_TOLERANCE:
            a, b = _two(top, mg)
            what = "4 x f_max" if uniform else "the rotors' f_max sum to"
            return f"cannot hover: {what}{' =' if uniform else ''} {a} N < m g = {b} N"
        if bottom > mg + FORCE_TOLERANCE:
            a, b = _two(bottom, mg)
            what = "4 x f_min" if uniform else "the rotors' f_min sum to"
            return (
                f"cannot hover: {what}{' =' if uniform else ''} {a} N > m g = {b} N "
                "(the rotors cannot push less than the weight)"
            )
    above = f_h - hi
    below = lo - f_h
    i = int(np.argmax(np.maximum(above, below)))
    if above[i] > FORCE_TOLERANCE:
        a, b = _two(float(f_h[i]), float(hi[i]))
        return f"cannot hover: hover needs {a} N on rotor {i + 1} > its f_max = {b} N (m g = {mg:.4g} N)"
    if below[i] > FORCE_TOLERANCE:
        a, b = _two(float(f_h[i]), float(lo[i]))
        return f"cannot hover: hover needs {a} N on rotor {i + 1} < its f_min = {b} N (m g = {mg:.4g} N)"
    return None


@dataclass(frozen=True)
class Extremes:
    """Peaks of a :class:`FlatTrajectory` over its valid samples: value, time [s], rotor (1-based)."""

    peak_force: float
    peak_force_time: float
    peak_force_rotor: int
    min_force: float
    min_force_time: float
    min_force_rotor: int
    max_tilt: float  # [rad]
    max_tilt_time: float
    max_body_rate: float  # |omega| [rad/s]
    max_body_rate_time: float
    singular_time: float | None  # first time the law is singular, else None

    @classmethod
    def of(cls, f: FlatTrajectory, valid: np.ndarray | None = None) -> Extremes:
        valid = ~f.singular if valid is None else valid
        first = float(f.t[int(np.argmax(f.singular))]) if f.singular.any() else None
        if not valid.any():
            nan = float("nan")
            return cls(nan, nan, 0, nan, nan, 0, nan, nan, nan, nan, first)
        idx = np.nonzero(valid)[0]
        F = f.rotor_forces[idx]
        i_hi = np.unravel_index(int(np.argmax(F)), F.shape)
        i_lo = np.unravel_index(int(np.argmin(F)), F.shape)
        rate = np.linalg.norm(f.body_rate[idx], axis=1)
        k_t = int(np.argmax(f.tilt[idx]))
        k_w = int(np.argmax(rate))
        return cls(
            float(F[i_hi]),
            float(f.t[idx[i_hi[0]]]),
            int(i_hi[1]) + 1,
            float(F[i_lo]),
            float(f.t[idx[i_lo[0]]]),
            int(i_lo[1]) + 1,
            float(f.tilt[idx[k_t]]),
            float(f.t[idx[k_t]]),
            float(rate[k_w]),
            float(f.t[idx[k_w]]),
            first,
        )


@dataclass(frozen=True)
class Violation:
    """One way a prediction leaves the rotor limits.

    kind : "max", "min" (a rotor force beyond a limit) or "singular" (u = 0 or cos(theta) = 0).
    rotor : 1-based rotor of the worst sample (0 for "singular"); value, limit [N]; time [s] of the
    worst sample; first, last : the first and last time [s] any rotor is beyond that limit.
    """

    kind: str
    rotor: int
    value: float
    limit: float
    time: float
    first: float
    last: float

    def text(self) -> str:
        if self.kind == "singular":
            why = "cos(theta) = 0, 90 deg pitch" if self.rotor == 0 else "u = 0, free fall"
            return f"the law is singular at t = {self.time:.3f} s ({why})"
        return f"{self.value:.4g} N on rotor {self.rotor} at t = {self.time:.3f} s ({self.kind} {self.limit:g} N)"


def _summary(violations: list[Violation]) -> str:
    """'the law commands X N on rotor i at t = T s (max L N) and ..., beyond the limits for t in [a, b] s'."""
    forces = [v for v in violations if v.kind != "singular"]
    parts = []
    if forces:
        a, b = min(v.first for v in forces), max(v.last for v in forces)
        parts.append(
            f"the law commands {' and '.join(v.text() for v in forces)}, beyond the limits for {_window(a, b)}"
        )
    parts += [v.text() for v in violations if v.kind == "singular"]
    return "; ".join(parts)


def _window(a: float, b: float) -> str:
    return f"t = {a:.3f} s" if a == b else f"t in [{a:.3f}, {b:.3f}] s"


def _violations(f: FlatTrajectory, valid: np.ndarray, limits: np.ndarray | None) -> tuple[list[Violation], np.ndarray]:
    """Violations of ``limits`` over the valid samples, and the per-sample mask of any violation."""
    out: list[Violation] = []
    bad_any = np.zeros(len(f.t), dtype=bool)
    if f.singular.any():
        k = int(np.argmax(f.singular))
        pitch = abs(math.cos(float(f.attitude[k, 1]))) < SINGULAR_TOLERANCE
        out.append(
            Violation(
                "singular", 0 if pitch else -1, float("nan"), float("nan"), float(f.t[k]), float(f.t[k]), float(f.t[k])
            )
        )
        bad_any |= f.singular
    if limits is None:
        return out, bad_any
    F = np.where(valid[:, None], f.rotor_forces, np.nan)
    with np.errstate(invalid="ignore"):
        for bound, sign, word in ((1, 1.0, "max"), (0, -1.0, "min")):
            excess = sign * (F - limits[:, bound])
            bad = excess > FORCE_TOLERANCE
            if bad.any():
                k, i = (int(v) for v in np.unravel_index(int(np.nanargmax(excess)), F.shape))
                rows = np.nonzero(bad.any(axis=1))[0]
                out.append(
                    Violation(
                        word,
                        int(i) + 1,
                        float(F[k, i]),
                        float(limits[i, bound]),
                        float(f.t[k]),
                        float(f.t[rows[0]]),
                        float(f.t[rows[-1]]),
                    )
                )
                bad_any |= bad.any(axis=1)
    return out, bad_any


TRANSIENT_SHARE = 0.05
"""A closed-loop violation at a time where the reference alone is within the limits is put down to
the initial transient only where the transient changes some rotor force by more than this share of
the limits' span (so a transient that has died out does not claim a limit crossing of the reference)."""


@dataclass(frozen=True)
class Feasibility:
    """The verdict of :func:`check_feasibility`.

    The scenario is feasible when what the law will command, the closed loop predicted from the
    scenario's initial state, stays within the rotor limits and is nowhere singular (for another
    controller than the paper's law only the reference is predicted, and decides).

    Attributes
    ----------
    scenario : scenario name.
    limits : (4, 2) rotor limits [N] or None; limits_source : where they come from.
    reference : the flatness-predicted series along the reference (a vehicle started on it).
    closed_loop : the predicted closed loop from the initial error (None: not predicted).
    reference_extremes, closed_loop_extremes : their peaks.
    initial_forces : (4,) what the law asks at t = 0 from the initial state (u = m g, u' = 0) [N].
    reference_violations, closed_loop_violations : how each leaves the limits.
    causes : ("reference", "initial transient") or a part of it: "reference" when the reference
        itself leaves the limits at a time the closed loop does; "initial transient" when the closed
        loop leaves them where the reference alone does not (see :data:`TRANSIENT_SHARE`).
    transient_times : (first, last) [s] of the closed-loop violations put down to the initial
        transient, or None.
    hover : why the rotors cannot hold the vehicle in hover (:func:`hover_shortfall`), or None.
    """

    scenario: str
    limits: np.ndarray | None
    limits_source: str
    reference: FlatTrajectory = field(repr=False)
    closed_loop: FlatTrajectory | None = field(repr=False)
    reference_extremes: Extremes
    closed_loop_extremes: Extremes | None
    initial_forces: np.ndarray | None
    reference_violations: list[Violation]
    closed_loop_violations: list[Violation]
    causes: tuple[str, ...]
    transient_times: tuple[float, float] | None
    hover: str | None = None

    @property
    def feasible(self) -> bool:
        if self.closed_loop is not None:
            return not self.closed_loop_violations
        return not self.reference_violations

    def verdict(self) -> str:
        """One line: what fails, when, and why (the reference itself, the initial transient, or both)."""
        lim = (
            "no rotor limits"
            if self.limits is None
            else f"rotor limits {_limits_text(self.limits)} ({self.limits_source})"
        )
        ref = _summary(self.reference_violations)
        if self.feasible:
            e = self.closed_loop_extremes or self.reference_extremes
            text = f"feasible with {lim}: rotor forces {e.min_force:.3g} .. {e.peak_force:.3g} N"
            if self.reference_violations:
                text += (
                    f"; started on the reference, {ref}; but from the initial state the vehicle is not on "
                    "the reference then"
                )
            if self.hover:
                text += f"; the vehicle {self.hover}, but this reference never asks it to"
            return text
        if self.closed_loop is None:
            hover = f"; cause: the vehicle {self.hover}" if self.hover else ""
            return f"infeasible with {lim}: along the reference itself, {ref}{hover}"
        parts = []
        if "initial transient" in self.causes:
            assert self.transient_times is not None  # set with this cause (_check)
            parts.append(
                f"the transient from the initial error (beyond the limits where the reference alone is "
                f"not, {_window(*self.transient_times)})"
            )
        cl = _summary(self.closed_loop_violations)
        if "reference" in self.causes:
            parts.append(
                "the reference itself"
                + (" (the rotors cannot fly it even started on it)" if ref == cl else f" (started on it, {ref})")
            )
        if self.hover:  # it explains the reference's part: no reference asks less than hover for long
            parts = [f"the vehicle {self.hover}"] + parts[: 1 if "initial transient" in self.causes else 0]
        return f"infeasible with {lim}: {cl}; cause: {' and '.join(parts)}"

    def table(self) -> str:
        """A short text table of both predictions, the law's first command and the verdict."""
        cols = [("reference (started on it)", self.reference_extremes)]
        if self.closed_loop_extremes is not None:
            cols.append(("closed loop from the initial state", self.closed_loop_extremes))
        w = 40

        def at(v, t, unit, rotor=None, scale=1.0, fmt="{:.4g}"):
            if not np.isfinite(v):
                return "-"
            who = f", rotor {rotor}" if rotor else ""
            return f"{fmt.format(v * scale)} {unit} (t = {t:.3f} s{who})"

        rows = [
            ("max rotor force", lambda e: at(e.peak_force, e.peak_force_time, "N", e.peak_force_rotor)),
            ("min rotor force", lambda e: at(e.min_force, e.min_force_time, "N", e.min_force_rotor)),
            ("max tilt", lambda e: at(e.max_tilt, e.max_tilt_time, "deg", scale=180 / math.pi, fmt="{:.1f}")),
            ("max body rate |omega|", lambda e: at(e.max_body_rate, e.max_body_rate_time, "rad/s", fmt="{:.3g}")),
            ("singular", lambda e: "no" if e.singular_time is None else f"at t = {e.singular_time:.3f} s"),
        ]
        lines = [f"{'':<23}" + "".join(f"{name:<{w}}" for name, _ in cols).rstrip()]
        for label, fn in rows:
            lines.append((f"{label:<23}" + "".join(f"{fn(e):<{w}}" for _, e in cols)).rstrip())
        lim = "none" if self.limits is None else f"{_limits_text(self.limits)} ({self.limits_source})"
        lines.append(f"{'rotor limits':<23}{lim}")
        if self.hover:
            lines.append(f"{'hover':<23}{self.hover}")
        if self.initial_forces is not None:
            lines.append(
                f"{'law at t = 0':<23}f = ["
                + ", ".join(f"{v:+.4g}" for v in self.initial_forces)
                + "] N (initial state, u = m g, u' = 0)"
            )
        lines.append(("FEASIBLE: " if self.feasible else "INFEASIBLE: ") + self.verdict())
        return "\n".join(lines)


def _limits_text(limits: np.ndarray) -> str:
    if np.all(limits == limits[0]):
        return f"[{limits[0, 0]:g}, {limits[0, 1]:g}] N"
    return "[" + ", ".join(f"[{lo:g}, {hi:g}]" for lo, hi in limits) + "] N"


def check_feasibility(
    scenario,
    params: QuadParams | None = None,
    *,
    transient: bool = True,
    t: np.ndarray | None = None,
    limits: np.ndarray | None = None,
    max_samples: int = MAX_SAMPLES,
) -> Feasibility:
    """Can the vehicle's rotors fly ``scenario``? Decided without simulating.

    Parameters
    ----------
    scenario : a :class:`~quadfl.scenario.format.Scenario`.
    params : the law's vehicle model (mass, g, inertia, B via ``rotor_forces``); default the scenario's
        ``[vehicle]``. A ``[plant]`` that differs from it is not modelled (its limits are used).
    transient : predict the paper's closed loop from the initial state (False for another controller:
        only the reference is controller-independent, and it decides).
    t : sample times [s] from 0 (default: the scenario's step grid, thinned to :data:`MAX_SAMPLES`).
    limits : (2,) or (4, 2) rotor limits [N] overriding :func:`rotor_limits`.
    max_samples : thin the default grid to at most this many samples (a quick check).
    """
    params = scenario_params(scenario) if params is None else params
    _require_finite_vehicle(scenario, params)
    with np.errstate(all="ignore"):
        result = _check(
            scenario,
            params,
            transient,
            _grid(scenario, max_samples) if t is None else np.asarray(t, dtype=float),
            limits,
        )
    _require_finite(result)
    return result


def _require_finite_vehicle(scenario, params: QuadParams) -> None:
    """Refuse (:class:`~quadfl.errors.ScenarioError`) a vehicle whose weight m g, hover commands or
    allocation are not finite doubles (mass 1.8e308 kg: m g overflows to inf), naming the quantity."""
    name = getattr(scenario, "name", "?")
    mg = params.mass * params.g
    if not math.isfinite(mg):
        raise ScenarioError(
            f"{name}: the vehicle's weight m g = {mg} N is not finite (mass {params.mass:.4g} kg, "
            f"g {params.g:.4g} m/s^2): no rotor force can be predicted"
        )
    if not mg >= MIN_WEIGHT:  # the law divides by u = m g: an underflowed weight is a division by 0
        raise ScenarioError(
            f"{name}: the vehicle's weight m g = {mg:.4g} N is below {MIN_WEIGHT:g} N (mass "
            f"{params.mass:.4g} kg, g {params.g:.4g} m/s^2): no rotor force can be predicted"
        )
    if not np.all(np.isfinite(params.hover_forces)):
        raise ScenarioError(
            f"{name}: the vehicle's hover commands B^-1 (m g, 0, 0, 0) = "
            f"{np.asarray(params.hover_forces).tolist()} N are not finite"
        )
    if not (np.all(np.isfinite(params.inertia)) and np.all(np.isfinite(params.mixer_inverse))):
        raise ScenarioError(f"{name}: the vehicle's inertia or allocation inverse B^-1 is not finite")


_FINITE_SERIES = (
    ("rotor_forces", "rotor forces", "N"),
    ("thrust", "thrust u", "N"),
    ("torque", "torque", "N m"),
    ("body_rate", "body rate", "rad/s"),
    ("tilt", "tilt", "rad"),
)


def _require_finite(result: Feasibility) -> None:
    """A prediction with a non-finite value where the law is not singular is no verdict: refuse it
    (:class:`~quadfl.errors.ScenarioError`) naming the quantity, the prediction and the first time."""
    for label, f in (("along the reference", result.reference), ("from the initial state", result.closed_loop)):
        if f is None:
            continue
        valid = ~f.singular
        if label.startswith("from") and f.singular.any():
            valid[int(np.argmax(f.singular)) :] = False
        for key, what, unit in _FINITE_SERIES:
            x = np.asarray(getattr(f, key), float)
            bad = ~np.isfinite(x.reshape(len(f.t), -1)).all(axis=1) & valid
            if bad.any():
                k = int(np.argmax(bad))
                row = x[k]
                value = row if np.ndim(row) == 0 else next(v for v in np.ravel(row) if not np.isfinite(v))
                raise ScenarioError(
                    f"{result.scenario}: non-finite predicted {what} {label}: {value} {unit} at "
                    f"t = {float(f.t[k]):.3f} s (the vehicle's or the reference's numbers overflow "
                    "double precision); no verdict"
                )


def _check(scenario, params: QuadParams, transient: bool, t: np.ndarray, limits) -> Feasibility:
    lim: np.ndarray | None
    if limits is not None:
        lim, source = np.broadcast_to(np.asarray(limits, float), (4, 2)).copy(), "given"
    else:
        lim, source = rotor_limits(scenario, params)
    ref = reference_inputs(scenario, params, t)
    ref_valid = ~ref.singular  # the reference goes on past an instant of 90 deg pitch
    ref_v, ref_bad = _violations(ref, ref_valid, lim)
    cl = cl_x = forces0 = None
    cl_v: list[Violation] = []
    causes: list[str] = []
    window = None
    if transient:
        cl = predicted_closed_loop(scenario, params, t)
        cl_valid = ~cl.singular
        if cl.singular.any():  # the closed loop stops at its first singular sample
            cl_valid[int(np.argmax(cl.singular)) :] = False
        cl_x = Extremes.of(cl, cl_valid)
        cl_v, cl_bad = _violations(cl, cl_valid, lim)
        _, _, out0 = initial_error(scenario, params)
        forces0 = np.asarray(out0.rotor_forces, float)
        if cl_v:
            span = 1.0 if lim is None else float(np.min(lim[:, 1] - lim[:, 0]))
            moved = np.max(np.abs(cl.rotor_forces - ref.rotor_forces), axis=1) > TRANSIENT_SHARE * span
            own = cl_bad & ~ref_bad & (moved | cl.singular)
            if own.any():
                causes.append("initial transient")
                rows = np.nonzero(own)[0]
                window = (float(t[rows[0]]), float(t[rows[-1]]))
            if (cl_bad & ref_bad).any():
                causes.append("reference")
            if not causes:  # the same samples, e.g. both singular at once
                causes.append("reference")
    elif ref_v:
        causes.append("reference")
    return Feasibility(
        scenario=scenario.name,
        limits=lim,
        limits_source=source,
        reference=ref,
        closed_loop=cl,
        reference_extremes=Extremes.of(ref, ref_valid),
        closed_loop_extremes=cl_x,
        initial_forces=forces0,
        reference_violations=ref_v,
        closed_loop_violations=cl_v,
        causes=tuple(causes),
        transient_times=window,
        hover=hover_shortfall(params, lim),
    )
