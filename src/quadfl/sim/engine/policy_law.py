"""The policy law: a learned MLP policy's whole control step as a kernel of the compiled loop.

:class:`quadfl.control.policy.PolicyController` flies a policy in Python, one forward pass per control
step for all simulations. Where its network is a common MLP (its ``program``,
:mod:`quadfl.control.mlp`), the engine runs the same step here, for each vehicle inside its loop
(law code :data:`LAW_POLICY`): the observation of :mod:`quadfl.control.contract` (float32 values),
the forward pass (:func:`quadfl.control.mlp.forward`, compiled with the kernels), the clip to [-1, 1]
and the contract's action map on the nominal vehicle (``thrusts``, ``ctbr`` with its rate loop,
``wrench``), the forces clipped to the rotor bounds. It logs the thrust and torque of the forces flown.

Where it keeps what (no new configuration slots): the law's constants are the baseline-gains slot
``cfg[C_LGAINS:]`` (:data:`PL_BLOCK` ...), and the network, the previous action and scratch are a block
at the *end* of each run's work vector, ``wk[len(wk) - lg[PL_BLOCK]:]`` (:data:`PB_PREV` ...), after the
latency's ring and the estimator's block, whatever their sizes. :func:`block_size`,
:func:`law_constants` and :func:`init_block` pack them from a controller.
"""

from __future__ import annotations

import numpy as np

from quadfl.control.mlp import forward as _mlp_forward
from quadfl.control.mlp import forward_rows as _mlp_forward_rows
from quadfl.sim.engine.compiling import kernel
from quadfl.sim.engine.layout import (
    C_LGAINS,
    C_NOISE,
    C_VEH,
    LGAINS_SIZE,
    O_F,
    O_TAU,
    S_P,
    S_Q,
    S_R,
    S_V,
    S_W,
    V_B,
    V_BINV,
    V_HOVER,
    V_I,
)
from quadfl.sim.engine.readout import complete_state

__all__ = [
    "LAW_POLICY",
    "ACT_THRUSTS",
    "ACT_CTBR",
    "ACT_WRENCH",
    "policy_law",
    "mlp_forward",
    "mlp_forward_rows",
    "block_size",
    "law_constants",
    "init_block",
]

LAW_POLICY = 4
"""The law code (``cfg[C_LAW]``) of a policy flown by this kernel (after layout's LAW_PAPER ... LAW_PID)."""

ACT_THRUSTS, ACT_CTBR, ACT_WRENCH = 0, 1, 2  # contract.ACTIONS in order
# The law's constants (cfg[C_LGAINS:]): the block's length, the action mode, the attitude encoding
# (0 rotation, 1 quaternion), thrust_scale, rate_max (3), rate_gain (3), torque_scale, and where the
# program starts in the block.
PL_BLOCK, PL_MODE, PL_ATT, PL_SF, PL_RMAX, PL_RGAIN, PL_STAU, PL_PROG = 0, 1, 2, 3, 4, 7, 10, 11
# The block (offsets from its start): the previous action (4), the observation (22 at most), the
# network's output (4), the rotor bounds lo (4), hi (4), the hover split f_hover (4), the torque
# authority tau_auth (3), then scratch (2 x the network's width) and the program.
PB_PREV, PB_OBS, PB_ACT, PB_LO, PB_HI, PB_FH, PB_TAUTH, PB_SCR = 0, 4, 26, 30, 34, 38, 42, 45

mlp_forward = kernel(_mlp_forward)  # compiled with the kernels, called from policy_law
mlp_forward_rows = kernel(_mlp_forward_rows)  # the same pass for a policy controller in Python (mlp.ENGINE_ROWS)


@kernel
def _f32(x):
    """x rounded to float32 (the observation's type), as a float64."""
    return np.float64(np.float32(x))


