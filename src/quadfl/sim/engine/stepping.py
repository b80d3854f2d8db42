"""The closed loop's stages on either side of the controller, and the stepping kernels that put a
command from outside between them.

One step k of the closed loop is one ordered list of stages: reference (row k of the reference
table), the check of the step into k and the read-out, estimator, delay line and measurement (the
**observe** half: :func:`mujoco_observe`, :func:`analytic_observe`), the controller, then allocation
and limits with the wind, the log row and the plant's inputs (the **apply** half:
:func:`mujoco_apply`, :func:`analytic_apply`), and the plant (``mj_step``, :func:`analytic_advance`).
The compiled run (:mod:`quadfl.sim.engine.steps`) puts the law
(:func:`quadfl.sim.engine.stages.control`) between the halves; a program that steps the plant itself
(:class:`quadfl.sim.run.simulator.Simulator`, :class:`~quadfl.sim.run.simulator.BatchSimulator`)
brings its own command, which :func:`take_command` (:data:`CMD_SIZE`: f_1..f_4 [N], tau_B (3) [N m],
u [N], u' [N/s]) puts where the law would have written it (:func:`mujoco_act`, :func:`analytic_period`).

Both run the same stage functions in the same order, so a plant stepped with a controller's
commands from outside equals the compiled closed loop flown by that controller bit for bit.
"""

from __future__ import annotations

import math

from quadfl.sim.engine.compiling import kernel
from quadfl.sim.engine.layout import (
    C_CHECKCMD,
    C_COM,
    C_EST,
    C_EVERY,
    C_PVEH,
    C_SPEED,
    C_VEH,
    C_WARN,
    C_WIND,
    NONFINITE_CMD,
    NONFINITE_STATE,
    O_F,
    O_TAU,
    OK,
    STATE_SIZE,
    V_B,
    V_M,
    VEH_SIZE,
    W_AIR,
    W_FAPP,
    W_FW,
    W_LU,
    W_LUD,
    W_OUT,
    W_STOP,
    W_TRUE,
    W_X,
    W_YAW,
)
from quadfl.sim.engine.plant import analytic_plant_step, effects_plant_step, sense
from quadfl.sim.engine.readout import complete_state, readout_mujoco
from quadfl.sim.engine.record import finite_within, mujoco_check, record
from quadfl.sim.engine.stages import actuate, measure, mujoco_inputs

CMD_SIZE = 10
"""A command row: rotor forces f_1..f_4 [N], tau_B (3) [N m], thrust u [N], thrust rate u' [N/s] (NaN if none),
and 1.0 where only the forces are given: u and tau_B are then eq. (1) of the controller model's mixer
(cfg[C_VEH + V_B], summed in the order of :class:`quadfl.sim.run.simulator.Simulator`'s commands), u' NaN."""


@kernel
def observe(k, s, act, cfg, wk, noise, gust, meas):
    """The estimator (where C_EST: it reads the true state ``s``, the rotor state ``act`` and the
    wind, :func:`quadfl.sim.engine.plant.sense`, and the rest reads its estimate), then the delay
    line and, at a control step, the measured state into ``meas``
    (:func:`quadfl.sim.engine.stages.measure`)."""
    if cfg[C_EST] != 0.0:
        e = sense(k, s, act, cfg, wk, gust)
        s = wk[e : e + STATE_SIZE]
    measure(k, s, cfg, wk, noise, meas)


@kernel
def take_command(k, cmd, cfg, wk):
    """At a control step, the command row ``cmd`` (CMD_SIZE) into the work vector (what the law would
    have written: W_OUT, the logged thrust and thrust rate), then its finiteness check."""
    if k % int(cfg[C_EVERY]) != 0:
        return OK
    for i in range(4):
        wk[W_OUT + O_F + i] = cmd[i]
    if cmd[9] != 0.0:  # the forces only: (u, tau_B) = B f (eq. 1)
        b = C_VEH + V_B
        f0, f1, f2, f3 = cmd[0], cmd[1], cmd[2], cmd[3]
        for r in range(1, 4):
            o = b + 4 * r
            wk[W_OUT + O_TAU + r - 1] = cfg[o] * f0 + cfg[o + 1] * f1 + cfg[o + 2] * f2 + cfg[o + 3] * f3
        wk[W_LU] = cfg[b] * f0 + cfg[b + 1] * f1 + cfg[b + 2] * f2 + cfg[b + 3] * f3
        wk[W_LUD] = math.nan
    else:
        for i in range(3):
            wk[W_OUT + O_TAU + i] = cmd[4 + i]
        wk[W_LU], wk[W_LUD] = cmd[7], cmd[8]
    if cfg[C_CHECKCMD] != 0.0:
        for i in range(4):
            if not math.isfinite(cmd[i]):
                return NONFINITE_CMD
    return OK


