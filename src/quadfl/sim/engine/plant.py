"""Plant kernels: the analytic model (eqs. 1, 3, 4), its RK4 step and the continuous loop, compiled.

:func:`analytic_plant_step` is one RK4 step under held forces (the sampled-and-held loop of
:mod:`quadfl.sim.engine.steps` calls it through :func:`quadfl.sim.engine.stepping.analytic_advance`);
:func:`analytic_continuous_run` the continuous loop (the paper's law inside every RK4 stage). The
formulas are :mod:`quadfl.model.dynamics`' and :mod:`quadfl.sim.plant`', in the same order.
With rotor speeds (``C_SPEED``) the held loop integrates
:class:`quadfl.sim.plant.AnalyticPlant` with effects instead (:func:`effects_plant_step`): z = (x, omega),
the rotors' and the air's wrench of :func:`effects_derivative` in every RK4 stage.
"""

from __future__ import annotations

import math

from quadfl.sim.engine.compiling import kernel
from quadfl.sim.engine.estimator import T_FB, T_OFFSET, estimate
from quadfl.sim.engine.laws import fl_law
from quadfl.sim.engine.layout import (
    C_AERO,
    C_AERO_ON,
    C_CHECKCMD,
    C_DT,
    C_EOFF,
    C_GAINS,
    C_GROUND,
    C_GROUND_ON,
    C_HUBS,
    C_KETA,
    C_KM,
    C_LAG,
    C_LAW,
    C_PVEH,
    C_SPEED,
    C_TAU,
    C_TAUM,
    C_VEH,
    C_WIND,
    C_YAWS,
    EW_SCR,
    GAINS_SIZE,
    L_A,
    L_AD,
    L_F,
    L_P,
    L_RP,
    L_RYAW,
    L_T,
    L_TAU,
    L_U,
    L_UD,
    L_V,
    LAW_SMALL_ANGLE,
    NONFINITE_CMD,
    NONFINITE_STATE,
    O_F,
    O_TAU,
    O_VU,
    OK,
    OUT_SIZE,
    R_YAW,
    S_P,
    S_R,
    S_V,
    S_W,
    SINGULAR,
    STATE_SIZE,
    V_B,
    V_DIAG,
    V_G,
    V_I,
    V_IINV,
    V_M,
    VEH_SIZE,
    W_AIR,
    W_FAPP,
    W_FW,
    W_LU,
    W_MEAS,
    W_OUT,
    W_STOP,
    W_T,
    W_X,
)
from quadfl.sim.engine.readout import fill_trig
from quadfl.sim.engine.record import finite_within
from quadfl.sim.engine.stages import wind_now

# ---- the analytic model: eqs. (1), (3), (4) ------------------------------------------------------


@kernel
def wrench(veh, f, w):
    """Eq. (1): w = B f, (u, tau_x, tau_y, tau_z) from rotor forces f (4,)."""
    for i in range(4):
        o = V_B + 4 * i
        w[i] = veh[o] * f[0] + veh[o + 1] * f[1] + veh[o + 2] * f[2] + veh[o + 3] * f[3]


@kernel
def state_derivative12(x, u, t0, t1, t2, veh, dx):
    """dynamics.state_derivative: x' of x = (p, p', alpha, alpha') for thrust u and torque tau_B.

    Eq. (4) z up: p'' = R k u / m - g k. Eq. (3): omega' = I^-1 (tau - omega x I omega),
    alpha'' = J^-1 (omega' - J' alpha').
    """
    m, g = veh[V_M], veh[V_G]
    phi, theta, psi = x[6], x[7], x[8]
    dphi, dtheta, dpsi = x[9], x[10], x[11]
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    sp, cp = math.sin(psi), math.cos(psi)
    for i in range(3):
        dx[i] = x[3 + i]
    dx[3], dx[4], dx[5] = st * u / m, -ct * sf * u / m, ct * cf * u / m - g
    z = 0.0 * st
    wx = cp * ct * dphi + sp * dtheta + z * dpsi
    wy = -ct * sp * dphi + cp * dtheta + z * dpsi
    wz = st * dphi + z * dtheta + (1.0 + z) * dpsi
    _angular12(x, wx, wy, wz, t0, t1, t2, st, ct, sp, cp, veh, dx)


