"""Law kernels: one scalar kernel per controller law, shared by single and batched runs.

The paper's law (eqs. 7, 9, 12, 14: :mod:`quadfl.control.paper`, exact or small-angle thrust model)
and the baselines (SE(3), :mod:`quadfl.control.se3`; cascaded PID, :mod:`quadfl.control.pid`), each
for one vehicle, in the same order of floating-point operations as the Python law it compiles.
"""

from __future__ import annotations

import math

from quadfl.sim.engine.compiling import kernel
from quadfl.sim.engine.layout import (
    G_KPSI,
    O_F,
    O_TAU,
    O_VU,
    R_YAW,
    S_A,
    S_AD,
    S_P,
    S_TRIG,
    S_V,
    TWO_PI,
    V_BINV,
    V_DIAG,
    V_G,
    V_HOVER,
    V_I,
    V_M,
)

SINGULAR_TOLERANCE = 1e-3  # as quadfl.control.paper.SINGULAR_TOLERANCE (tests check they agree)


# ---- the paper's law: eqs. (7), (9), (12), (14) ---------------------------------------------------


@kernel
def fl_law(s, u, u_dot, r, gn, veh, small_angle, out):
    """quadfl.control.paper.feedback_linearization_law for one vehicle; returns ``singular``.

    Writes rotor forces (inverse of eq. 1), tau_B (eq. 7) and v_u = u'' (eq. 12) into ``out``.
    ``small_angle``: R k ~ (theta, -phi, 1), H ~ H(0). A full inertia tensor (veh[V_DIAG] == 0)
    takes tau = I (J v + J' alpha') + omega x (I omega); a diagonal one the component form.
    """
    m, g = veh[V_M], veh[V_G]
    phi, theta, psi = s[S_A], s[S_A + 1], s[S_A + 2]
    dphi, dtheta, dpsi = s[S_AD], s[S_AD + 1], s[S_AD + 2]
    sf, cf, st, ct, sp, cp = s[S_TRIG], s[S_TRIG + 1], s[S_TRIG + 2], s[S_TRIG + 3], s[S_TRIG + 4], s[S_TRIG + 5]
    tol_u = SINGULAR_TOLERANCE * veh[V_HOVER]
    singular = abs(ct) < SINGULAR_TOLERANCE or abs(u) < tol_u
    u_safe = 1.0 if singular else u
    cos2_safe = 1.0 if singular else ct * ct

    if small_angle:
        rk0, rk1, rk2 = theta, -phi, 1.0 + 0.0 * theta
        h10, h11, h12 = 0.0, -1.0, 0.0
        h20, h21, h22 = 1.0, 0.0, 0.0
        d10 = d11 = d12 = d20 = d21 = d22 = 0.0
    else:
        # R k, H columns and H' columns (kinematics.thrust_*).
        rk0, rk1, rk2 = st, -ct * sf, ct * cf
        h10, h11, h12 = 0.0 * st, -ct * cf, -ct * sf
        h20, h21, h22 = ct, st * sf, -st * cf
        d10 = 0.0 * st
        d11 = st * dtheta * cf + ct * sf * dphi
        d12 = st * dtheta * sf - ct * cf * dphi
        d20 = -st * dtheta
        d21 = ct * dtheta * sf + st * cf * dphi
        d22 = -ct * dtheta * cf + st * sf * dphi
    ha0, ha1, ha2 = h10 * dphi + h20 * dtheta, h11 * dphi + h21 * dtheta, h12 * dphi + h22 * dtheta  # H alpha'
    da0, da1, da2 = d10 * dphi + d20 * dtheta, d11 * dphi + d21 * dtheta, d12 * dphi + d22 * dtheta  # H' alpha'

    # Model-based derivatives of p: eq. (4) (z up) and m p''' = H alpha' u + R k u'; errors; eq. (14).
    pdd0, pdd1, pdd2 = rk0 * u / m, rk1 * u / m, rk2 * u / m - g
    pddd0, pddd1, pddd2 = (ha0 * u + rk0 * u_dot) / m, (ha1 * u + rk1 * u_dot) / m, (ha2 * u + rk2 * u_dot) / m
    b0 = b1 = b2 = 0.0
    for i in range(3):
        e0 = s[S_P + i] - r[i]
        e1 = s[S_V + i] - r[3 + i]
        if i == 0:
            e2, e3, ha, da = pdd0 - r[6], pddd0 - r[9], ha0, da0
        elif i == 1:
            e2, e3, ha, da = pdd1 - r[7], pddd1 - r[10], ha1, da1
        else:
            e2, e3, ha, da = pdd2 - r[8], pddd2 - r[11], ha2, da2
        V = r[12 + i] - gn[9 + i] * e3 - gn[6 + i] * e2 - gn[3 + i] * e1 - gn[i] * e0
        # Eq. (12) right-hand side: m V - H' alpha' u - 2 H alpha' u'.
        bi = m * V - da * u - 2.0 * ha * u_dot
        if i == 0:
            b0 = bi
        elif i == 1:
            b1 = bi
        else:
            b2 = bi
    if small_angle:
        # N = [[0, u, theta], [-u, 0, -phi], [0, 0, 1]]: back-substitution from the last row.
        v_u = b2
        v_phi = -(b1 + phi * v_u) / u_safe
        v_theta = (b0 - theta * v_u) / u_safe
    else:
        # N = [u H1, u H2, R k] has orthogonal columns of norms |u cos theta|, |u|, 1.
        v_phi = (h10 * b0 + h11 * b1 + h12 * b2) / (u_safe * cos2_safe)
        v_theta = (h20 * b0 + h21 * b1 + h22 * b2) / u_safe
        v_u = rk0 * b0 + rk1 * b1 + rk2 * b2

    # Yaw law before eq. (9).
    v_psi = r[R_YAW + 2] - gn[G_KPSI + 1] * (dpsi - r[R_YAW + 1]) - gn[G_KPSI] * (psi - r[R_YAW])

    # Eq. (7): omega = J alpha', tau = I (J v + J' alpha') + omega x (I omega).
    z = 0.0 * st
    j00, j01, j02 = cp * ct, sp, z
    j10, j11, j12 = -ct * sp, cp, z
    j20, j21, j22 = st, z, 1.0 + z
    wx = j00 * dphi + j01 * dtheta + j02 * dpsi
    wy = j10 * dphi + j11 * dtheta + j12 * dpsi
    wz = j20 * dphi + j21 * dtheta + j22 * dpsi
    jv0 = j00 * v_phi + j01 * v_theta + j02 * v_psi
    jv1 = j10 * v_phi + j11 * v_theta + j12 * v_psi
    jv2 = j20 * v_phi + j21 * v_theta + j22 * v_psi
    zd = 0.0 * st * dtheta
    k00, k01, k02 = -sp * dpsi * ct - cp * st * dtheta, cp * dpsi, zd
    k10, k11, k12 = st * dtheta * sp - ct * cp * dpsi, -sp * dpsi, zd
    k20, k21, k22 = ct * dtheta, zd, zd
    dj0 = k00 * dphi + k01 * dtheta + k02 * dpsi
    dj1 = k10 * dphi + k11 * dtheta + k12 * dpsi
    dj2 = k20 * dphi + k21 * dtheta + k22 * dpsi
    if veh[V_DIAG] != 0.0:
        Ixx, Iyy, Izz = veh[V_I], veh[V_I + 4], veh[V_I + 8]
        tau0 = Ixx * (jv0 + dj0) - (Iyy - Izz) * wy * wz
        tau1 = Iyy * (jv1 + dj1) - (Izz - Ixx) * wz * wx
        tau2 = Izz * (jv2 + dj2) - (Ixx - Iyy) * wx * wy
    else:
        a0, a1, a2 = jv0 + dj0, jv1 + dj1, jv2 + dj2
        I = veh[V_I : V_I + 9]
        iw0 = I[0] * wx + I[1] * wy + I[2] * wz
        iw1 = I[3] * wx + I[4] * wy + I[5] * wz
        iw2 = I[6] * wx + I[7] * wy + I[8] * wz
        tau0 = (I[0] * a0 + I[1] * a1 + I[2] * a2) + (wy * iw2 - wz * iw1)
        tau1 = (I[3] * a0 + I[4] * a1 + I[5] * a2) + (wz * iw0 - wx * iw2)
        tau2 = (I[6] * a0 + I[7] * a1 + I[8] * a2) + (wx * iw1 - wy * iw0)
    # Inverse of eq. (1): f = B^-1 (u, tau).
    for i in range(4):
        o = V_BINV + 4 * i
        out[O_F + i] = veh[o] * u + veh[o + 1] * tau0 + veh[o + 2] * tau1 + veh[o + 3] * tau2
    out[O_TAU], out[O_TAU + 1], out[O_TAU + 2] = tau0, tau1, tau2
    out[O_VU] = v_u
    return singular


