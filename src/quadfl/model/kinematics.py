"""Attitude kinematics of the paper, as pure functions that broadcast over leading axes.

Conventions (fixed for the project):

* alpha = (phi, theta, psi) are XYZ Euler-Cardan angles [rad], R_WB = Rx(phi) Ry(theta) Rz(psi) maps
  body-frame vectors to the world frame (z up).
* J(alpha) maps alpha' to the body-frame angular velocity, omega_B = J(alpha) alpha' (eq. 2).
* H(alpha) = d(R k)/d alpha, the derivative of the body z axis in world coordinates (before eq. 10).
* MuJoCo quaternions are (w, x, y, z), body -> world. This module is the only place that converts
  between quaternions and Euler angles.

Each formula is written once, component by component (the ``*_rows`` / ``*_components`` functions):
a component is a Python float (one vehicle, fast scalar arithmetic) or an array (a batch, vectorised).
The matrix functions (``rotation_matrix`` ...) stack those components into arrays of shape
(..., 3, 3) for the analytic model and the tests.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

__all__ = [
    "Trig",
    "trig",
    "rotation_matrix",
    "thrust_direction",
    "euler_jacobian",
    "euler_jacobian_dot",
    "euler_rates_from_body_rates",
    "thrust_direction_jacobian",
    "thrust_direction_jacobian_dot",
    "euler_from_quat",
    "quat_from_euler",
    "wrap_angle",
    "unwrap_near",
]

Scalar = "float | np.ndarray"
Vec3 = tuple  # three components, each a float or an array of the batch shape


class Trig:
    """sin and cos of the three Euler angles, computed once and shared by all formulas."""

    __slots__ = ("sf", "cf", "st", "ct", "sp", "cp")

    def __init__(self, phi, theta, psi):
        sin: Callable[[Any], Any]
        cos: Callable[[Any], Any]
        if isinstance(phi, float) and isinstance(theta, float) and isinstance(psi, float):
            sin, cos = math.sin, math.cos
        else:
            sin, cos = np.sin, np.cos
        self.sf, self.cf = sin(phi), cos(phi)
        self.st, self.ct = sin(theta), cos(theta)
        self.sp, self.cp = sin(psi), cos(psi)


def trig(alpha: np.ndarray) -> Trig:
    """:class:`Trig` of alpha (..., 3) as arrays."""
    alpha = np.asarray(alpha, dtype=float)
    return Trig(alpha[..., 0], alpha[..., 1], alpha[..., 2])


# ---- formulas, component by component ---------------------------------------------------------


def rotation_rows(c: Trig) -> tuple[Vec3, Vec3, Vec3]:
    """Rows of R_WB = Rx(phi) Ry(theta) Rz(psi) (the matrix printed in the paper)."""
    sf, cf, st, ct, sp, cp = c.sf, c.cf, c.st, c.ct, c.sp, c.cp
    return (
        (cp * ct, -sp * ct, st),
        (sp * cf + cp * st * sf, cp * cf - sp * st * sf, -ct * sf),
        (sp * sf - cp * st * cf, sf * cp + sp * st * cf, ct * cf),
    )


def thrust_direction_components(c: Trig) -> Vec3:
    """R k, the body z axis in the world frame: (sin th, -cos th sin phi, cos th cos phi)."""
    return (c.st, -c.ct * c.sf, c.ct * c.cf)


def thrust_jacobian_columns(c: Trig) -> tuple[Vec3, Vec3]:
    """Columns H_(1), H_(2) of H = d(R k)/d alpha; the third column is zero."""
    return (0.0 * c.st, -c.ct * c.cf, -c.ct * c.sf), (c.ct, c.st * c.sf, -c.st * c.cf)


def thrust_jacobian_dot_columns(c: Trig, dphi, dtheta) -> tuple[Vec3, Vec3]:
    """Columns of H' = dH/dt = (dH/dphi) phi' + (dH/dtheta) theta'."""
    sf, cf, st, ct = c.sf, c.cf, c.st, c.ct
    col1 = (0.0 * st, st * dtheta * cf + ct * sf * dphi, st * dtheta * sf - ct * cf * dphi)
    col2 = (-st * dtheta, ct * dtheta * sf + st * cf * dphi, -ct * dtheta * cf + st * sf * dphi)
    return col1, col2