@kernel
def policy_law(m, r, cfg, wk, out):
    """The policy's step on the measured state ``m`` and reference row ``r``: rotor forces and tau_B into
    ``out``, the previous action updated; returns the thrust u = sum f [N] of the forces flown."""
    lg = cfg[C_LGAINS : C_LGAINS + LGAINS_SIZE]
    veh = cfg[C_VEH:]
    base = wk.shape[0] - int(lg[PL_BLOCK])
    if cfg[C_NOISE] != 0.0:  # m is the measured copy: R, q and omega_B of the noisy angles and rates
        complete_state(m)
    o = base + PB_OBS
    for i in range(3):
        wk[o + i] = _f32(m[S_P + i] - r[i])
        wk[o + 3 + i] = _f32(m[S_V + i] - r[3 + i])
    if lg[PL_ATT] == 0.0:
        for i in range(9):
            wk[o + 6 + i] = _f32(m[S_R + i])
        j = o + 15
    else:
        sign = -1.0 if m[S_Q] < 0.0 else 1.0
        for i in range(4):
            wk[o + 6 + i] = _f32(m[S_Q + i] * sign)
        j = o + 10
    for i in range(3):
        wk[j + i] = _f32(m[S_W + i])
    for i in range(4):
        wk[j + 3 + i] = _f32(wk[base + PB_PREV + i])
    n_obs = j + 7 - o
    p0 = base + int(lg[PL_PROG])
    width = int(wk[p0 + 4])
    y = wk[base + PB_ACT : base + PB_ACT + 4]
    mlp_forward(wk[p0:], wk[o : o + n_obs], y, wk[base + PB_SCR : base + PB_SCR + 2 * width])
    a0, a1, a2, a3 = _clip1(y[0]), _clip1(y[1]), _clip1(y[2]), _clip1(y[3])
    wk[base + PB_PREV], wk[base + PB_PREV + 1], wk[base + PB_PREV + 2], wk[base + PB_PREV + 3] = a0, a1, a2, a3

    mode = lg[PL_MODE]
    sf = lg[PL_SF]
    fh = base + PB_FH
    if mode == ACT_THRUSTS:
        f0 = wk[fh] * (1.0 + sf * a0)
        f1 = wk[fh + 1] * (1.0 + sf * a1)
        f2 = wk[fh + 2] * (1.0 + sf * a2)
        f3 = wk[fh + 3] * (1.0 + sf * a3)
    else:
        u = veh[V_HOVER] * (1.0 + sf * a0)
        if mode == ACT_WRENCH:
            st = lg[PL_STAU]
            ta = base + PB_TAUTH
            t0, t1, t2 = st * a1 * wk[ta], st * a2 * wk[ta + 1], st * a3 * wk[ta + 2]
        else:
            # The rate loop: tau = J (K_w (w_cmd - w)) + w x (J w), J the nominal inertia, limited to +-tau_auth.
            w0, w1, w2 = m[S_W], m[S_W + 1], m[S_W + 2]
            c0 = lg[PL_RGAIN] * (lg[PL_RMAX] * a1 - w0)
            c1 = lg[PL_RGAIN + 1] * (lg[PL_RMAX + 1] * a2 - w1)
            c2 = lg[PL_RGAIN + 2] * (lg[PL_RMAX + 2] * a3 - w2)
            J = veh[V_I : V_I + 9]
            jw0 = w0 * J[0] + w1 * J[1] + w2 * J[2]
            jw1 = w0 * J[3] + w1 * J[4] + w2 * J[5]
            jw2 = w0 * J[6] + w1 * J[7] + w2 * J[8]
            t0 = (c0 * J[0] + c1 * J[1] + c2 * J[2]) + (w1 * jw2 - w2 * jw1)
            t1 = (c0 * J[3] + c1 * J[4] + c2 * J[5]) + (w2 * jw0 - w0 * jw2)
            t2 = (c0 * J[6] + c1 * J[7] + c2 * J[8]) + (w0 * jw1 - w1 * jw0)
            ta = base + PB_TAUTH  # the rate loop's torque within the hover authority, per axis
            t0, t1, t2 = (
                _clip(t0, -wk[ta], wk[ta]),
                _clip(t1, -wk[ta + 1], wk[ta + 1]),
                _clip(t2, -wk[ta + 2], wk[ta + 2]),
            )
        bi = V_BINV
        f0 = veh[bi] * u + veh[bi + 1] * t0 + veh[bi + 2] * t1 + veh[bi + 3] * t2
        f1 = veh[bi + 4] * u + veh[bi + 5] * t0 + veh[bi + 6] * t1 + veh[bi + 7] * t2
        f2 = veh[bi + 8] * u + veh[bi + 9] * t0 + veh[bi + 10] * t1 + veh[bi + 11] * t2
        f3 = veh[bi + 12] * u + veh[bi + 13] * t0 + veh[bi + 14] * t1 + veh[bi + 15] * t2
    lo, hi = base + PB_LO, base + PB_HI
    out[O_F] = _clip(f0, wk[lo], wk[hi])
    out[O_F + 1] = _clip(f1, wk[lo + 1], wk[hi + 1])
    out[O_F + 2] = _clip(f2, wk[lo + 2], wk[hi + 2])
    out[O_F + 3] = _clip(f3, wk[lo + 3], wk[hi + 3])
    # The wrench of the forces flown, B f (logged).
    u_out = 0.0
    for row in range(4):
        b = V_B + 4 * row
        v = veh[b] * out[O_F] + veh[b + 1] * out[O_F + 1] + veh[b + 2] * out[O_F + 2] + veh[b + 3] * out[O_F + 3]
        if row == 0:
            u_out = v
        else:
            out[O_TAU + row - 1] = v
    return u_out