@kernel
def mujoco_observe(k, qpos, qvel, act, warn, cfg, wk, noise, gust, meas):
    """Observe step k of a MuJoCo vehicle (the check of the step into k first). Returns an exit code."""
    if k > 0:
        code = mujoco_check(qpos, qvel, warn, cfg[C_WARN] != 0.0)
        if code != OK:
            return code
    s = wk[W_TRUE : W_TRUE + STATE_SIZE]
    wk[W_YAW] = readout_mujoco(qpos, qvel, cfg[C_PVEH : C_PVEH + VEH_SIZE], cfg[C_COM] != 0.0, wk[W_YAW], s)
    observe(k, s, act, cfg, wk, noise, gust, meas)
    return OK


@kernel
def mujoco_apply(k, ctrl, act, xfrc, air, cfg, wk, ref, gust, row):
    """The stages after the controller at step k on a MuJoCo vehicle (the command in wk[W_OUT]):
    allocation and limits with the wind (:func:`~quadfl.sim.engine.stages.actuate`), the log row
    (:func:`~quadfl.sim.engine.record.record`) and MuJoCo's inputs ``ctrl`` (forces, or rotor-speed
    commands sqrt(f / k_eta)), ``xfrc`` and ``air`` (:func:`~quadfl.sim.engine.stages.mujoco_inputs`)."""
    s = wk[W_TRUE : W_TRUE + STATE_SIZE]
    actuate(k, s, cfg, wk, gust, act)
    record(k, s, cfg, wk, ref, act, row)
    mujoco_inputs(cfg, wk, ctrl, xfrc, air)


@kernel
def mujoco_act(k, cmd, ctrl, act, xfrc, air, cfg, wk, ref, gust, row):
    """Act at step k on a MuJoCo vehicle: the command (:func:`take_command`), then
    :func:`mujoco_apply`. Returns an exit code."""
    code = take_command(k, cmd, cfg, wk)
    if code != OK:
        return code
    mujoco_apply(k, ctrl, act, xfrc, air, cfg, wk, ref, gust, row)
    return OK


@kernel
def mujoco_between(k, qpos, qvel, warn, cmd, ctrl, act, xfrc, air, cfg, wk, ref, noise, gust, row):
    """A physics step inside a control period (not a control step): observe, then act (the command
    held). Returns an exit code."""
    code = mujoco_observe(k, qpos, qvel, act, warn, cfg, wk, noise, gust, wk[W_TRUE : W_TRUE + STATE_SIZE])
    if code != OK:
        return code
    return mujoco_act(k, cmd, ctrl, act, xfrc, air, cfg, wk, ref, gust, row)


@kernel
def analytic_observe(k, cfg, wk, noise, gust, meas):
    """Observe step k of the analytic plant (z = wk[W_X:]): the divergence check, the true state, the
    delay line, the measured state. Returns an exit code."""
    z = wk[W_X : W_X + 16]
    if k > 0 and not finite_within(z[:12]):
        return NONFINITE_STATE
    s = wk[W_TRUE : W_TRUE + STATE_SIZE]
    for i in range(12):
        s[i] = z[i]
    complete_state(s)
    observe(k, s, z[12:16:1], cfg, wk, noise, gust, meas)  # typed any-layout, as MuJoCo's act (kernels.ENTRY_POINTS)
    return OK


@kernel
def analytic_apply(k, cfg, wk, ref, gust, row):
    """The stages after the controller at step k on the analytic plant (z = wk[W_X:], its rotor state
    z[12:16]): allocation and limits with the wind, and the log row."""
    s = wk[W_TRUE : W_TRUE + STATE_SIZE]
    act = wk[W_X + 12 : W_X + 16 : 1]  # typed any-layout, as MuJoCo's act (kernels.ENTRY_POINTS)
    actuate(k, s, cfg, wk, gust, act)
    record(k, s, cfg, wk, ref, act, row)


