"""Stage kernels of one closed-loop step: the delay line and measurement (:func:`measure`: latency,
measurement noise), the controller (:func:`control`: the lost-track check, the law, the command
check), the allocation and limits with the wind (:func:`actuate`: rotor limits, wind and gusts, rotor
lag) and MuJoCo's inputs (:func:`mujoco_inputs`), as :mod:`quadfl.scenario.realism` and
:mod:`quadfl.sim.run.simulate`'s held loop run them. The loops that put them in order are
:mod:`quadfl.sim.engine.steps` (the law as the controller) and :mod:`quadfl.sim.engine.stepping`
(a command from outside).
"""

from __future__ import annotations

import math

from quadfl.sim.engine.compiling import kernel
from quadfl.sim.engine.laws import SE3_OK, fl_advance, fl_law, pid_law, se3_law
from quadfl.sim.engine.layout import (
    C_CDT,
    C_CHECKCMD,
    C_DELAY,
    C_DRAG,
    C_EVERY,
    C_FMAX,
    C_FMIN,
    C_GA,
    C_GAINS,
    C_GB,
    C_GSIG,
    C_KETA,
    C_LAW,
    C_LGAINS,
    C_LIM,
    C_LOST,
    C_NOISE,
    C_NSTD,
    C_PVEH,
    C_SPEED,
    C_VEH,
    C_WIND,
    C_WVEL,
    GAINS_SIZE,
    LAW_PAPER,
    LAW_PID,
    LAW_SE3,
    LAW_SMALL_ANGLE,
    LGAINS_SIZE,
    LOST_TRACK,
    NONFINITE_CMD,
    O_F,
    O_VU,
    OK,
    OUT_SIZE,
    S_P,
    S_V,
    SINGULAR,
    STATE_SIZE,
    V_HI,
    V_LO,
    VEH_SIZE,
    W_AIR,
    W_ERR,
    W_EXT,
    W_FAPP,
    W_FW,
    W_GUST,
    W_INT,
    W_LU,
    W_LUD,
    W_OUT,
    W_RING,
    W_SAT,
    W_WHY,
)
from quadfl.sim.engine.policy_law import LAW_POLICY, policy_law
from quadfl.sim.engine.readout import fill_trig


@kernel
def delay_slot(k, s, cfg, wk):
    """Where the state the law reads at step k starts in ``wk``: -1 for ``s`` itself, or with latency
    (C_DELAY = d steps) the slot of step max(k - d, 0) in a ring buffer at wk[W_RING:], which this
    call also stores ``s`` in (quadfl.sim.run.loop.run_held's delay line: slot k mod (d + 1);
    min(d, n) + 1 slots suffice, as a run of n steps with d > n reads only step 0's)."""
    d = int(cfg[C_DELAY])
    if d <= 0:
        return -1
    start = W_RING + (k % (d + 1)) * STATE_SIZE
    for i in range(STATE_SIZE):
        wk[start + i] = s[i]
    return W_RING + ((k - d) % (d + 1) if k >= d else 0) * STATE_SIZE


