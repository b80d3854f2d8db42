"""The paper's feedback-linearization tracking controller: eqs. (7), (9), (12), (14).

The law is a pure function (:func:`feedback_linearization_law`) that takes one vehicle or a batch
(leading axis N); :class:`FeedbackLinearizationController` wraps it with the dynamic extension's
state (u, u'), integrated exactly over a step with u'' = v_u held.

Derivatives of p above the first are not measured: p'' and p''' come from the model, eq. (4) and
its derivative m p''' = H alpha' u + R k u', using the controller's own u and u'.

``thrust_model`` selects the law's model of the thrust direction: ``"exact"`` (the paper: R k and
H = d(R k)/d alpha in full) or ``"small-angle"`` (the approximation the paper says it avoids, as in
Lee et al. 2009: R k ~ (theta, -phi, 1) and H ~ H(0), so H' = 0). Everything else -- the dynamic
extension, eq. (7) with the exact J, eq. (14), the gains -- is shared.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from quadfl.control.gains import Gains
from quadfl.errors import SingularityError
from quadfl.model.kinematics import (
    Trig,
    dot,
    euler_jacobian_dot_rows,
    euler_jacobian_rows,
    matvec,
    thrust_direction_components,
    thrust_jacobian_columns,
    thrust_jacobian_dot_columns,
)
from quadfl.model.params import QuadParams
from quadfl.model.state import QuadState
from quadfl.trajectory.reference import ReferenceSample

__all__ = [
    "ControlOutput",
    "feedback_linearization_law",
    "FeedbackLinearizationController",
    "SINGULAR_TOLERANCE",
    "THRUST_MODELS",
    "describe_singularity",
]

THRUST_MODELS = ("exact", "small-angle")
"""Thrust-direction models of :func:`feedback_linearization_law` (see the module docstring)."""

SINGULAR_TOLERANCE = 1e-3
"""The law is declared singular where |cos(theta)| < tol or |u| < tol * m g. N = [u H1, u H2, R k]
has orthogonal columns of norms |u cos(theta)|, |u| and 1, so elsewhere its smallest singular value
is at least tol^2 m g (for m g >= 1 N)."""


@dataclass(frozen=True)
class ControlOutput:
    """One evaluation of the law; arrays carry the state's leading shape.

    Attributes
    ----------
    rotor_forces : (..., 4) commanded rotor forces f_1..f_4 [N] (inverse of eq. 1).
    thrust : (...) u [N], the dynamic extension's state.
    thrust_rate : (...) u' [N/s].
    thrust_accel : (...) v_u = u'' [N/s^2] from eq. (12).
    torque : (..., 3) tau_B of eq. (7) [N m], body frame.
    attitude_accel : (..., 3) v = (v_phi, v_theta, v_psi) [rad/s^2], the commanded alpha'' (eq. 8).
    snap_command : (..., 3) V of eq. (14) [m/s^4].
    position_error : (..., 4, 3) e_p, e_p', e_p'', e_p''' (model-based higher derivatives).
    singular : (...) bool, where N or J is (near) singular; outputs there are finite but meaningless.
    """

    rotor_forces: np.ndarray
    thrust: np.ndarray
    thrust_rate: np.ndarray
    thrust_accel: np.ndarray
    torque: np.ndarray
    attitude_accel: np.ndarray
    snap_command: np.ndarray
    position_error: np.ndarray
    singular: np.ndarray


def feedback_linearization_law(
    state: QuadState,
    thrust: np.ndarray | float,
    thrust_rate: np.ndarray | float,
    ref: ReferenceSample,
    gains: Gains,
    params: QuadParams,
    thrust_model: str = "exact",
) -> ControlOutput:
    """Evaluate the paper's control law (pure).

    Parameters
    ----------
    state : measured state, fields (3,) for one vehicle or (N, 3) for a batch.
    thrust, thrust_rate : u [N] and u' [N/s] of the dynamic extension, shape () or (N,).
    ref : reference sample, position (5, 3) or (N, 5, 3), yaw (3,) or (N, 3).
    gains, params : controller gains and the controller's (nominal) model parameters.
    thrust_model : "exact" (the paper, default) or "small-angle" (R k ~ (theta, -phi, 1), H ~ H(0)).
        With the small-angle model N = [u H1(0), u H2(0), R k] is no longer orthogonal; it is
        solved in closed form (det N = u^2).

    The algebra runs on components: Python floats for one vehicle (no small-array overhead),
    arrays of shape (N,) for a batch. It is the same code either way.
    """
    if thrust_model not in THRUST_MODELS:
        raise ValueError(f"unknown thrust_model {thrust_model!r}; choose one of {', '.join(THRUST_MODELS)}")
    small_angle = thrust_model == "small-angle"
    batch = np.ndim(state.position) > 1
    u: float | np.ndarray  # (N,) for a batch, else a float; so is every component below
    u_dot: float | np.ndarray
    if batch:

        def comp(a):
            return tuple(np.moveaxis(np.asarray(a, dtype=float), -1, 0))

        u = np.asarray(thrust, dtype=float)
        u_dot = np.asarray(thrust_rate, dtype=float)
        pr = [comp(np.asarray(ref.position)[..., k, :]) for k in range(5)]
    else:

        def comp(a):
            return tuple(np.asarray(a, dtype=float).tolist())

        u = float(thrust)
        u_dot = float(thrust_rate)
        pr = np.asarray(ref.position, dtype=float).tolist()
    p, p_dot = comp(state.position), comp(state.velocity)
    phi, theta, psi = comp(state.attitude)
    dphi, dtheta, dpsi = comp(state.attitude_rate)
    psi_r, dpsi_r, ddpsi_r = comp(ref.yaw)
    m, g = params.mass, params.g
    Ixx, Iyy, Izz = params.Ixx, params.Iyy, params.Izz

    c = Trig(phi, theta, psi)
    tol_u = SINGULAR_TOLERANCE * params.hover_thrust
    u_safe: float | np.ndarray
    cos2_safe: float | np.ndarray
    if batch:
        singular = (np.abs(c.ct) < SINGULAR_TOLERANCE) | (np.abs(u) < tol_u)
        # Safe denominators keep every output finite where the law is singular (flagged above).
        u_safe = np.where(singular, 1.0, u)
        cos2_safe = np.where(singular, 1.0, c.ct * c.ct)
    else:
        singular = abs(c.ct) < SINGULAR_TOLERANCE or abs(float(u)) < tol_u  # u is a float here
        u_safe = 1.0 if singular else u
        cos2_safe = 1.0 if singular else c.ct * c.ct

    if small_angle:
        # First-order model around hover: R k ~ (theta, -phi, 1), H ~ H(0) (constant, so H' = 0).
        Rk = (theta, -phi, 1.0 + 0.0 * theta)
        H1, H2 = (0.0, -1.0, 0.0), (1.0, 0.0, 0.0)
        dH1 = dH2 = (0.0, 0.0, 0.0)
    else:
        Rk = thrust_direction_components(c)
        H1, H2 = thrust_jacobian_columns(c)
        dH1, dH2 = thrust_jacobian_dot_columns(c, dphi, dtheta)
    H_ad = tuple(H1[i] * dphi + H2[i] * dtheta for i in range(3))  # H alpha' (3rd column of H is 0)
    dH_ad = tuple(dH1[i] * dphi + dH2[i] * dtheta for i in range(3))  # H' alpha'

    # Model-based derivatives of p: eq. (4) (z up) and m p''' = H alpha' u + R k u'.
    p_ddot = (Rk[0] * u / m, Rk[1] * u / m, Rk[2] * u / m - g)
    p_dddot = tuple((H_ad[i] * u + Rk[i] * u_dot) / m for i in range(3))
    e = (
        tuple(p[i] - pr[0][i] for i in range(3)),
        tuple(p_dot[i] - pr[1][i] for i in range(3)),
        tuple(p_ddot[i] - pr[2][i] for i in range(3)),
        tuple(p_dddot[i] - pr[3][i] for i in range(3)),
    )
    K = gains.K.tolist()  # K[k][i]: diagonal entry i (axis x, y, z) of K_(k+1)
    # Eq. (14): V = p_r'''' - K4 e''' - K3 e'' - K2 e' - K1 e.
    V = tuple(
        pr[4][i] - K[3][i] * e[3][i] - K[2][i] * e[2][i] - K[1][i] * e[1][i] - K[0][i] * e[0][i] for i in range(3)
    )

    # Eq. (12): gamma = N^-1 (m V - H' alpha' u - 2 H alpha' u'), N = [u H1, u H2, R k].
    # N's columns are orthogonal with norms |u cos(theta)|, |u|, 1, so N^-1 b = (H1.b / (u cos^2),
    # H2.b / u, Rk.b): exact, and cheaper and better conditioned than a general solve.
    b = tuple(m * V[i] - dH_ad[i] * u - 2.0 * H_ad[i] * u_dot for i in range(3))
    if small_angle:
        # N = [[0, u, theta], [-u, 0, -phi], [0, 0, 1]]: back-substitution from the last row.
        v_u = b[2]
        v_phi = -(b[1] + phi * v_u) / u_safe
        v_theta = (b[0] - theta * v_u) / u_safe
    else:
        v_phi = dot(H1, b) / (u_safe * cos2_safe)
        v_theta = dot(H2, b) / u_safe
        v_u = dot(Rk, b)

    # Yaw law before eq. (9).
    k1, k2 = gains.k_psi
    v_psi = ddpsi_r - k2 * (dpsi - dpsi_r) - k1 * (psi - psi_r)
    v = (v_phi, v_theta, v_psi)

    # Eq. (7): tau = I J v - (I J alpha') x (J alpha') + I J' alpha' (I the full tensor about the COM).
    alpha_dot = (dphi, dtheta, dpsi)
    J = euler_jacobian_rows(c)
    wx, wy, wz = matvec(J, alpha_dot)  # body angular velocity [rad/s]
    Jv = matvec(J, v)
    dJ_ad = matvec(euler_jacobian_dot_rows(c, dtheta, dpsi), alpha_dot)
    if params.inertia_is_diagonal:
        # (I w) x w = ((Iyy - Izz) wy wz, (Izz - Ixx) wz wx, (Ixx - Iyy) wx wy)
        tau = (
            Ixx * (Jv[0] + dJ_ad[0]) - (Iyy - Izz) * wy * wz,
            Iyy * (Jv[1] + dJ_ad[1]) - (Izz - Ixx) * wz * wx,
            Izz * (Jv[2] + dJ_ad[2]) - (Ixx - Iyy) * wx * wy,
        )
    else:
        # Full tensor: tau = I (J v + J' alpha') + w x (I w).
        Imat = params.inertia.tolist()
        Ia = matvec(Imat, tuple(Jv[i] + dJ_ad[i] for i in range(3)))
        Iw = matvec(Imat, (wx, wy, wz))
        tau = (
            Ia[0] + (wy * Iw[2] - wz * Iw[1]),
            Ia[1] + (wz * Iw[0] - wx * Iw[2]),
            Ia[2] + (wx * Iw[1] - wy * Iw[0]),
        )
    # Inverse of eq. (1), generalised: f = B^-1 (u, tau).
    wrench = (u, *tau)
    Minv = params.mixer_inverse.tolist()
    forces = [
        Minv[i][0] * wrench[0] + Minv[i][1] * wrench[1] + Minv[i][2] * wrench[2] + Minv[i][3] * wrench[3]
        for i in range(4)
    ]

    if batch:

        def stack(xs):
            return np.stack(np.broadcast_arrays(*xs), axis=-1)
    else:
        stack = np.array
    return ControlOutput(
        rotor_forces=stack(forces),
        thrust=np.asarray(u),
        thrust_rate=np.asarray(u_dot),
        thrust_accel=np.asarray(v_u),
        torque=stack(tau),
        attitude_accel=stack(v),
        snap_command=stack(V),
        position_error=np.stack([stack(ek) for ek in e], axis=-2) if batch else np.array(e),
        singular=np.asarray(singular),
    )


def describe_singularity(t: float, state: QuadState, thrust, index: tuple = ()) -> str:
    """One-line message with the word "singular", the time and the state."""
    a = np.asarray(state.attitude)[index]
    where = f" (simulation {index[0]})" if index else ""

    def r(x):
        return np.round(np.asarray(x)[index], 4).tolist()

    return (
        f"singular control law at t = {t:.4f} s{where}: u = {float(np.asarray(thrust)[index]):.4g} N, "
        f"cos(theta) = {np.cos(a[1]):.3g}; state p = {r(state.position)} m, p' = {r(state.velocity)} m/s, "
        f"alpha = {r(state.attitude)} rad, alpha' = {r(state.attitude_rate)} rad/s"
    )


class FeedbackLinearizationController:
    """The paper's dynamic controller: state (u, u'), starting at hover u = m g, u' = 0.

    Usage per control step of length dt::

        out = ctrl.compute(t, state, ref)   # rotor forces to apply over [t, t + dt)
        ctrl.advance(dt)                    # integrates u'' = v_u (held) exactly over the step
    """

    name = "feedback-linearization"

    def __init__(
        self, gains: Gains, params: QuadParams, batch_shape: tuple[int, ...] = (), thrust_model: str = "exact"
    ):
        if thrust_model not in THRUST_MODELS:
            raise ValueError(f"unknown thrust_model {thrust_model!r}; choose one of {', '.join(THRUST_MODELS)}")
        self.gains = gains
        self.params = params
        self.batch_shape = batch_shape
        self.thrust_model = thrust_model
        if thrust_model != "exact":
            self.name = f"feedback-linearization-{thrust_model}"
        self.reset()

    def reset(self, thrust: np.ndarray | float | None = None, thrust_rate: np.ndarray | float = 0.0) -> None:
        """Back to the initial extension state (default hover: u = m g, u' = 0)."""
        u0 = self.params.hover_thrust if thrust is None else thrust
        self.thrust = np.broadcast_to(np.asarray(u0, float), self.batch_shape).copy()
        self.thrust_rate = np.broadcast_to(np.asarray(thrust_rate, float), self.batch_shape).copy()
        self._last: ControlOutput | None = None

    def compute(self, t: float, state: QuadState, ref: ReferenceSample, *, check: bool = True) -> ControlOutput:
        """Evaluate the law at time t [s]. Raises :class:`SingularityError` when ``check`` and singular."""
        out = feedback_linearization_law(
            state, self.thrust, self.thrust_rate, ref, self.gains, self.params, self.thrust_model
        )
        if check and np.any(out.singular):
            index = tuple(np.argwhere(out.singular)[0]) if out.singular.ndim else ()
            raise SingularityError(describe_singularity(t, state, self.thrust, index), t=t)
        self._last = out
        return out

    def step(self, t: float, state: QuadState, ref: ReferenceSample, dt: float) -> ControlOutput:
        """The :class:`~quadfl.control.api.Controller` interface: compute at t, then advance by dt."""
        out = self.compute(t, state, ref)
        self.advance(dt, out.thrust_accel)
        return out

    def advance(self, dt: float, thrust_accel: np.ndarray | None = None) -> None:
        """Integrate u'' = v_u over dt with v_u held (exact for the held input)."""
        if thrust_accel is None:
            if self._last is None:
                raise RuntimeError("advance() before compute()")
            thrust_accel = self._last.thrust_accel
        self.thrust = self.thrust + dt * self.thrust_rate + 0.5 * dt * dt * thrust_accel
        self.thrust_rate = self.thrust_rate + dt * thrust_accel