def euler_jacobian_rows(c: Trig) -> tuple[Vec3, Vec3, Vec3]:
    """Rows of J(alpha) of eq. (2)."""
    z = 0.0 * c.st
    return (c.cp * c.ct, c.sp, z), (-c.ct * c.sp, c.cp, z), (c.st, z, 1.0 + z)


def euler_jacobian_dot_rows(c: Trig, dtheta, dpsi) -> tuple[Vec3, Vec3, Vec3]:
    """Rows of J' = dJ/dt."""
    st, ct, sp, cp = c.st, c.ct, c.sp, c.cp
    z = 0.0 * st * dtheta
    return (
        (-sp * dpsi * ct - cp * st * dtheta, cp * dpsi, z),
        (st * dtheta * sp - ct * cp * dpsi, -sp * dpsi, z),
        (ct * dtheta, z, z),
    )


def matvec(rows: Sequence[Vec3], x: Vec3) -> Vec3:
    """Rows (3 x 3) times a 3-vector, components float or array."""
    return tuple(r[0] * x[0] + r[1] * x[1] + r[2] * x[2] for r in rows)


def dot(a: Vec3, b: Vec3):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def euler_rates_components(c: Trig, wx, wy, wz) -> Vec3:
    """alpha' = J^-1 omega_B in closed form (divides by cos theta)."""
    dphi = (c.cp * wx - c.sp * wy) / c.ct
    return dphi, c.sp * wx + c.cp * wy, wz - c.st * dphi


def _libm(fn, *arrays) -> np.ndarray:
    """``fn`` (a ``math`` function) element by element over arrays of one shape."""
    shape = np.shape(arrays[0])
    flat = [np.asarray(a, dtype=float).ravel().tolist() for a in arrays]
    return np.fromiter(map(fn, *flat), dtype=float, count=len(flat[0])).reshape(shape)


def euler_components_from_quat(w, x, y, z, *, libm: bool = False) -> Vec3:
    """(phi, theta, psi) of a unit quaternion (w, x, y, z); float or array components.

    ``libm=True`` evaluates atan2 and asin of array components with the ``math`` module, element by
    element: numpy's SIMD ``arctan2``/``arcsin`` differ from libm in the last bit for ~8 % of
    arguments, and the batched runner must reproduce single (float) runs bit for bit.
    """
    scalar = isinstance(w, float)
    atan2, asin = (math.atan2, math.asin) if scalar else (np.arctan2, np.arcsin)
    # Entries of R_WB: R02 = sin th, R12 = -cos th sin phi, R22 = cos th cos phi,
    # R01 = -sin psi cos th, R00 = cos psi cos th.
    r02 = 2.0 * (x * z + w * y)
    r12 = 2.0 * (y * z - w * x)
    r22 = 1.0 - 2.0 * (x * x + y * y)
    r01 = 2.0 * (x * y - w * z)
    r00 = 1.0 - 2.0 * (y * y + z * z)
    r02 = min(1.0, max(-1.0, r02)) if scalar else np.clip(r02, -1.0, 1.0)
    if libm and not scalar:
        return _libm(math.atan2, -r12, r22), _libm(math.asin, r02), _libm(math.atan2, -r01, r00)
    return atan2(-r12, r22), asin(r02), atan2(-r01, r00)


# ---- array (matrix) forms -----------------------------------------------------------------------


def _mat(rows) -> np.ndarray:
    """Stack 3 rows of 3 entries of shape (...) into (..., 3, 3)."""
    shape = np.broadcast(*[np.asarray(e) for row in rows for e in row]).shape
    out = np.empty(shape + (3, 3))
    for i, row in enumerate(rows):
        for j, e in enumerate(row):
            out[..., i, j] = e
    return out