@kernel
def _clip1(x):
    """np.clip(x, -1, 1) (NaN stays NaN)."""
    if x < -1.0:
        return -1.0
    if x > 1.0:
        return 1.0
    return x


@kernel
def _clip(x, lo, hi):
    """np.clip(x, lo, hi)."""
    if x < lo:
        return lo
    if x > hi:
        return hi
    return x


# ---- packing (Python) ----------------------------------------------------------------------------------


def block_size(controller) -> int:
    """Numbers of the policy block of a :class:`quadfl.control.policy.PolicyController` with a program."""
    prog = controller.program
    return PB_SCR + 2 * prog.width + prog.code.shape[0]


def law_constants(controller) -> np.ndarray:
    """The law's constants (LGAINS_SIZE numbers, :data:`PL_BLOCK` ...) of a PolicyController."""
    from quadfl.control.contract import ACTIONS

    c = controller.contract
    v = np.zeros(LGAINS_SIZE)
    v[PL_BLOCK] = block_size(controller)
    v[PL_MODE] = ACTIONS.index(c.action)
    v[PL_ATT] = 0.0 if c.attitude == "rotation" else 1.0
    v[PL_SF] = c.scaling.thrust_scale
    v[PL_RMAX : PL_RMAX + 3] = c.scaling.rate_max
    v[PL_RGAIN : PL_RGAIN + 3] = c.scaling.rate_gain
    v[PL_STAU] = c.scaling.torque_scale
    v[PL_PROG] = PB_SCR + 2 * controller.program.width
    return v


def init_block(controller, wk: np.ndarray) -> None:
    """Write the policy block (previous action zero, the action map's constants, the program) at the
    end of a run's work vector ``wk`` (1-D, or (N, ...) for every row)."""
    amap = controller.action_map
    size = block_size(controller)
    blk = np.zeros(size)
    blk[PB_LO : PB_LO + 4] = amap.lo
    blk[PB_HI : PB_HI + 4] = amap.hi
    blk[PB_FH : PB_FH + 4] = amap.hover_forces
    blk[PB_TAUTH : PB_TAUTH + 3] = amap.torque_authority
    start = PB_SCR + 2 * controller.program.width
    blk[start:] = controller.program.code
    wk[..., wk.shape[-1] - size :] = blk