@kernel
def _angular12(x, wx, wy, wz, t0, t1, t2, st, ct, sp, cp, veh, dx):
    """dynamics._angular: dx[6:12] = (alpha', alpha'') for the body rate omega_B = J alpha' = (wx, wy, wz)
    [rad/s] and the moment tau_B = (t0, t1, t2) [N m] about the COM (sin, cos of theta and psi given)."""
    dphi, dtheta, dpsi = x[9], x[10], x[11]
    if veh[V_DIAG] != 0.0:
        Ixx, Iyy, Izz = veh[V_I], veh[V_I + 4], veh[V_I + 8]
        dwx = ((Iyy - Izz) * wy * wz + t0) / Ixx
        dwy = ((Izz - Ixx) * wz * wx + t1) / Iyy
        dwz = ((Ixx - Iyy) * wx * wy + t2) / Izz
    else:
        I = veh[V_I : V_I + 9]
        J = veh[V_IINV : V_IINV + 9]
        iw0 = I[0] * wx + I[1] * wy + I[2] * wz
        iw1 = I[3] * wx + I[4] * wy + I[5] * wz
        iw2 = I[6] * wx + I[7] * wy + I[8] * wz
        c0, c1, c2 = t0 - (wy * iw2 - wz * iw1), t1 - (wz * iw0 - wx * iw2), t2 - (wx * iw1 - wy * iw0)
        dwx = J[0] * c0 + J[1] * c1 + J[2] * c2
        dwy = J[3] * c0 + J[4] * c1 + J[5] * c2
        dwz = J[6] * c0 + J[7] * c1 + J[8] * c2
    zd = 0.0 * st * dtheta
    dj0 = (-sp * dpsi * ct - cp * st * dtheta) * dphi + (cp * dpsi) * dtheta + zd * dpsi
    dj1 = (st * dtheta * sp - ct * cp * dpsi) * dphi + (-sp * dpsi) * dtheta + zd * dpsi
    dj2 = (ct * dtheta) * dphi + zd * dtheta + zd * dpsi
    ox, oy, oz = dwx - dj0, dwy - dj1, dwz - dj2
    for i in range(3):
        dx[6 + i] = x[9 + i]
    ddphi = (cp * ox - sp * oy) / ct
    dx[9], dx[10], dx[11] = ddphi, sp * ox + cp * oy, oz - st * ddphi


# ---- the analytic plant with rotor speeds, aerodynamics and ground effect --------------


@kernel
def rotor_air_wrench(
    om,
    pos,
    cx,
    cy,
    cz,
    yaws,
    base_z,
    r20,
    r21,
    r22,
    vx,
    vy,
    vz,
    wx,
    wy,
    wz,
    k_eta,
    k_m,
    aero,
    aero_on,
    ground,
    ground_on,
):
    """(F_B, M_B about the COM) of the rotors and the air, in scalar form: quadfl.model.rotor.body_wrench_B
    in the same order of operations (both plants' home of it: the analytic kernel
    :func:`effects_derivative` and MuJoCo's passive callback, :mod:`quadfl.sim.plant.mujoco_effects`).

    ``om`` (4,) rotor speeds [rad/s]; ``pos`` (12,) hub positions from a reference point in B [m] and
    (cx, cy, cz) the COM from that point (0 where ``pos`` is from the COM), so r_i = p_i - c;
    ``yaws`` (4,) reaction-torque signs; ``base_z`` [m] the reference point's world height and
    (r20, r21, r22) R_WB's third row, so hub i is at base_z + R_2 . p_i; (vx, vy, vz) v_a,B [m/s],
    (wx, wy, wz) omega_B [rad/s]; ``aero`` (7,) c_Dx, c_Dy, c_Dz, k_d, k_z, k_flap, k_h;
    ``ground`` (3,) rotor radius, floor height, min height ratio."""
    fx = fy = fz = mx = my = mz = px_ = py_ = pz_ = 0.0
    for i in range(4):
        pix, piy, piz = pos[3 * i], pos[3 * i + 1], pos[3 * i + 2]
        rx, ry, rz = pix - cx, piy - cy, piz - cz
        w = om[i]
        thrust = k_eta * (w * w)
        yaw = yaws[i] * (k_m * (w * w))
        hx = hy = hz = flx = fly = 0.0
        if aero_on:
            # hub air velocity v_a + omega x r_i
            hubx = vx + (wy * rz - wz * ry)
            huby = vy + (wz * rx - wx * rz)
            hubz = vz + (wx * ry - wy * rx)
            thrust = thrust + aero[6] * (hubx * hubx + huby * huby)  # translational lift k_h
            nw = -w
            hx = nw * (aero[3] * hubx)  # H-force, K_d = diag(k_d, k_d, k_z)
            hy = nw * (aero[3] * huby)
            hz = nw * (aero[4] * hubz)
            kf = -aero[5] * w  # flapping: -k_flap omega (v_a,i x e3) = -k_flap omega (v_y, -v_x, 0)
            flx = kf * huby
            fly = kf * (-hubx)
        if ground_on:
            h = base_z + (r20 * pix + r21 * piy + r22 * piz) - ground[1]
            hmin = ground[2] * ground[0]
            if h < hmin:  # np.maximum (a NaN stays NaN)
                h = hmin
            q = ground[0] / (4.0 * h)
            thrust = thrust * (1.0 / (1.0 - q * q))
        hz = hz + thrust
        # sums over the rotors in numpy's order: ((x0 + x1) + x2) + x3
        if i == 0:
            fx, fy, fz = hx, hy, hz
            mx, my, mz = ry * hz - rz * hy, rz * hx - rx * hz, rx * hy - ry * hx
            px_, py_, pz_ = flx, fly, yaw
        else:
            fx, fy, fz = fx + hx, fy + hy, fz + hz
            mx = mx + (ry * hz - rz * hy)
            my = my + (rz * hx - rx * hz)
            mz = mz + (rx * hy - ry * hx)
            px_, py_, pz_ = px_ + flx, py_ + fly, pz_ + yaw
    if aero_on:
        nsp = -math.sqrt(vx * vx + vy * vy + vz * vz)
        fx = fx + nsp * (aero[0] * vx)
        fy = fy + nsp * (aero[1] * vy)
        fz = fz + nsp * (aero[2] * vz)
    return fx, fy, fz, mx + px_, my + py_, mz + pz_


