"""Controller gains: LQR on the tracking-error system (16) and the yaw gains of eq. (9).

Table 2 of the paper is reproduced by :data:`CG1` and :data:`CG2`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "Gains",
    "LqrWeights",
    "error_system",
    "lqr_position_gains",
    "yaw_gains",
    "gains_from_weights",
    "position_gain_diagonals",
    "CG1_WEIGHTS",
    "CG2_WEIGHTS",
    "CG1",
    "CG2",
    "NAMED_GAINS",
]


@dataclass(frozen=True)
class Gains:
    """Gains of the paper's law.

    Attributes
    ----------
    k_psi : tuple[float, float]
        (k_psi1, k_psi2) of eq. (9): v_psi = psi_r'' - k_psi2 e_psi' - k_psi1 e_psi.
    K : np.ndarray
        (4, 3) array: row i-1 is the diagonal of K_i in eq. (14), per axis (x, y, z).
    name : str
        Label for logs and reports.
    """

    k_psi: tuple[float, float]
    K: np.ndarray
    name: str = "custom"

    def __post_init__(self) -> None:
        K = np.array(self.K, dtype=float)
        if K.shape == (4,):
            K = np.repeat(K[:, None], 3, axis=1)
        if K.shape != (4, 3):
            raise ValueError(f"K must have 4 entries or shape (4, 3), got shape {K.shape}")
        K.setflags(write=False)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "k_psi", (float(self.k_psi[0]), float(self.k_psi[1])))

    @property
    def K_matrix(self) -> np.ndarray:
        """K = [K1 K2 K3 K4] of eq. (16), shape (3, 12)."""
        return np.hstack([np.diag(k) for k in self.K])

    def as_dict(self) -> dict:
        return {"name": self.name, "k_psi": list(self.k_psi), "K": self.K.tolist()}


@dataclass(frozen=True)
class LqrWeights:
    """Design weights: LQR Q = blkdiag(q1 1_3, q2 1_3, q3 1_3, q4 1_3), R = r 1_3; yaw (omega_n, zeta)."""

    q: tuple[float, float, float, float]
    r: float
    omega_n: float
    zeta: float = 1.0
    name: str = "custom"


def error_system() -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of eq. (16): four chained integrators per axis, e = (e_p, e_p', e_p'', e_p''')."""
    Z, I = np.zeros((3, 3)), np.eye(3)
    A = np.block([[Z, I, Z, Z], [Z, Z, I, Z], [Z, Z, Z, I], [Z, Z, Z, Z]])
    B = np.vstack([Z, Z, Z, I])
    return A, B


def lqr_position_gains(q: tuple[float, float, float, float], r: float) -> np.ndarray:
    """LQR gain K (3, 12) of system (16) with python-control, Q = blkdiag(q_i 1_3), R = r 1_3."""
    if any(qi < 0 for qi in q) or r <= 0:
        raise ValueError("LQR weights need q >= 0 and r > 0")
    A, B = error_system()
    Q = np.kron(np.diag(np.asarray(q, dtype=float)), np.eye(3))
    import warnings

    import control  # here, not at module level: importing python-control takes about 1.3 s

    # Extreme weights (q = 1e300) make scipy's Riccati solver overflow: its RuntimeWarnings are
    # caught here, at the source, and the failure is one ValueError (the caller's one-line message).
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        try:
            K, _, _ = control.lqr(A, B, Q, r * np.eye(3))
        except (np.linalg.LinAlgError, ValueError, ArithmeticError) as exc:
            raise ValueError(" ".join(str(exc).split()) or type(exc).__name__) from None
    K = np.asarray(K, dtype=float)
    if not np.isfinite(K).all():
        raise ValueError("the LQR gain is not finite")
    return K


# Designed gains keyed by their LQR weights (q, r): the diagonals (4, 3) of K, as gains_from_weights
# takes them. The paper's two weight sets are stored (python-control 0.10 / scipy; tests/test_gains.py
# checks them against a fresh design), so the named gains cost no python-control import; other weights
# are designed once per process.
_DESIGNED: dict[tuple, tuple] = {
    ((1.0, 0.0, 0.5, 0.0), 0.001): (
        (31.622776601683707, 31.622776601683707, 31.622776601683707),
        (47.03515180988749, 47.03515180988749, 47.03515180988749),
        (34.97962139196492, 34.97962139196492, 34.97962139196492),
        (8.36416420115803, 8.36416420115803, 8.36416420115803),
    ),
    ((1.0, 0.0, 0.5, 0.0), 1.0): (
        (1.000000000000011, 1.000000000000011, 1.000000000000011),
        (2.6762431989952855, 2.6762431989952855, 2.6762431989952855),
        (3.5811388300842193, 3.5811388300842193, 3.5811388300842184),
        (2.6762431989952726, 2.6762431989952726, 2.676243198995272),
    ),
}


def position_gain_diagonals(q: tuple[float, float, float, float], r: float, cached: bool = True) -> np.ndarray:
    """Diagonals (4, 3) of K_1..K_4 from :func:`lqr_position_gains` (cached by (q, r) unless ``cached=False``)."""
    key = (tuple(float(x) for x in q), float(r))
    if cached and key in _DESIGNED:
        return np.array(_DESIGNED[key])
    K = lqr_position_gains(q, r)
    diag = np.stack([np.diag(K[:, 3 * i : 3 * i + 3]) for i in range(4)])
    if cached:
        _DESIGNED[key] = tuple(tuple(float(x) for x in row) for row in diag)
    return diag


def yaw_gains(omega_n: float, zeta: float) -> tuple[float, float]:
    """(k_psi1, k_psi2) = (omega_n^2, 2 zeta omega_n) from the standard form of eq. (9)."""
    return omega_n**2, 2.0 * zeta * omega_n


def gains_from_weights(w: LqrWeights) -> Gains:
    """Design the full gain set from LQR and yaw weights."""
    diag = position_gain_diagonals(w.q, w.r)
    return Gains(k_psi=yaw_gains(w.omega_n, w.zeta), K=diag, name=w.name)


# Section "Controller gains": Q = blkdiag(1_3, 0_3, 0.5 1_3, 0_3), R = 0.001 1_3, xi = 1, omega_n = 3.
CG1_WEIGHTS = LqrWeights(q=(1.0, 0.0, 0.5, 0.0), r=0.001, omega_n=3.0, zeta=1.0, name="CG1")
# CG2: same Q and xi, R = 1 1_3 and omega_n = 0.5.
CG2_WEIGHTS = LqrWeights(q=(1.0, 0.0, 0.5, 0.0), r=1.0, omega_n=0.5, zeta=1.0, name="CG2")

CG1 = gains_from_weights(CG1_WEIGHTS)
# Table 2 prints CG2 K1 = 1.0001; LQR gives K1 = sqrt(q1 / r) = 1.0000 exactly. The other entries
# match the table to the printed digits.
CG2 = gains_from_weights(CG2_WEIGHTS)

NAMED_GAINS: dict[str, Gains] = {"CG1": CG1, "CG2": CG2}
