"""The compiled closed loop: one ordered list of stages a step, for one vehicle
(:func:`mujoco_vehicle_step`), a single run's loop (:func:`mujoco_run` on MuJoCo, ``mj_step``
called from the compiled loop; :func:`analytic_held_run` on the analytic plant) and a batch
(:func:`batch_step`: the same per-vehicle step for each live simulation, so every simulation equals
its single run bit for bit).

A step k is: the check of the step into k and the read-out, estimator, delay line and measurement
(:func:`quadfl.sim.engine.stepping.mujoco_observe`), the controller
(:func:`quadfl.sim.engine.stages.control`, the law on the measured state), allocation and limits
with the wind, the log row and the plant's inputs (:func:`quadfl.sim.engine.stepping.mujoco_apply`),
then the plant. :class:`quadfl.sim.run.simulator.Simulator` runs the same stages with a command from
outside in the controller's place.
"""

from __future__ import annotations

import ctypes

from quadfl.sim.engine.compiling import kernel
from quadfl.sim.engine.layout import (
    OK,
    S_TRIG,
    STATE_SIZE,
    W_MEAS,
    W_STOP,
    W_TRUE,
)
from quadfl.sim.engine.record import accumulate
from quadfl.sim.engine.stages import control
from quadfl.sim.engine.stepping import analytic_advance, analytic_apply, analytic_observe, mujoco_apply, mujoco_observe

_PLANT_STEP = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p)


def plant_step(fn, model, data):
    """``mj_step(model, data)``: ``fn`` is the address of MuJoCo's C ``mj_step``, ``model`` and ``data``
    those of an ``mjModel`` and its ``mjData`` (``MjModel._address``). Plain Python calls it through
    ctypes; the compiled kernels call the address directly (:func:`compiled_plant_step`, which
    :func:`quadfl.sim.engine.kernels.jit` binds here)."""
    _PLANT_STEP(fn)(model, data)


def compiled_plant_step():
    """:func:`plant_step` for numba: an intrinsic that calls the C function at address ``fn`` with the
    two pointers (no Python, no GIL hand-over, nothing allocated)."""
    from llvmlite import ir  # type: ignore[import-untyped]
    from numba import types
    from numba.extending import intrinsic

    def typing(typingctx, fn, model, data):
        def codegen(context, builder, signature, args):
            ptr = ir.IntType(8).as_pointer()
            fnty = ir.FunctionType(ir.VoidType(), [ptr, ptr])
            callee = builder.inttoptr(args[0], fnty.as_pointer())
            builder.call(callee, [builder.inttoptr(args[1], ptr), builder.inttoptr(args[2], ptr)])
            return context.get_dummy_value()

        return types.void(types.int64, types.int64, types.int64), codegen

    return intrinsic(typing)


@kernel
def mujoco_vehicle_step(k, qpos, qvel, ctrl, act, xfrc, air, warn, cfg, wk, ref, noise, gust, row):
    """Everything between two mj_step calls for one vehicle, stage by stage: observe (the check of
    the step into k, the read-out, the estimator, the delay line, the measured state into wk[W_MEAS]),
    the controller (the law at a control step), then allocation and limits, wind, the log ``row`` and
    the writes to ``ctrl`` (and ``xfrc`` (6,), the body's applied force; ``air`` (3,), the wind
    velocity the aerodynamics' callback reads from userdata, or empty). Returns an exit code (OK = 0)."""
    meas = wk[W_MEAS : W_MEAS + STATE_SIZE]  # what the law reads (and a failure's message)
    code = mujoco_observe(k, qpos, qvel, act, warn, cfg, wk, noise, gust, meas)
    if code != OK:
        return code
    code = control(k, meas, cfg, wk, ref)
    if code != OK:
        return code
    mujoco_apply(k, ctrl, act, xfrc, air, cfg, wk, ref, gust, row)
    return OK


@kernel
def mujoco_run_step(k, qpos, qvel, ctrl, act, xfrc, air, warn, cfg, wk, ref, noise, gust, log):
    """A single run's step k (:func:`mujoco_vehicle_step` into row k of ``log``)."""
    return mujoco_vehicle_step(k, qpos, qvel, ctrl, act, xfrc, air, warn, cfg, wk, ref, noise, gust, log[k])


@kernel
def mujoco_run(k0, k1, n, fn, model, data, qpos, qvel, ctrl, act, xfrc, air, warn, cfg, wk, ref, noise, gust, log):
    """Steps k0 .. k1 - 1 of a single run on MuJoCo: :func:`mujoco_run_step`, then ``mj_step`` (at C
    address ``fn`` on the ``mjModel`` and ``mjData`` at addresses ``model`` and ``data``, whose
    arrays ``qpos`` ... ``warn`` are), up to row n. Returns the exit code; wk[W_STOP] is the step
    where the run stopped (k1 if it went on, n + 1 after the last row)."""
    for k in range(k0, k1):
        code = mujoco_run_step(k, qpos, qvel, ctrl, act, xfrc, air, warn, cfg, wk, ref, noise, gust, log)
        if code != OK:
            wk[W_STOP] = k
            return code
        if k == n:
            wk[W_STOP] = k + 1
            return OK
        plant_step(fn, model, data)
    wk[W_STOP] = k1
    return OK


@kernel
def analytic_held_run(k0, k1, n, cfg, wk, ref, noise, gust, log, scratch):
    """Steps k0 .. k1 - 1 of the sampled-and-held loop on the analytic plant (z = wk[W_X:], 16: the
    state and the rotor forces, or with rotor speeds (C_SPEED) the rotor speeds omega [rad/s]), stage
    by stage as :func:`mujoco_vehicle_step`: observe, the controller, allocation and limits with the
    wind and the log row k, then RK4 over dt (:func:`quadfl.sim.engine.stepping.analytic_advance`).

    Returns the exit code; wk[W_STOP] is the step where the run stopped (k1 if it went on)."""
    meas = wk[W_MEAS : W_MEAS + STATE_SIZE]
    for k in range(k0, k1):
        code = analytic_observe(k, cfg, wk, noise, gust, meas)
        if code == OK:
            code = control(k, meas, cfg, wk, ref)
        if code != OK:
            wk[W_STOP] = k
            return code
        analytic_apply(k, cfg, wk, ref, gust, log[k])
        if k == n:
            break
        analytic_advance(cfg, wk, scratch)
    wk[W_STOP] = k1
    return OK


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
