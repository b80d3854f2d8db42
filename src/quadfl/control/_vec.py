"""3-vector algebra on tuples of components (Python floats for one vehicle, arrays for a batch).

The baselines are written on these, like the paper's law in :mod:`quadfl.control.paper`: one vehicle
runs on floats (no small-array overhead), a batch on arrays of shape (N,), with the same code.
"""

from __future__ import annotations

import math

import numpy as np

from quadfl.model.kinematics import dot, matvec

__all__ = ["add", "sub", "scale", "cross", "dot", "matvec", "norm", "unit_with_derivatives", "columns"]


def add(*vs):
    return tuple(sum(v[i] for v in vs) for i in range(3))


def sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def scale(k, a):
    return (k * a[0], k * a[1], k * a[2])


def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def norm(a):
    # math.sqrt for floats: correctly rounded (x ** 0.5 is libm pow, which differs from sqrt in the
    # last bit for ~0.1 % of arguments), the same as the compiled kernel's (quadfl.sim.engine.kernels.se3_law).
    n2 = dot(a, a)
    return math.sqrt(n2) if isinstance(n2, float) else np.sqrt(n2)


def unit_with_derivatives(x, dx, ddx, n):
    """q = x / |x| and its first two time derivatives, given x, x', x'' and n = |x| > 0.

    q' = x'/n - x (x.x')/n^3;  q'' = x''/n - (2 x' (x.x') + x (|x'|^2 + x.x''))/n^3 + 3 x (x.x')^2/n^5.
    """
    inv = 1.0 / n
    inv3 = inv * inv * inv
    xdx = dot(x, dx)
    q = scale(inv, x)
    dq = sub(scale(inv, dx), scale(xdx * inv3, x))
    c2 = (dot(dx, dx) + dot(x, ddx)) * inv3 - 3.0 * xdx * xdx * inv3 * inv * inv
    ddq = tuple(ddx[i] * inv - 2.0 * dx[i] * xdx * inv3 - x[i] * c2 for i in range(3))
    return q, dq, ddq


def columns(rows):
    """Columns of a 3 x 3 matrix given by rows."""
    return tuple((rows[0][j], rows[1][j], rows[2][j]) for j in range(3))