@kernel
def effects_derivative(z, omega_cmd, air, fw, cfg, dz):
    """The effects derivative of AnalyticPlant: z' of z = (x (12), omega (4)) with omega_cmd [rad/s], the wind
    ``air`` (3,) [m/s] (world frame) and the world force ``fw`` (3,) [N] on the COM held.

    The wrench is :func:`quadfl.sim.plant.effects_wrench` (quadfl.model.rotor.body_wrench_B) in
    scalar form (:func:`rotor_air_wrench`, which the MuJoCo callback calls too), in the same order:
    v_a,B = R^T (p' - w), omega_B = J alpha', hub airspeeds v_a + omega x r_i, the ground-effect gain
    of each hub's world height p_z + (R r_i)_z. Then dynamics.rigid_body_derivative: p'' =
    (R F_B + F_W) / m - g e3, alpha'' from Euler's equation with the moment about the COM; and
    omega' = (omega_cmd - omega) / tau_m.
    """
    pveh = cfg[C_PVEH : C_PVEH + VEH_SIZE]
    m, g = pveh[V_M], pveh[V_G]
    phi, theta, psi = z[6], z[7], z[8]
    dphi, dtheta, dpsi = z[9], z[10], z[11]
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    sp, cp = math.sin(psi), math.cos(psi)
    # R_WB rows (kinematics.rotation_rows)
    r00, r01, r02 = cp * ct, -sp * ct, st
    r10, r11, r12 = sp * cf + cp * st * sf, cp * cf - sp * st * sf, -ct * sf
    r20, r21, r22 = sp * sf - cp * st * cf, sf * cp + sp * st * cf, ct * cf
    zr = 0.0 * st
    wx = cp * ct * dphi + sp * dtheta + zr * dpsi
    wy = -ct * sp * dphi + cp * dtheta + zr * dpsi
    wz = st * dphi + zr * dtheta + (1.0 + zr) * dpsi
    # v_air_B = R^T (p' - wind_W)
    ux, uy, uz = z[3] - air[0], z[4] - air[1], z[5] - air[2]
    vx = r00 * ux + r10 * uy + r20 * uz
    vy = r01 * ux + r11 * uy + r21 * uz
    vz = r02 * ux + r12 * uy + r22 * uz
    fx, fy, fz, mx, my, mz = rotor_air_wrench(
        z[12:16],
        cfg[C_HUBS : C_HUBS + 12],
        0.0,
        0.0,
        0.0,
        cfg[C_YAWS : C_YAWS + 4],
        z[2],
        r20,
        r21,
        r22,
        vx,
        vy,
        vz,
        wx,
        wy,
        wz,
        cfg[C_KETA],
        cfg[C_KM],
        cfg[C_AERO : C_AERO + 7],
        cfg[C_AERO_ON] != 0.0,
        cfg[C_GROUND : C_GROUND + 3],
        cfg[C_GROUND_ON] != 0.0,
    )
    for i in range(3):
        dz[i] = z[3 + i]
    dz[3] = (r00 * fx + r01 * fy + r02 * fz + fw[0]) / m
    dz[4] = (r10 * fx + r11 * fy + r12 * fz + fw[1]) / m
    dz[5] = (r20 * fx + r21 * fy + r22 * fz + fw[2]) / m - g
    _angular12(z, wx, wy, wz, mx, my, mz, st, ct, sp, cp, pveh, dz)
    tau_m = cfg[C_TAUM]
    for i in range(4):
        dz[12 + i] = (omega_cmd[i] - z[12 + i]) / tau_m