def _split(v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    v = np.asarray(v, dtype=float)
    return v[..., 0], v[..., 1], v[..., 2]


def rotation_matrix(alpha: np.ndarray) -> np.ndarray:
    """R_WB(alpha) = Rx(phi) Ry(theta) Rz(psi), body -> world, shape (..., 3, 3)."""
    return _mat(rotation_rows(trig(alpha)))


def thrust_direction(alpha: np.ndarray) -> np.ndarray:
    """R k: the body z axis in the world frame, shape (..., 3)."""
    return np.stack(thrust_direction_components(trig(alpha)), axis=-1)


def euler_jacobian(alpha: np.ndarray) -> np.ndarray:
    """J(alpha) of eq. (2), omega_B = J alpha', shape (..., 3, 3). Singular where cos(theta) = 0."""
    return _mat(euler_jacobian_rows(trig(alpha)))


def euler_jacobian_dot(alpha: np.ndarray, alpha_dot: np.ndarray) -> np.ndarray:
    """J'(alpha, alpha') = dJ/dt, shape (..., 3, 3)."""
    _, dth, dps = _split(alpha_dot)
    return _mat(euler_jacobian_dot_rows(trig(alpha), dth, dps))


def thrust_direction_jacobian(alpha: np.ndarray) -> np.ndarray:
    """H(alpha) = d(R k)/d alpha, shape (..., 3, 3); its last column is zero."""
    h1, h2 = thrust_jacobian_columns(trig(alpha))
    return _mat([(h1[i], h2[i], 0.0 * h2[0]) for i in range(3)])


def thrust_direction_jacobian_dot(alpha: np.ndarray, alpha_dot: np.ndarray) -> np.ndarray:
    """H'(alpha, alpha') = dH/dt, shape (..., 3, 3)."""
    dph, dth, _ = _split(alpha_dot)
    h1, h2 = thrust_jacobian_dot_columns(trig(alpha), dph, dth)
    return _mat([(h1[i], h2[i], 0.0 * h2[0]) for i in range(3)])


def euler_rates_from_body_rates(alpha: np.ndarray, omega_body: np.ndarray) -> np.ndarray:
    """alpha' = J(alpha)^-1 omega_B in closed form, shape (..., 3). Divides by cos(theta)."""
    return np.stack(euler_rates_components(trig(alpha), *_split(omega_body)), axis=-1)


def euler_from_quat(quat_wxyz: np.ndarray) -> np.ndarray:
    """XYZ Euler angles (phi, theta, psi) [rad] of a quaternion (w, x, y, z), shape (..., 3).

    theta is in [-pi/2, pi/2]; phi and psi in (-pi, pi]. Use :func:`unwrap_near` for continuity.
    """
    q = np.asarray(quat_wxyz, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.stack(euler_components_from_quat(q[..., 0], q[..., 1], q[..., 2], q[..., 3]), axis=-1)


def quat_from_euler(alpha: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of R = Rx(phi) Ry(theta) Rz(psi), shape (..., 4), with w >= 0."""
    alpha = np.asarray(alpha, dtype=float)
    h = 0.5 * alpha
    c = np.cos(h)
    s = np.sin(h)
    cf, ct, cp = c[..., 0], c[..., 1], c[..., 2]
    sf, st, sp = s[..., 0], s[..., 1], s[..., 2]
    # q = qx(phi) * qy(theta) * qz(psi), Hamilton product.
    w = cf * ct * cp - sf * st * sp
    x = sf * ct * cp + cf * st * sp
    y = cf * st * cp - sf * ct * sp
    z = cf * ct * sp + sf * st * cp
    q = np.stack([w, x, y, z], axis=-1)
    return np.negative(q, out=q, where=q[..., :1] < 0)  # w >= 0 (in place: 4x faster than np.where)


def wrap_angle(angle):
    """Wrap angles [rad] to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def unwrap_near(angle, previous):
    """The representative of ``angle`` (mod 2 pi) closest to ``previous`` [rad]: continuous yaw."""
    return previous + wrap_angle(angle - previous)