@kernel
def measure(k, s, cfg, wk, noise, meas):
    """The delay line and the measurement at step k: ``s`` (the true state, or the estimator's
    estimate) into the latency's ring buffer (:func:`delay_slot`), and at a control step the state
    the controller reads into ``meas`` (STATE_SIZE): the state of the latency ago plus std * xi of
    the pre-drawn ``noise`` row k // every (C_NSTD: position, velocity, attitude, attitude rate; the
    trigonometry of the noisy angles recomputed)."""
    o = delay_slot(k, s, cfg, wk)
    every = int(cfg[C_EVERY])
    if k % every != 0:
        return
    src = s if o < 0 else wk[o : o + STATE_SIZE]
    for i in range(STATE_SIZE):
        meas[i] = src[i]
    if cfg[C_NOISE] != 0.0:
        xi = noise[(k // every) % noise.shape[0]]
        for f in range(4):
            sd = cfg[C_NSTD + f]
            for i in range(3):
                meas[3 * f + i] = src[3 * f + i] + sd * xi[3 * f + i]
        fill_trig(meas)


@kernel
def control(k, m, cfg, wk, ref):
    """The controller stage at step k: at a control step (every C_EVERY steps) :func:`control_law`
    on the measured state ``m`` (the observation stage's: the state of the latency ago, or the
    estimator's estimate, plus the pre-drawn measurement noise); between control steps the command
    of the last one is held. Returns an exit code."""
    if k % int(cfg[C_EVERY]) != 0:
        return OK
    return control_law(k, m, cfg, wk, ref)


@kernel
def control_law(k, m, cfg, wk, ref):
    """The law at a control step on the measured state ``m``: the lost-track check, the law (C_LAW:
    the paper's, exact or small-angle, SE(3), PID or a policy) into wk[W_OUT], the non-finite command
    check, the logged thrust and thrust rate into wk[W_LU], wk[W_LUD], and the law's state over
    control_dt (the paper's extension, the PID's integral). Returns an exit code."""
    r = ref[k]
    lim = cfg[C_LOST]
    if lim > 0.0:
        e0, e1, e2 = m[S_P] - r[0], m[S_P + 1] - r[1], m[S_P + 2] - r[2]
        err = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        if not err <= lim:
            wk[W_ERR] = err
            return LOST_TRACK
    out = wk[W_OUT : W_OUT + OUT_SIZE]
    veh = cfg[C_VEH : C_VEH + VEH_SIZE]
    law = cfg[C_LAW]
    if law == LAW_SE3:
        why, u, u_dot, nF = se3_law(m, r, cfg[C_LGAINS : C_LGAINS + LGAINS_SIZE], veh, out)
        if why != SE3_OK:
            wk[W_WHY], wk[W_ERR] = why, nF
            return SINGULAR
    elif law == LAW_PID:
        singular, u = pid_law(m, r, cfg[C_LGAINS : C_LGAINS + LGAINS_SIZE], veh, wk[W_INT : W_INT + 3], cfg[C_CDT], out)
        if singular:
            return SINGULAR
        u_dot = math.nan  # the PID has no thrust rate (Command's default)
    elif law == LAW_POLICY:  # a learned MLP policy (quadfl.sim.engine.policy_law)
        u, u_dot = policy_law(m, r, cfg, wk, out), math.nan
    else:
        ext = wk[W_EXT : W_EXT + 2]
        if fl_law(m, ext[0], ext[1], r, cfg[C_GAINS : C_GAINS + GAINS_SIZE], veh, law == LAW_SMALL_ANGLE, out):
            return SINGULAR
        u, u_dot = ext[0], ext[1]
    if cfg[C_CHECKCMD] != 0.0:
        for i in range(4):
            if not math.isfinite(out[O_F + i]):
                return NONFINITE_CMD
    wk[W_LU], wk[W_LUD] = u, u_dot
    if law == LAW_PAPER or law == LAW_SMALL_ANGLE:
        fl_advance(wk[W_EXT : W_EXT + 2], cfg[C_CDT], out[O_VU])
    return OK


@kernel
def actuate(k, s, cfg, wk, gust, act):
    """Rotor limits (clip, saturation flag; with rotor speeds also the rotors' thrust range), wind
    force (drag against wind plus gust, the gust advanced from the pre-drawn ``gust`` stream; the
    wind itself to wk[W_AIR]), the applied forces (the rotor state ``act`` with lag, else the clipped
    command). Results in wk[W_FAPP], wk[W_FW], wk[W_SAT]."""
    pv = C_PVEH
    sat = False
    for i in range(4):
        f = wk[W_OUT + O_F + i]
        if cfg[C_LIM] != 0.0:
            lo, hi = cfg[pv + V_LO + i], cfg[pv + V_HI + i]
            c = f
            if c < lo:
                c = lo
            if c > hi:
                c = hi
            if c != f:
                sat = True
            f = c
        if cfg[C_SPEED] != 0.0:  # the rotors' thrust range k_eta (omega_min, omega_max)^2
            c = f
            if c < cfg[C_FMIN]:
                c = cfg[C_FMIN]
            if c > cfg[C_FMAX]:
                c = cfg[C_FMAX]
            if c != f:
                sat = True
            f = c
        wk[W_FAPP + i] = f
    wk[W_SAT] = 1.0 if sat else 0.0
    if cfg[C_WIND] != 0.0:
        wind_now(k, s, cfg, wk, gust)
        xi = gust[(k + 1) % gust.shape[0]]
        a, b = cfg[C_GA], cfg[C_GB]
        for i in range(3):
            wk[W_GUST + i] = a * wk[W_GUST + i] + b * xi[i]


@kernel
def wind_now(k, s, cfg, wk, gust):
    """The wind of step k (where C_WIND): the gust (started stationary at k = 0, g_0 = sigma xi_0),
    the air's velocity wind + gust into wk[W_AIR] and the drag on the true state ``s`` into wk[W_FW]
    (what :func:`actuate` applies, and what the estimator's accelerometer feels before it)."""
    if k == 0:
        sig = cfg[C_GSIG]
        for i in range(3):
            wk[W_GUST + i] = sig * gust[0, i]
    # Quadratic drag F = -drag |v - w| (v - w) (realism.drag_force).
    x = s[S_V] - (cfg[C_WVEL] + wk[W_GUST])
    y = s[S_V + 1] - (cfg[C_WVEL + 1] + wk[W_GUST + 1])
    z = s[S_V + 2] - (cfg[C_WVEL + 2] + wk[W_GUST + 2])
    for i in range(3):  # the air's velocity at step k (quadfl.sim.run.effects: wind0 + gust)
        wk[W_AIR + i] = cfg[C_WVEL + i] + wk[W_GUST + i]
    kd = -cfg[C_DRAG] * math.sqrt(x * x + y * y + z * z)
    wk[W_FW], wk[W_FW + 1], wk[W_FW + 2] = kd * x, kd * y, kd * z


@kernel
def mujoco_inputs(cfg, wk, ctrl, xfrc, air):
    """What MuJoCo's step reads from a control step's stages: ``ctrl`` the applied forces, or the rotor
    speed command sqrt(f / k_eta) on a rotor-speed plant (:func:`quadfl.model.rotor.commanded_rotor_speeds`);
    with wind, the body's external force ``xfrc`` [N, world] and the air velocity ``air`` [m/s, world]
    the passive callback reads (where the model has one)."""
    if cfg[C_SPEED] != 0.0:
        for i in range(4):
            ctrl[i] = math.sqrt(wk[W_FAPP + i] / cfg[C_KETA])
    else:
        for i in range(4):
            ctrl[i] = wk[W_FAPP + i]
    if cfg[C_WIND] != 0.0:
        xfrc[0], xfrc[1], xfrc[2] = wk[W_FW], wk[W_FW + 1], wk[W_FW + 2]
        if air.shape[0] >= 3:
            air[0], air[1], air[2] = wk[W_AIR], wk[W_AIR + 1], wk[W_AIR + 2]