@kernel
def fl_advance(ext, dt, v_u):
    """The dynamic extension over dt with u'' = v_u held (exact): ext = (u, u')."""
    u, ud = ext[0], ext[1]
    ext[0] = u + dt * ud + 0.5 * dt * dt * v_u
    ext[1] = ud + dt * v_u


# ---- the baselines: SE(3) geometric control and cascaded PID --------------------------------------
#
# quadfl.control.se3.GeometricController.step and quadfl.control.pid.CascadedPID.step, one
# vehicle, written in the same order of floating-point operations (3-vectors as tuples, the helpers
# those of quadfl.control._vec), so that they agree with the Python classes bit for bit.
#
# Baseline gains ``lg`` (:data:`LGAINS_SIZE`), from the controller instance (quadfl.sim.engine.law_gains_vector):
#   SE(3): k_x, k_v, k_R, k_W (4 x 3);  PID: k_d, k_p, k_i, k_R, k_W (5 x 3), integral limit.


SE3_SINGULAR_TOLERANCE = 1e-6  # as quadfl.control.se3.SE3_SINGULAR_TOLERANCE (tests check they agree)
PID_SINGULAR_TOLERANCE = 1e-6  # |F| < tol m g: quadfl.control.pid's free-fall test
SE3_OK, SE3_FREE_FALL, SE3_HEADING = 0, 1, 2  # se3_law's outcomes (the two singular cases of the law)


