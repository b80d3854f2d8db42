"""The paper's claims, each checked against a measured figure.

Used by ``quadfl reproduce`` and the scripts in ``scripts/``; every check returns a :class:`Claim`
with the paper's statement, the measured value and whether it holds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from quadfl.control.gains import CG1, CG2
from quadfl.log import SimLog
from quadfl.sim.metrics import SETTLE_FLOOR, SETTLE_FRACTION, position_settling_time

__all__ = [
    "Claim",
    "table2_claims",
    "sim1_claims",
    "sim2_claims",
    "TABLE2",
    "SIM1_PEAK_WINDOW",
    "SIM1_STEADY_FROM",
    "CONVERGENCE_BAND",
]

# Table 2 as printed: (k_psi1, k_psi2, K1, K2, K3, K4).
TABLE2 = {
    "CG1": (9.0, 6.0, 31.6228, 47.0352, 34.9796, 8.3642),
    "CG2": (0.25, 1.0, 1.0001, 2.6762, 3.5811, 2.6762),
}
SIM1_PEAK_WINDOW = 1.0
"""'near t = 0': the window [0, 1] s in which every rotor must exceed 100 N."""
SIM1_STEADY_FROM = 5.0
"""'steady state': t >= 5 s, when the slowest error mode (pole -0.84 +- 0.84j of CG1) has decayed to
exp(-0.84 * 5) = 1.5 % of its start."""
CONVERGENCE_BAND = 0.01
"""'converged': final position error below 1 cm and final yaw error below 0.01 rad."""


@dataclass(frozen=True)
class Claim:
    """One statement of the paper and what was measured."""

    source: str
    paper: str
    measured: str
    holds: bool


def table2_claims() -> list[Claim]:
    out = []
    for name, gains in (("CG1", CG1), ("CG2", CG2)):
        printed = np.array(TABLE2[name])
        ours = np.array([*gains.k_psi, *gains.K[:, 0]])
        diag = bool(np.allclose(gains.K, gains.K[:, :1], rtol=1e-12, atol=0))  # K_i = k_i 1_3
        diff = np.abs(np.round(ours, 4) - printed)
        if name == "CG2":
            # The paper prints K1 = 1.0001; LQR gives K1 = sqrt(q1 / r) = 1 exactly (one unit in the
            # last printed digit). Every other entry must match to the printed digits.
            holds = diag and diff[2] <= 1.0e-4 + 1e-9 and bool(np.all(diff[[0, 1, 3, 4, 5]] < 1e-9))
            note = " (K1: paper 1.0001, LQR gives sqrt(q1/r) = 1.0000)"
        else:
            holds = diag and bool(np.all(diff < 1e-9))  # equal to the printed digits (up to float rounding)
            note = ""
        out.append(
            Claim(
                source="Table 2",
                paper=f"{name}: k_psi = ({printed[0]:g}, {printed[1]:g}), K = ({', '.join(f'{k:.4f}' for k in printed[2:])}) x 1_3",
                measured=f"k_psi = ({ours[0]:g}, {ours[1]:g}), K = ({', '.join(f'{k:.4f}' for k in ours[2:])}) x 1_3{note}",
                holds=holds,
            )
        )
    return out


def _converged(log: SimLog) -> tuple[bool, float, float]:
    if log.n == 0 or log.status.value != "completed":
        return False, float("nan"), float("nan")
    e = float(np.linalg.norm(log.position_error[-1]))
    y = float(abs(log.yaw_error[-1]))
    return (e < CONVERGENCE_BAND and y < CONVERGENCE_BAND), e, y


def sim1_claims(log: SimLog) -> list[Claim]:
    f = np.abs(log.rotor_forces)
    t = log.t
    early = f[t <= SIM1_PEAK_WINDOW]
    late = f[t >= SIM1_STEADY_FROM]
    peaks = early.max(axis=0) if len(early) else np.full(4, np.nan)
    late_max = float(late.max()) if len(late) else float("nan")
    above = np.nonzero((f >= 50.0).any(axis=1))[0]
    below_from = float(t[above[-1] + 1]) if len(above) and above[-1] + 1 < len(t) else float("nan")
    ok, e, y = _converged(log)
    return [
        Claim(
            "Sim 1, Fig. 6",
            f"near t = 0 every rotor thrust exceeds 100 N in magnitude (t <= {SIM1_PEAK_WINDOW:g} s)",
            f"peak |f_1..4| = {', '.join(f'{p:.0f}' for p in peaks)} N",
            bool(np.all(peaks > 100.0)) and log.status.value == "completed",
        ),
        Claim(
            "Sim 1, Fig. 6",
            f"steady-state thrusts stay below 50 N (t >= {SIM1_STEADY_FROM:g} s)",
            f"max |f| = {late_max:.1f} N for t >= {SIM1_STEADY_FROM:g} s; all |f| < 50 N from t = {below_from:.2f} s",
            bool(late_max < 50.0) and log.status.value == "completed",
        ),
        Claim(
            "Sim 1, Figs. 4-5",
            "position and yaw converge to the time-varying reference",
            f"final |e_p| = {e:.2e} m, |e_psi| = {y:.2e} rad at t = {t[-1]:.0f} s" if log.n else "no samples",
            ok,
        ),
    ]


def sim2_claims(log_cg1: SimLog, log_cg2: SimLog) -> list[Claim]:
    out = []
    for name, log in (("CG1", log_cg1), ("CG2", log_cg2)):
        ok, e, y = _converged(log)
        out.append(
            Claim(
                "Sim 2, Fig. 7",
                f"with {name} the quadrotor converges to (5, 10, 15) m, yaw 1 rad",
                f"final |e_p| = {e:.2e} m, |e_psi| = {y:.2e} rad at t = {log.t[-1]:.0f} s" if log.n else "no samples",
                ok,
            )
        )
    p1 = float(np.abs(log_cg1.rotor_forces).max()) if log_cg1.n else float("nan")
    p2 = float(np.abs(log_cg2.rotor_forces).max()) if log_cg2.n else float("nan")
    out.append(
        Claim(
            "Sim 2, Fig. 8",
            "CG2 needs smaller rotor thrusts than CG1",
            f"peak |f|: CG1 {p1:.1f} N, CG2 {p2:.1f} N",
            bool(p2 < p1),
        )
    )
    # The settling time of every command (quadfl.sim.metrics): |e_p| within max(2 % of |e_p(0)|, 2 cm).
    # From |e_p(0)| = |(5, 10, 15)| = 18.7 m the band is 0.37 m, so the 2 cm floor plays no part here.
    s1 = position_settling_time(log_cg1)
    s2 = position_settling_time(log_cg2)
    out.append(
        Claim(
            "Sim 2, Fig. 7",
            "CG2 settles more slowly than CG1 (performance deteriorates)",
            f"settling time of |e_p| (within max({SETTLE_FRACTION:.0%} of |e_p(0)|, {SETTLE_FLOOR * 100:g} cm)): "
            f"CG1 {s1:.2f} s, CG2 {s2:.2f} s",
            bool(s2 > s1),
        )
    )
    return out