@kernel
def analytic_advance(cfg, wk, scratch):
    """The analytic plant over one step dt: RK4 of z = wk[W_X:] (16: the state and the rotor forces,
    or with rotor speeds (C_SPEED) the rotor speeds omega [rad/s] and the effects' wrench) under the
    applied forces wk[W_FAPP] and the wind's force wk[W_FW]."""
    z = wk[W_X : W_X + 16]
    fext = scratch[84:87]
    if cfg[C_SPEED] != 0.0:
        for i in range(3):
            fext[i] = wk[W_FW + i] if cfg[C_WIND] != 0.0 else 0.0
        effects_plant_step(z, wk[W_FAPP : W_FAPP + 4], wk[W_AIR : W_AIR + 3], fext, cfg, scratch)
    else:
        m_plant = cfg[C_PVEH + V_M]
        for i in range(3):
            fext[i] = wk[W_FW + i] / m_plant if cfg[C_WIND] != 0.0 else 0.0
        analytic_plant_step(z, wk[W_FAPP : W_FAPP + 4], fext, cfg, scratch)


@kernel
def analytic_period(k0, n, cmd, cfg, wk, ref, noise, gust, log, full, scratch, meas):
    """One control period of the analytic plant from control step k0 (already observed): for each
    physics step k, act (the command held: :func:`take_command`, :func:`analytic_apply` into row k
    of ``log``), then :func:`analytic_advance`; stop at the next control step (observed into ``meas``)
    or after recording row n (``full`` False: every row into log[0], a run that keeps no log).
    Returns an exit code; wk[W_STOP] is the step reached (n + 1 after the last row)."""
    every = int(cfg[C_EVERY])
    k = k0
    while True:
        if k > k0:
            code = analytic_observe(k, cfg, wk, noise, gust, meas)
            if code != OK:
                wk[W_STOP] = k
                return code
            if k % every == 0:
                wk[W_STOP] = k
                return OK
        code = take_command(k, cmd, cfg, wk)
        if code != OK:
            wk[W_STOP] = k
            return code
        analytic_apply(k, cfg, wk, ref, gust, log[k] if full else log[0])
        if k == n:
            wk[W_STOP] = k + 1
            return OK
        analytic_advance(cfg, wk, scratch)
        k += 1


# ---- N vehicles ----------------------------------------------------------------------------------


@kernel
def batch_observe(ks, qpos, qvel, act, warn, cfg, wk, noise, gust, meas, alive, codes):
    """:func:`mujoco_observe` of every live lane i at its own step ks[i] (``noise`` (rows, N, 12)
    step-major); a lane that fails is marked (alive False, its code). Returns the number that failed."""
    failed = 0
    for i in range(qpos.shape[0]):
        if not alive[i]:
            continue
        code = mujoco_observe(ks[i], qpos[i], qvel[i], act[i], warn[i], cfg[i], wk[i], noise[:, i], gust[:, i], meas[i])
        if code != OK:
            alive[i] = False
            codes[i] = code
            failed += 1
    return failed


@kernel
def batch_act(ks, cmd, ctrl, act, xfrc, body, air, cfg, wk, ref, gust, log, full, alive, codes):
    """:func:`mujoco_act` of every live lane at its step ks[i] with its command row cmd[i] (``log``
    (N, rows, NCOL): row ks[i] when ``full``, else row 0); a failed lane is marked and its ctrl
    zeroed. Returns the number that failed."""
    failed = 0
    for i in range(ctrl.shape[0]):
        if not alive[i]:
            continue
        k = ks[i]
        row = log[i, k] if full else log[i, 0]
        code = mujoco_act(k, cmd[i], ctrl[i], act[i], xfrc[i, body], air[i], cfg[i], wk[i], ref, gust[:, i], row)
        if code != OK:
            alive[i] = False
            codes[i] = code
            for j in range(ctrl.shape[1]):
                ctrl[i, j] = 0.0
            failed += 1
    return failed


@kernel
def batch_analytic_period(ks, n, cmd, cfg, wk, ref, noise, gust, log, full, scratch, meas, alive, codes):
    """:func:`analytic_period` of every live lane from its step ks[i] (advanced to the step reached);
    a lane that fails is marked. ``full`` False: every lane records into its row 0 only. Returns the
    number that failed."""
    failed = 0
    for i in range(cmd.shape[0]):
        if not alive[i]:
            continue
        code = analytic_period(
            ks[i], n, cmd[i], cfg[i], wk[i], ref, noise[:, i], gust[:, i], log[i], full, scratch, meas[i]
        )
        ks[i] = int(wk[i, W_STOP])
        if code != OK:
            alive[i] = False
            codes[i] = code
            failed += 1
    return failed
