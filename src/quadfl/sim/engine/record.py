"""Record and check kernels: a step's log row, the checks after ``mj_step`` (MuJoCo's warnings, the
divergence limit), and a batch simulation's online metrics from its row.
"""

from __future__ import annotations

import math

from quadfl.sim.engine.compiling import kernel
from quadfl.sim.engine.layout import (
    A_AMAX,
    A_AMIN,
    A_FINALERR,
    A_FINALT,
    A_FINALYAW,
    A_FMAX,
    A_FMIN,
    A_MAXERR,
    A_MINCOS,
    A_SAT,
    A_SUMSQ,
    BAD_CTRL,
    BAD_QACC,
    BAD_QPOS,
    C_DT,
    C_EOFF,
    C_EST,
    C_KETA,
    C_LAG,
    C_SPEED,
    EW_OUT,
    L_A,
    L_AD,
    L_APP,
    L_EST,
    L_F,
    L_OMEGA,
    L_P,
    L_RP,
    L_RYAW,
    L_SAT,
    L_T,
    L_TAU,
    L_U,
    L_UD,
    L_V,
    NONFINITE_STATE,
    O_F,
    O_TAU,
    OK,
    R_YAW,
    S_A,
    S_AD,
    S_P,
    S_V,
    W_FAPP,
    W_LU,
    W_LUD,
    W_OUT,
    W_SAT,
    WARN_BADCTRL,
    WARN_BADQACC,
    WARN_BADQPOS,
    WARN_BADQVEL,
)

DIVERGENCE_LIMIT = 1e6  # as quadfl.sim.run.loop.DIVERGENCE_LIMIT (tests check they agree)


@kernel
def finite_within(x):
    """All |x| <= DIVERGENCE_LIMIT (NaN fails the comparison). Callers pass the view to check
    (``x[:n]``), not a count: a constant count would be typed as that literal and compile one
    specialization per number."""
    for i in range(x.shape[0]):
        if not abs(x[i]) <= DIVERGENCE_LIMIT:
            return False
    return True


@kernel
def record(k, s, cfg, wk, ref, act, row):
    """Log row k: the true state, the held command, the reference, applied forces, saturation."""
    row[L_T] = k * cfg[C_DT]
    for i in range(3):
        row[L_P + i] = s[S_P + i]
        row[L_V + i] = s[S_V + i]
        row[L_A + i] = s[S_A + i]
        row[L_AD + i] = s[S_AD + i]
        row[L_TAU + i] = wk[W_OUT + O_TAU + i]
        row[L_RP + i] = ref[k, i]
    row[L_U] = wk[W_LU]
    row[L_UD] = wk[W_LUD]
    for i in range(4):
        row[L_F + i] = wk[W_OUT + O_F + i]
        if cfg[C_SPEED] != 0.0:  # rotor speeds act [rad/s]: thrust k_eta omega^2 (quadfl.sim.run.effects)
            row[L_APP + i] = cfg[C_KETA] * (act[i] * act[i])
            row[L_OMEGA + i] = act[i]
        else:
            row[L_APP + i] = act[i] if cfg[C_LAG] != 0.0 else wk[W_FAPP + i]
    row[L_RYAW] = ref[k, R_YAW]
    row[L_SAT] = wk[W_SAT]
    if cfg[C_EST] != 0.0:  # the estimate the controller read (the row has NCOL_EST columns)
        o = int(cfg[C_EOFF]) + EW_OUT
        for i in range(12):
            row[L_EST + i] = wk[o + i]


@kernel
def split_columns(log, rows, groups, out):
    """Copy column groups of the log rows ``log[:rows]`` into ``out`` in one pass over the rows (a copy
    of each group by itself reads the whole log once per group: about 5x slower). Row g of ``groups``
    is (first column, width, offset): the group's rows x width numbers go, row-major, to
    ``out[rows * offset : rows * (offset + width)]``."""
    for i in range(rows):
        for g in range(groups.shape[0]):
            col = groups[g, 0]
            width = groups[g, 1]
            o = rows * groups[g, 2] + i * width
            for j in range(width):
                out[o + j] = log[i, col + j]


@kernel
def mujoco_check(qpos, qvel, warn, check_warn):
    """After mj_step: MuJoCo's warnings in simulate.check_plant's order (bad acceleration, bad control,
    bad position or velocity: past 1e10 MuJoCo resets the simulation, which would fly on from rest),
    then |qvel|, |qpos| finite."""
    if check_warn:
        if warn[WARN_BADQACC] != 0:
            return BAD_QACC
        if warn[WARN_BADCTRL] != 0:
            return BAD_CTRL
        if warn[WARN_BADQPOS] != 0 or warn[WARN_BADQVEL] != 0:
            return BAD_QPOS
    if not finite_within(qvel[:6]):
        return NONFINITE_STATE
    if not finite_within(qpos[:7]):
        return NONFINITE_STATE
    return OK


@kernel
def _nanmax(a, b):
    """np.maximum: NaN if either is NaN."""
    if a != a or b != b:
        return math.nan
    return a if a >= b else b


@kernel
def _nanmin(a, b):
    if a != a or b != b:
        return math.nan
    return a if a <= b else b


@kernel
def accumulate(k, steps, row, acc, env, env_every, trig):
    """Online metrics of one simulation from its log row k (quadfl.sim.run.batch's figures); ``trig`` the
    logged state's sin, cos of phi, theta, psi (s[S_TRIG:])."""
    e0, e1, e2 = row[L_P] - row[L_RP], row[L_P + 1] - row[L_RP + 1], row[L_P + 2] - row[L_RP + 2]
    err = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    acc[A_SUMSQ] += err * err
    acc[A_MAXERR] = _nanmax(acc[A_MAXERR], err)
    acc[A_FINALERR] = err
    acc[A_FINALYAW] = row[L_A + 2] - row[L_RYAW]
    acc[A_FINALT] = row[L_T]
    f = row[L_F : L_F + 4]
    a = row[L_APP : L_APP + 4]
    acc[A_FMAX] = _nanmax(acc[A_FMAX], _nanmax(_nanmax(f[0], f[1]), _nanmax(f[2], f[3])))
    acc[A_FMIN] = _nanmin(acc[A_FMIN], _nanmin(_nanmin(f[0], f[1]), _nanmin(f[2], f[3])))
    acc[A_AMAX] = _nanmax(acc[A_AMAX], _nanmax(_nanmax(a[0], a[1]), _nanmax(a[2], a[3])))
    acc[A_AMIN] = _nanmin(acc[A_AMIN], _nanmin(_nanmin(a[0], a[1]), _nanmin(a[2], a[3])))
    if k < steps and row[L_SAT] != 0.0:
        acc[A_SAT] += 1.0
    acc[A_MINCOS] = _nanmin(acc[A_MINCOS], trig[1] * trig[3])  # cos phi cos theta
    if k % env_every == 0:
        env[k // env_every] = err