@kernel
def _pymax(a, b):
    """Python's max(a, b): a unless b > a (NaN as Python orders it)."""
    return b if b > a else a


@kernel
def _pymin(a, b):
    """Python's min(a, b): a unless b < a."""
    return b if b < a else a


@kernel
def wrap_angle(angle):
    """kinematics.wrap_angle: to [-pi, pi)."""
    return (angle + math.pi) % TWO_PI - math.pi


@kernel
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@kernel
def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@kernel
def _add2(a, b):
    """_vec.add(a, b): Python's sum, 0 + a + b."""
    return (0.0 + a[0] + b[0], 0.0 + a[1] + b[1], 0.0 + a[2] + b[2])


@kernel
def _add3(a, b, c):
    return (0.0 + a[0] + b[0] + c[0], 0.0 + a[1] + b[1] + c[1], 0.0 + a[2] + b[2] + c[2])


@kernel
def _scale(k, a):
    return (k * a[0], k * a[1], k * a[2])


@kernel
def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@kernel
def _matvec3(m, x):
    """A 3 x 3 row-major matrix m (9,) times x."""
    return (
        m[0] * x[0] + m[1] * x[1] + m[2] * x[2],
        m[3] * x[0] + m[4] * x[1] + m[5] * x[2],
        m[6] * x[0] + m[7] * x[1] + m[8] * x[2],
    )


@kernel
def _unit_with_derivatives(x, dx, ddx, n):
    """_vec.unit_with_derivatives: q = x / |x| and q', q'' from x, x', x'' and n = |x| > 0."""
    inv = 1.0 / n
    inv3 = inv * inv * inv
    xdx = _dot(x, dx)
    q = _scale(inv, x)
    dq = _sub(_scale(inv, dx), _scale(xdx * inv3, x))
    c2 = (_dot(dx, dx) + _dot(x, ddx)) * inv3 - 3.0 * xdx * xdx * inv3 * inv * inv
    ddq = (
        ddx[0] * inv - 2.0 * dx[0] * xdx * inv3 - x[0] * c2,
        ddx[1] * inv - 2.0 * dx[1] * xdx * inv3 - x[1] * c2,
        ddx[2] * inv - 2.0 * dx[2] * xdx * inv3 - x[2] * c2,
    )
    return q, dq, ddq


