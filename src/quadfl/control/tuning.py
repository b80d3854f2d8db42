"""Gains of the baselines, matched to the paper's gains so that the comparison is like for like.

The paper's closed-loop position error obeys eq. (15): per axis the quartic
s^4 + K4 s^3 + K3 s^2 + K2 s + K1 = 0 (CG1: poles -0.842 +- 0.842j and -3.34 +- 3.34j).

A cascaded controller (SE(3), PID) linearised about hover is block-triangular: an outer position
loop e'' + a1 e' + a0 e = g e_tilt driven by an inner attitude loop e_tilt'' + b1 e_tilt' + b0 e_tilt = 0.
Its closed-loop poles are the union of the two loops' poles. :func:`cascade_from_gains` splits the
paper's four poles into the slow pair (position loop) and the fast pair (attitude loop), so the
baseline's linearised closed loop has exactly the paper's eigenvalues. Yaw uses the paper's yaw
gains (k_psi1, k_psi2) for every controller.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from quadfl.control.gains import Gains

__all__ = ["CascadeDesign", "cascade_from_gains", "position_poles"]


@dataclass(frozen=True)
class CascadeDesign:
    """Second-order loop coefficients, per axis x, y, z (shape (3,)).

    position : (a1, a0) of e'' + a1 e' + a0 e = 0, [1/s], [1/s^2] (outer loop).
    attitude : (b1, b0) of e'' + b1 e' + b0 e = 0 for roll and pitch (inner loop).
    yaw : (k_psi2, k_psi1) of the paper's eq. (9).
    """

    position: tuple[np.ndarray, np.ndarray]
    attitude: tuple[float, float]
    yaw: tuple[float, float]


def position_poles(gains: Gains) -> np.ndarray:
    """Roots of eq. (15) per axis, shape (3, 4)."""
    K = gains.K
    return np.array([np.roots([1.0, K[3, i], K[2, i], K[1, i], K[0, i]]) for i in range(3)])


def _pairs(roots: Iterable[complex]) -> list[tuple[float, float]]:
    """Group four roots of a real quartic into two real quadratics s^2 + c1 s + c0, slow first."""
    roots = list(roots)
    cplx = sorted([r for r in roots if r.imag > 1e-9 * max(1.0, abs(r))], key=abs)
    real = sorted([r.real for r in roots if abs(r.imag) <= 1e-9 * max(1.0, abs(r))], key=abs)
    quads = [(-2.0 * r.real, abs(r) ** 2) for r in cplx]
    quads += [(-(real[k] + real[k + 1]), real[k] * real[k + 1]) for k in range(0, len(real), 2)]
    return sorted(quads, key=lambda q: (round(q[1], 9), q[0]))  # by natural frequency^2, then damping


def cascade_from_gains(gains: Gains) -> CascadeDesign:
    """Split the paper's poles (see the module docstring) into outer and inner loops."""
    poles = position_poles(gains)
    if np.any(poles.real >= 0):
        raise ValueError(f"gains {gains.name!r}: eq. (15) is not stable")
    quads = [_pairs(p) for p in poles]
    a1 = np.array([q[0][0] for q in quads])
    a0 = np.array([q[0][1] for q in quads])
    # The attitude loop is shared by roll and pitch; take the x and y axes' fast pair (equal for
    # the paper's diagonal gains; the slower of the two otherwise).
    fast = min((quads[0][1], quads[1][1]), key=lambda q: q[1])
    k1, k2 = gains.k_psi
    return CascadeDesign(position=(a1, a0), attitude=(float(fast[0]), float(fast[1])), yaw=(k2, k1))