@kernel
def effects_plant_step(z, f_app, air, fw, cfg, scratch):
    """One RK4 step (AnalyticPlant.step with effects) of z = (x, omega) (16,): the speed command
    omega_cmd = sqrt(f / k_eta) of the applied forces ``f_app`` (already within the rotors' thrust
    range, :func:`quadfl.sim.engine.stages.actuate`), the wind and the world force held."""
    h = cfg[C_DT]
    wc = scratch[0:4]
    k1, k2, k3, k4, y = scratch[4:20], scratch[20:36], scratch[36:52], scratch[52:68], scratch[68:84]
    for i in range(4):  # quadfl.model.rotor.commanded_rotor_speeds
        wc[i] = math.sqrt(f_app[i] / cfg[C_KETA])
    effects_derivative(z, wc, air, fw, cfg, k1)
    for i in range(16):
        y[i] = z[i] + 0.5 * h * k1[i]
    effects_derivative(y, wc, air, fw, cfg, k2)
    for i in range(16):
        y[i] = z[i] + 0.5 * h * k2[i]
    effects_derivative(y, wc, air, fw, cfg, k3)
    for i in range(16):
        y[i] = z[i] + h * k3[i]
    effects_derivative(y, wc, air, fw, cfg, k4)
    for i in range(16):
        z[i] = z[i] + (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


# ---- what the estimator's sensors read ----------------------------------------------------------


@kernel
def specific_force(s, act, cfg, wk, fb):
    """f_B = (F_B + R^T F_W) / m [m/s^2] into ``fb`` (3,): the non-gravity force per unit mass in the
    body frame at the true state ``s``, what an ideal accelerometer at the COM reads
    (quadfl.sim.plant.specific_force_B and quadfl.sim.plant.ideal_specific_force_B). F_B: with rotor speeds
    ``act`` (C_SPEED) the rotors' and the air's wrench (:func:`rotor_air_wrench`, the wind of
    wk[W_AIR]); else the thrust of the applied forces, row 0 of the plant's mixer times ``act``
    (rotor lag) or wk[W_FAPP] (the forces applied over the last step). F_W: the wind's drag wk[W_FW]."""
    pveh = cfg[C_PVEH : C_PVEH + VEH_SIZE]
    r00, r01, r02 = s[S_R], s[S_R + 1], s[S_R + 2]
    r10, r11, r12 = s[S_R + 3], s[S_R + 4], s[S_R + 5]
    r20, r21, r22 = s[S_R + 6], s[S_R + 7], s[S_R + 8]
    if cfg[C_SPEED] != 0.0:
        ax, ay, az = (wk[W_AIR], wk[W_AIR + 1], wk[W_AIR + 2]) if cfg[C_WIND] != 0.0 else (0.0, 0.0, 0.0)
        ux, uy, uz = s[S_V] - ax, s[S_V + 1] - ay, s[S_V + 2] - az
        vx = r00 * ux + r10 * uy + r20 * uz
        vy = r01 * ux + r11 * uy + r21 * uz
        vz = r02 * ux + r12 * uy + r22 * uz
        fx, fy, fz, _, _, _ = rotor_air_wrench(
            act,
            cfg[C_HUBS : C_HUBS + 12],
            0.0,
            0.0,
            0.0,
            cfg[C_YAWS : C_YAWS + 4],
            s[S_P + 2],
            r20,
            r21,
            r22,
            vx,
            vy,
            vz,
            s[S_W],
            s[S_W + 1],
            s[S_W + 2],
            cfg[C_KETA],
            cfg[C_KM],
            cfg[C_AERO : C_AERO + 7],
            cfg[C_AERO_ON] != 0.0,
            cfg[C_GROUND : C_GROUND + 3],
            cfg[C_GROUND_ON] != 0.0,
        )
    else:
        fx = fy = 0.0
        b = pveh[V_B : V_B + 4]
        if cfg[C_LAG] != 0.0:
            fz = b[0] * act[0] + b[1] * act[1] + b[2] * act[2] + b[3] * act[3]
        else:
            fz = b[0] * wk[W_FAPP] + b[1] * wk[W_FAPP + 1] + b[2] * wk[W_FAPP + 2] + b[3] * wk[W_FAPP + 3]
    wx, wy, wz = (wk[W_FW], wk[W_FW + 1], wk[W_FW + 2]) if cfg[C_WIND] != 0.0 else (0.0, 0.0, 0.0)
    m = pveh[V_M]
    fb[0] = (fx + (r00 * wx + r10 * wy + r20 * wz)) / m
    fb[1] = (fy + (r01 * wx + r11 * wy + r21 * wz)) / m
    fb[2] = (fz + (r02 * wx + r12 * wy + r22 * wz)) / m


@kernel
def sense(k, s, act, cfg, wk, gust):
    """The estimator's step k (C_EST): the wind of step k (:func:`~quadfl.sim.engine.stages.wind_now`),
    the specific force at the true state ``s`` (:func:`specific_force`), and the filter
    (:func:`~quadfl.sim.engine.estimator.estimate`). Returns the estimate's offset in ``wk``."""
    if cfg[C_WIND] != 0.0:
        wind_now(k, s, cfg, wk, gust)
    o = int(cfg[C_EOFF]) + EW_SCR + T_OFFSET + T_FB
    fb = wk[o : o + 3]
    specific_force(s, act, cfg, wk, fb)
    return estimate(k, s, fb, cfg, wk)


# ---- the analytic plant's loops (compiled whole) --------------------------------------------------


@kernel
def _plant_derivative(z, f_cmd, fext, cfg, w, dz):
    """AnalyticPlant's right-hand side (with rotor lag): eqs. (3)-(4) of z = (x, f) with the rotor lag
    f' = (f_cmd - f) / tau_m (when C_LAG), the external force fext / m on the COM."""
    pveh = cfg[C_PVEH : C_PVEH + VEH_SIZE]
    lag = cfg[C_LAG] != 0.0
    if lag:
        wrench(pveh, z[12:16], w)
    else:
        wrench(pveh, f_cmd, w)
    state_derivative12(z, w[0], w[1], w[2], w[3], pveh, dz)
    for i in range(3):
        dz[3 + i] += fext[i]
    if lag:
        tau_m = cfg[C_TAU]
        for i in range(4):
            dz[12 + i] = (f_cmd[i] - z[12 + i]) / tau_m


@kernel
def analytic_plant_step(z, f_cmd, fext, cfg, scratch):
    """One classical RK4 step (plants.rk4_step) of the analytic plant, f_cmd and fext held."""
    nz = 16 if cfg[C_LAG] != 0.0 else 12
    h = cfg[C_DT]
    w = scratch[0:4]
    k1, k2, k3, k4, y = scratch[4:20], scratch[20:36], scratch[36:52], scratch[52:68], scratch[68:84]
    _plant_derivative(z, f_cmd, fext, cfg, w, k1)
    for i in range(nz):
        y[i] = z[i] + 0.5 * h * k1[i]
    _plant_derivative(y, f_cmd, fext, cfg, w, k2)
    for i in range(nz):
        y[i] = z[i] + 0.5 * h * k2[i]
    _plant_derivative(y, f_cmd, fext, cfg, w, k3)
    for i in range(nz):
        y[i] = z[i] + h * k3[i]
    _plant_derivative(y, f_cmd, fext, cfg, w, k4)
    for i in range(nz):
        z[i] = z[i] + (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    if nz == 12:
        for i in range(4):
            z[12 + i] = f_cmd[i]


@kernel
def _continuous_derivative(z, r, cfg, s, out, w, dz):
    """The continuous closed loop's z' for z = (x, u, u'): the law inside the stage. Returns an exit
    code: OK, SINGULAR, or NONFINITE_CMD (non-finite rotor forces, as the held loops' check)."""
    for i in range(12):
        s[i] = z[i]
    fill_trig(s)
    if fl_law(
        s,
        z[12],
        z[13],
        r,
        cfg[C_GAINS : C_GAINS + GAINS_SIZE],
        cfg[C_VEH : C_VEH + VEH_SIZE],
        cfg[C_LAW] == LAW_SMALL_ANGLE,
        out,
    ):
        return SINGULAR
    if cfg[C_CHECKCMD] != 0.0:
        for i in range(4):
            if not math.isfinite(out[O_F + i]):
                return NONFINITE_CMD
    pveh = cfg[C_PVEH : C_PVEH + VEH_SIZE]
    wrench(pveh, out[0:4], w)
    state_derivative12(z, w[0], w[1], w[2], w[3], pveh, dz)
    dz[12] = z[13]
    dz[13] = out[O_VU]
    return OK


@kernel
def analytic_continuous_run(k0, k1, n, cfg, wk, ref, ref_half, log, scratch):
    """Steps k0 .. k1 - 1 of the continuous closed loop: RK4 on z = (x, u, u') = wk[W_X:W_X + 14] with
    the law evaluated at every stage (simulate's ``analytic_control="continuous"``).

    On a singular stage (or one whose rotor forces are not finite) wk holds its time (W_T), state
    (W_MEAS) and u (W_LU); a failure in stage 2, 3 or 4 of step k keeps row k (k + 1 rows, as
    :class:`quadfl.sim.run.loop.ClosedLoopOde`). Returns the exit code;
    wk[W_STOP] is the step where the run stopped (k1 if it went on)."""
    z = wk[W_X : W_X + 14]
    s = wk[W_MEAS : W_MEAS + STATE_SIZE]
    out = wk[W_OUT : W_OUT + OUT_SIZE]
    dt = cfg[C_DT]
    w = scratch[0:4]
    k1_, k2_, k3_, k4_, y = scratch[4:18], scratch[20:34], scratch[36:50], scratch[52:66], scratch[68:82]
    for k in range(k0, k1):
        if k > 0 and not finite_within(z[:14]):
            wk[W_STOP] = k
            return NONFINITE_STATE
        t = k * dt
        wk[W_T], wk[W_LU] = t, z[12]
        code = _continuous_derivative(z, ref[k], cfg, s, out, w, k1_)
        if code != OK:
            wk[W_STOP] = k
            return code
        row = log[k]
        row[L_T] = t
        for i in range(3):
            row[L_P + i] = z[i]
            row[L_V + i] = z[3 + i]
            row[L_A + i] = z[6 + i]
            row[L_AD + i] = z[9 + i]
            row[L_TAU + i] = out[O_TAU + i]
            row[L_RP + i] = ref[k, i]
        row[L_U], row[L_UD] = z[12], z[13]
        for i in range(4):
            row[L_F + i] = out[O_F + i]
        row[L_RYAW] = ref[k, R_YAW]
        if k == n:
            break
        rh = ref_half[k]
        for i in range(14):
            y[i] = z[i] + 0.5 * dt * k1_[i]
        wk[W_T], wk[W_LU] = t + 0.5 * dt, y[12]
        code = _continuous_derivative(y, rh, cfg, s, out, w, k2_)
        if code != OK:
            wk[W_STOP] = k + 1  # row k is recorded (as the Python loop keeps it)
            return code
        for i in range(14):
            y[i] = z[i] + 0.5 * dt * k2_[i]
        wk[W_LU] = y[12]
        code = _continuous_derivative(y, rh, cfg, s, out, w, k3_)
        if code != OK:
            wk[W_STOP] = k + 1  # row k is recorded (as the Python loop keeps it)
            return code
        for i in range(14):
            y[i] = z[i] + dt * k3_[i]
        wk[W_T], wk[W_LU] = t + dt, y[12]
        code = _continuous_derivative(y, ref[k + 1], cfg, s, out, w, k4_)
        if code != OK:
            wk[W_STOP] = k + 1  # row k is recorded (as the Python loop keeps it)
            return code
        for i in range(14):
            z[i] = z[i] + (dt / 6.0) * (k1_[i] + 2.0 * k2_[i] + 2.0 * k3_[i] + k4_[i])
    wk[W_STOP] = k1
    return OK