@kernel
def _mix(veh, u, tau, out):
    """Inverse of eq. (1), f = B^-1 (u, tau), as the baselines sum it (0 + term by term); tau into out."""
    for i in range(4):
        o = V_BINV + 4 * i
        out[O_F + i] = 0.0 + veh[o] * u + veh[o + 1] * tau[0] + veh[o + 2] * tau[1] + veh[o + 3] * tau[2]
    out[O_TAU], out[O_TAU + 1], out[O_TAU + 2] = tau[0], tau[1], tau[2]


@kernel
def se3_law(s, r, lg, veh, out):
    """Lee, Leok & McClamroch (2010) on SE(3), z up (quadfl.control.se3), for one vehicle.

    Rotor forces and tau_B into ``out``; returns (outcome, u, u', |F|), outcome SE3_OK or the
    singular case (SE3_FREE_FALL: |F| < tol m g, SE3_HEADING: b3c parallel to b1d). R and
    omega_B = J alpha' (eq. 2) are rebuilt from the Euler angles, as the Python class does.
    """
    m, g = veh[V_M], veh[V_G]
    ad = (s[S_AD], s[S_AD + 1], s[S_AD + 2])
    sf, cf, st, ct, sp, cp = s[S_TRIG], s[S_TRIG + 1], s[S_TRIG + 2], s[S_TRIG + 3], s[S_TRIG + 4], s[S_TRIG + 5]
    # Rows of R_WB = Rx(phi) Ry(theta) Rz(psi) (kinematics.rotation_rows); b3 = R e3.
    R0 = (cp * ct, -sp * ct, st)
    R1 = (sp * cf + cp * st * sf, cp * cf - sp * st * sf, -ct * sf)
    R2 = (sp * sf - cp * st * cf, sf * cp + sp * st * cf, ct * cf)
    c0, c1, b3 = (R0[0], R1[0], R2[0]), (R0[1], R1[1], R2[1]), (R0[2], R1[2], R2[2])
    z = 0.0 * st
    W = (_dot((cp * ct, sp, z), ad), _dot((-ct * sp, cp, z), ad), _dot((st, z, 1.0 + z), ad))  # eq. (2)

    kx, kv = (lg[0], lg[1], lg[2]), (lg[3], lg[4], lg[5])
    kR, kW = (lg[6], lg[7], lg[8]), (lg[9], lg[10], lg[11])
    ex = (s[S_P] - r[0], s[S_P + 1] - r[1], s[S_P + 2] - r[2])
    ev = (s[S_V] - r[3], s[S_V + 1] - r[4], s[S_V + 2] - r[5])
    # Desired force F = -k_x e_x - k_v e_v + m g e3 + m p_r''; thrust u = F . R e3.
    F = (
        -kx[0] * ex[0] - kv[0] * ev[0] + m * r[6] + 0.0,
        -kx[1] * ex[1] - kv[1] * ev[1] + m * r[7] + 0.0,
        -kx[2] * ex[2] - kv[2] * ev[2] + m * r[8] + m * g,
    )
    u = _dot(F, b3)
    # Model-based acceleration and jerk: p'' = u R e3 / m - g e3, m p''' = u' R e3 + u R hat(W) e3.
    w_hat_e3 = (W[1], -W[0], 0.0)
    b3_dot = (_dot(R0, w_hat_e3), _dot(R1, w_hat_e3), _dot(R2, w_hat_e3))
    acc = _sub(_scale(u / m, b3), (0.0, 0.0, g))
    ea = (acc[0] - r[6], acc[1] - r[7], acc[2] - r[8])
    dF = (
        -kx[0] * ev[0] - kv[0] * ea[0] + m * r[9],
        -kx[1] * ev[1] - kv[1] * ea[1] + m * r[10],
        -kx[2] * ev[2] - kv[2] * ea[2] + m * r[11],
    )
    u_dot = _dot(dF, b3) + _dot(F, b3_dot)
    jerk = _scale(1.0 / m, _add2(_scale(u_dot, b3), _scale(u, b3_dot)))
    ej = (jerk[0] - r[9], jerk[1] - r[10], jerk[2] - r[11])
    ddF = (
        -kx[0] * ea[0] - kv[0] * ej[0] + m * r[12],
        -kx[1] * ea[1] - kv[1] * ej[1] + m * r[13],
        -kx[2] * ea[2] - kv[2] * ej[2] + m * r[14],
    )

    nF = math.sqrt(_dot(F, F))
    if nF < SE3_SINGULAR_TOLERANCE * m * g:
        return SE3_FREE_FALL, u, u_dot, nF
    b3c, db3c, ddb3c = _unit_with_derivatives(F, dF, ddF, nF)

    # Heading b1d = (cos psi_r, sin psi_r, 0); b2c = b3c x b1d / |.|, b1c = b2c x b3c, with derivatives.
    psi_r, dpsi_r, ddpsi_r = r[R_YAW], r[R_YAW + 1], r[R_YAW + 2]
    cy, sy = math.cos(psi_r), math.sin(psi_r)
    b1d = (cy, sy, 0.0)
    db1d = (-sy * dpsi_r, cy * dpsi_r, 0.0)
    ddb1d = (-sy * ddpsi_r - cy * (dpsi_r * dpsi_r), cy * ddpsi_r - sy * (dpsi_r * dpsi_r), 0.0)
    C = _cross(b3c, b1d)
    dC = _add2(_cross(db3c, b1d), _cross(b3c, db1d))
    ddC = _add3(_cross(ddb3c, b1d), _scale(2.0, _cross(db3c, db1d)), _cross(b3c, ddb1d))
    nC = math.sqrt(_dot(C, C))
    if nC < SE3_SINGULAR_TOLERANCE:
        return SE3_HEADING, u, u_dot, nF
    b2c, db2c, ddb2c = _unit_with_derivatives(C, dC, ddC, nC)
    b1c = _cross(b2c, b3c)
    db1c = _add2(_cross(db2c, b3c), _cross(b2c, db3c))
    ddb1c = _add3(_cross(ddb2c, b3c), _scale(2.0, _cross(db2c, db3c)), _cross(b2c, ddb3c))

    # W_c = vee(R_c^T R_c') and its derivative.
    Wc = (_dot(b3c, db2c), _dot(b1c, db3c), _dot(b2c, db1c))
    dWc = (
        _dot(db3c, db2c) + _dot(b3c, ddb2c),
        _dot(db1c, db3c) + _dot(b1c, ddb3c),
        _dot(db2c, db1c) + _dot(b2c, ddb1c),
    )
    # A = R_c^T R, A_ij = b_ic . R_j (R_j the columns of R); e_R = vee(A - A^T) / 2.
    a00, a01, a02 = _dot(b1c, c0), _dot(b1c, c1), _dot(b1c, b3)
    a10, a11, a12 = _dot(b2c, c0), _dot(b2c, c1), _dot(b2c, b3)
    a20, a21, a22 = _dot(b3c, c0), _dot(b3c, c1), _dot(b3c, b3)
    eR = (0.5 * (a21 - a12), 0.5 * (a02 - a20), 0.5 * (a10 - a01))
    # R^T R_c x = A^T x.
    WcB = (
        a00 * Wc[0] + a10 * Wc[1] + a20 * Wc[2],
        a01 * Wc[0] + a11 * Wc[1] + a21 * Wc[2],
        a02 * Wc[0] + a12 * Wc[1] + a22 * Wc[2],
    )
    dWcB = (
        a00 * dWc[0] + a10 * dWc[1] + a20 * dWc[2],
        a01 * dWc[0] + a11 * dWc[1] + a21 * dWc[2],
        a02 * dWc[0] + a12 * dWc[1] + a22 * dWc[2],
    )
    eW = _sub(W, WcB)

    # M = -k_R e_R - k_W e_W + W x I W - I (hat(W) R^T R_c W_c - R^T R_c W_c').
    ff = _sub(_cross(W, WcB), dWcB)
    if veh[V_DIAG] != 0.0:
        Ixx, Iyy, Izz = veh[V_I], veh[V_I + 4], veh[V_I + 8]
        IW = (Ixx * W[0], Iyy * W[1], Izz * W[2])
        Iff = (Ixx * ff[0], Iyy * ff[1], Izz * ff[2])
    else:  # the full tensor about the COM, body frame
        I = veh[V_I : V_I + 9]
        IW, Iff = _matvec3(I, W), _matvec3(I, ff)
    gyro = _cross(W, IW)
    tau = (
        -kR[0] * eR[0] - kW[0] * eW[0] + gyro[0] - Iff[0],
        -kR[1] * eR[1] - kW[1] * eW[1] + gyro[1] - Iff[1],
        -kR[2] * eR[2] - kW[2] * eW[2] + gyro[2] - Iff[2],
    )
    _mix(veh, u, tau, out)
    return SE3_OK, u, u_dot, nF


