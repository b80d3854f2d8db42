"""MuJoCo step kernels: everything between two ``mj_step`` calls, for one vehicle
(:func:`mujoco_vehicle_step`), a single run (:func:`mujoco_run_step`) and a batch (:func:`batch_step`:
the same per-vehicle kernel for each live simulation, so every simulation equals its single run bit
for bit).
"""

from __future__ import annotations

from quadfl.sim.engine.compiling import kernel
from quadfl.sim.engine.layout import (
    C_COM,
    C_EST,
    C_PVEH,
    C_WARN,
    OK,
    S_TRIG,
    STATE_SIZE,
    VEH_SIZE,
    W_TRUE,
    W_YAW,
)
from quadfl.sim.engine.plant import sense
from quadfl.sim.engine.readout import readout_mujoco
from quadfl.sim.engine.record import accumulate, mujoco_check, record
from quadfl.sim.engine.stages import actuate, delayed_control, mujoco_inputs


@kernel
def mujoco_vehicle_step(k, qpos, qvel, ctrl, act, xfrc, air, warn, cfg, wk, ref, noise, gust, row):
    """Everything between two mj_step calls for one vehicle: the check of the step into k, the
    read-out, the controller, limits and wind, the write to ``ctrl`` (and ``xfrc`` (6,), the body's
    applied force; ``air`` (3,), the wind velocity the aerodynamics' callback reads from userdata, or
    empty) and the log row. Returns an exit code (OK = 0)."""
    if k > 0:
        code = mujoco_check(qpos, qvel, warn, cfg[C_WARN] != 0.0)
        if code != OK:
            return code
    s = wk[W_TRUE : W_TRUE + STATE_SIZE]
    wk[W_YAW] = readout_mujoco(qpos, qvel, cfg[C_PVEH : C_PVEH + VEH_SIZE], cfg[C_COM] != 0.0, wk[W_YAW], s)
    if cfg[C_EST] != 0.0:  # the law reads the estimator's estimate
        o = sense(k, s, act, cfg, wk, gust)
        code = delayed_control(k, wk[o : o + STATE_SIZE], cfg, wk, ref, noise)
    else:
        code = delayed_control(k, s, cfg, wk, ref, noise)
    if code != OK:
        return code
    actuate(k, s, cfg, wk, gust, act)
    record(k, s, cfg, wk, ref, act, row)
    mujoco_inputs(cfg, wk, ctrl, xfrc, air)
    return OK


@kernel
def mujoco_run_step(k, qpos, qvel, ctrl, act, xfrc, air, warn, cfg, wk, ref, noise, gust, log):
    """A single run's step k (the Python loop calls this, then mj_step): row k of ``log``."""
    return mujoco_vehicle_step(k, qpos, qvel, ctrl, act, xfrc, air, warn, cfg, wk, ref, noise, gust, log[k])


@kernel
def batch_step(
    k,
    steps,
    qpos,
    qvel,
    ctrl,
    act,
    xfrc,
    body,
    air,
    warn,
    cfg,
    wk,
    ref,
    noise,
    gust,
    log,
    full,
    acc,
    env,
    env_every,
    alive,
    codes,
    rows,
):
    """Step k of every live simulation of a batch (one :func:`mujoco_vehicle_step` each), then its
    metrics (``air`` (N, 3): each simulation's wind for the aerodynamics' callback, or (N, 0)).
    A simulation that fails is marked (alive False, its code and rows = k) and its ctrl
    zeroed. ``noise`` (rows, N, 12) and ``gust`` (rows, N, 3) are step-major (quadfl.sim.engine.NoiseBlocks):
    simulation i's stream is ``noise[:, i]``. Returns the number that failed at this step."""
    failed = 0
    for i in range(qpos.shape[0]):
        if not alive[i]:
            continue
        row = log[i, k] if full else log[i, 0]
        code = mujoco_vehicle_step(
            k,
            qpos[i],
            qvel[i],
            ctrl[i],
            act[i],
            xfrc[i, body],
            air[i],
            warn[i],
            cfg[i],
            wk[i],
            ref,
            noise[:, i],
            gust[:, i],
            row,
        )
        if code != OK:
            alive[i] = False
            codes[i] = code
            rows[i] = k
            for j in range(ctrl.shape[1]):
                ctrl[i, j] = 0.0
            failed += 1
            continue
        accumulate(k, steps, row, acc[i], env[i], env_every, wk[i, W_TRUE + S_TRIG : W_TRUE + S_TRIG + 6])
    return failed
