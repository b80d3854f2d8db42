"""The paper's equations of motion, eqs. (3) and (4) with z up, as pure functions.

State vector x (..., 12) = (p_W [m], p_W' [m/s], alpha [rad], alpha' [rad/s]); p is the centre of
mass in the world frame. Inputs are the total thrust u [N] along body z and the body torque
tau_B [N m] of eq. (1).
"""

from __future__ import annotations

import numpy as np

from quadfl.model.kinematics import (
    Trig,
    euler_jacobian_dot_rows,
    euler_jacobian_rows,
    euler_rates_components,
    matvec,
    thrust_direction_components,
)
from quadfl.model.kinematics import rotation_rows as rotation_matrix_rows
from quadfl.model.params import QuadParams

__all__ = ["translational_acceleration", "angular_acceleration", "state_derivative", "rigid_body_derivative"]


def _components(a: np.ndarray) -> tuple:
    a = np.asarray(a, dtype=float)
    return tuple(a.tolist()) if a.ndim == 1 else tuple(np.moveaxis(a, -1, 0))


def _stack(xs) -> np.ndarray:
    return np.stack(np.broadcast_arrays(*[np.asarray(x) for x in xs]), axis=-1)


def _translational(c: Trig, u, params: QuadParams) -> tuple:
    """Eq. (4), z up: p'' = -g k + R k u / m."""
    Rk = thrust_direction_components(c)
    return Rk[0] * u / params.mass, Rk[1] * u / params.mass, Rk[2] * u / params.mass - params.g


def _angular(c: Trig, alpha_dot: tuple, tau: tuple, params: QuadParams) -> tuple:
    """Eq. (3) solved for alpha'': with omega = J alpha', Euler's I omega' = (I omega) x omega + tau
    (I the full tensor about the COM, body frame) and omega' = J alpha'' + J' alpha', so
    alpha'' = J^-1 (omega' - J' alpha')."""
    wx, wy, wz = matvec(euler_jacobian_rows(c), alpha_dot)
    if params.inertia_is_diagonal:
        # The paper's diagonal I, component by component (the paper's vehicle, bit for bit).
        Ixx, Iyy, Izz = params.Ixx, params.Iyy, params.Izz
        dwx = ((Iyy - Izz) * wy * wz + tau[0]) / Ixx
        dwy = ((Izz - Ixx) * wz * wx + tau[1]) / Iyy
        dwz = ((Ixx - Iyy) * wx * wy + tau[2]) / Izz
    else:
        # Full tensor: omega' = I^-1 (tau - omega x I omega).
        Iw = matvec(params.inertia.tolist(), (wx, wy, wz))
        rhs = (
            tau[0] - (wy * Iw[2] - wz * Iw[1]),
            tau[1] - (wz * Iw[0] - wx * Iw[2]),
            tau[2] - (wx * Iw[1] - wy * Iw[0]),
        )
        dwx, dwy, dwz = matvec(params.inertia_inverse.tolist(), rhs)
    dJ = matvec(euler_jacobian_dot_rows(c, alpha_dot[1], alpha_dot[2]), alpha_dot)
    return euler_rates_components(c, dwx - dJ[0], dwy - dJ[1], dwz - dJ[2])


def translational_acceleration(alpha: np.ndarray, thrust: np.ndarray, params: QuadParams) -> np.ndarray:
    """Eq. (4) with z up: p'' = -g k + R(alpha) k u / m [m/s^2], world frame, shape (..., 3)."""
    a = np.asarray(alpha, dtype=float)
    c = Trig(a[..., 0], a[..., 1], a[..., 2])
    return _stack(_translational(c, np.asarray(thrust, dtype=float), params))


def angular_acceleration(
    alpha: np.ndarray, alpha_dot: np.ndarray, torque_body: np.ndarray, params: QuadParams
) -> np.ndarray:
    """Eq. (3) solved for alpha'' [rad/s^2], shape (..., 3)."""
    a = np.asarray(alpha, dtype=float)
    ad = np.asarray(alpha_dot, dtype=float)
    tau = np.asarray(torque_body, dtype=float)
    c = Trig(a[..., 0], a[..., 1], a[..., 2])
    return _stack(_angular(c, (ad[..., 0], ad[..., 1], ad[..., 2]), (tau[..., 0], tau[..., 1], tau[..., 2]), params))


def state_derivative(x: np.ndarray, thrust, torque_body, params: QuadParams) -> np.ndarray:
    """x' for x = (p, p', alpha, alpha'), shape (12,) or (N, 12). Usable by any integrator.

    One vehicle runs on Python floats (fast in an RK4 loop); a batch runs vectorised.
    """
    x = np.asarray(x, dtype=float)
    xs = _components(x)
    tau = _components(torque_body)
    u = float(thrust) if x.ndim == 1 else np.asarray(thrust, dtype=float)
    c = Trig(xs[6], xs[7], xs[8])
    acc = _translational(c, u, params)
    alpha_dot = xs[9:12]
    alpha_ddot = _angular(c, alpha_dot, tau, params)
    parts = (*xs[3:6], *acc, *alpha_dot, *alpha_ddot)
    return np.array(parts) if x.ndim == 1 else _stack(parts)


def rigid_body_derivative(x: np.ndarray, force_B, moment_B, params: QuadParams, force_W=None) -> np.ndarray:
    """x' (12,) for x = (p, p', alpha, alpha') under any body wrench: eqs. (3)-(4) generalised.

    ``force_B`` (3,) [N] is the total non-gravity force in the body frame (the rotors' thrust along
    body z plus, with aerodynamics, the H-forces, drag and lift) and ``moment_B`` (3,) [N m] the
    moment about the COM in the body frame; ``force_W`` (3,) [N] an extra world-frame force on the
    COM (the wind drag of ``[realism.wind]``). p'' = -g e3 + (R F_B + F_W) / m, and alpha'' from
    Euler's equation as in :func:`state_derivative`, which this equals for F_B = (0, 0, u).
    """
    xs = _components(x)
    c = Trig(xs[6], xs[7], xs[8])
    R = rotation_matrix_rows(c)
    f = [float(v) for v in force_B]
    fw = (0.0, 0.0, 0.0) if force_W is None else tuple(float(v) for v in force_W)
    m = params.mass
    acc = (
        (R[0][0] * f[0] + R[0][1] * f[1] + R[0][2] * f[2] + fw[0]) / m,
        (R[1][0] * f[0] + R[1][1] * f[1] + R[1][2] * f[2] + fw[1]) / m,
        (R[2][0] * f[0] + R[2][1] * f[1] + R[2][2] * f[2] + fw[2]) / m - params.g,
    )
    tau = tuple(float(v) for v in moment_B)
    alpha_ddot = _angular(c, xs[9:12], tau, params)
    return np.array((*xs[3:6], *acc, *xs[9:12], *alpha_ddot))