@kernel
def pid_law(s, r, lg, veh, integral, dt, out):
    """Cascaded PID (quadfl.control.pid) for one vehicle; returns (singular, u).

    Position PID -> thrust vector F -> Euler setpoint (exact inverse of R k) -> attitude PD ->
    tau = I J(alpha) alpha''_c. Advances the position-error ``integral`` (3,) over dt, clamped to
    +-limit (anti-windup). Rotor forces and tau_B into ``out``.
    """
    m, g = veh[V_M], veh[V_G]
    e = (s[S_P] - r[0], s[S_P + 1] - r[1], s[S_P + 2] - r[2])
    ev = (s[S_V] - r[3], s[S_V + 1] - r[4], s[S_V + 2] - r[5])
    # a_c = p_r'' - K_d e_v - K_p e_p - K_i int(e_p) dt; F = m (a_c + g e3).
    ac0 = r[6] - lg[0] * ev[0] - lg[3] * e[0] - lg[6] * integral[0]
    ac1 = r[7] - lg[1] * ev[1] - lg[4] * e[1] - lg[7] * integral[1]
    ac2 = r[8] - lg[2] * ev[2] - lg[5] * e[2] - lg[8] * integral[2]
    F0, F1, F2 = m * ac0, m * ac1, m * (ac2 + g)
    nF = math.sqrt(F0 * F0 + F1 * F1 + F2 * F2)
    if nF < PID_SINGULAR_TOLERANCE * m * g:
        return True, 0.0
    phi, theta, psi = s[S_A], s[S_A + 1], s[S_A + 2]
    sf, cf, st, ct, sp, cp = s[S_TRIG], s[S_TRIG + 1], s[S_TRIG + 2], s[S_TRIG + 3], s[S_TRIG + 4], s[S_TRIG + 5]
    u = F0 * st + F1 * (-ct * sf) + F2 * (ct * cf)  # F . R k

    theta_d = math.asin(_pymax(-1.0, _pymin(1.0, F0 / nF)))
    phi_d = math.atan2(-F1, F2)
    err = (wrap_angle(phi - phi_d), wrap_angle(theta - theta_d), wrap_angle(psi - r[R_YAW]))
    # PD on the Euler angles -> alpha''_c, into body axes by J (eq. 2): omega' ~ J alpha''_c.
    acc = (
        -lg[9] * err[0] - lg[12] * (s[S_AD] - 0.0),
        -lg[10] * err[1] - lg[13] * (s[S_AD + 1] - 0.0),
        -lg[11] * err[2] - lg[14] * (s[S_AD + 2] - r[R_YAW + 1]),
    )
    z = 0.0 * st
    w_dot = (_dot((cp * ct, sp, z), acc), _dot((-ct * sp, cp, z), acc), _dot((st, z, 1.0 + z), acc))
    if veh[V_DIAG] != 0.0:
        tau = (veh[V_I] * w_dot[0], veh[V_I + 4] * w_dot[1], veh[V_I + 8] * w_dot[2])
    else:  # the full tensor about the COM, body frame
        tau = _matvec3(veh[V_I : V_I + 9], w_dot)

    lim = lg[15]
    for i in range(3):
        integral[i] = _pymin(lim, _pymax(-lim, integral[i] + e[i] * dt))
    _mix(veh, u, tau, out)
    return False, u
