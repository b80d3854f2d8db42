"""Compiled scalar kernels of the closed loop (numba, ``cache=True``, fastmath off).

Each kernel has one role and works on one vehicle, on plain float64 arrays with the fixed layouts
below, so that a single run and every simulation of a batch call the very same compiled code (a
batched simulation equals its single run bit for bit). The formulas are those of
:mod:`quadfl.model.kinematics`, :mod:`quadfl.control.paper`, :mod:`quadfl.model.dynamics` and the baselines
(:mod:`quadfl.control.se3`, :mod:`quadfl.control.pid`), written in the same order of
floating-point operations; ``tests/test_engine.py`` and ``tests/test_engine_baselines.py`` run them
with ``NUMBA_DISABLE_JIT=1`` (plain Python) and compare with the compiled run, and compare them
with the Python laws.

Layouts (offsets are module constants):

* vehicle ``veh`` (:data:`VEH_SIZE`): m [kg], g [m/s^2], I (3 x 3, row-major) [kg m^2], I^-1,
  ``inertia_diagonal`` (1.0 or 0.0), B (4 x 4, eq. 1: rotor forces -> (u, tau)), B^-1, the COM offset
  c_B (3,) [m] from the MJCF body origin (body frame), m g [N], and rotor limits lo (4,), hi (4,) [N];
  see :func:`quadfl.sim.engine.vehicle_vector`.
* state ``s`` (:data:`STATE_SIZE`): p (3) [m], p' (3) [m/s], alpha (3) [rad], alpha' (3) [rad/s],
  R_WB (9, row-major), quaternion (w, x, y, z), omega_B (3) [rad/s], then the trigonometry of alpha:
  sin phi, cos phi, sin theta, cos theta, sin psi, cos psi (:func:`fill_trig`; the laws and the
  batch metrics take it from here, so that each is computed once per state: the same values, bit
  for bit, as ``math.sin``/``math.cos`` of the angles where they are used).
* reference row ``r`` (18): p_r and its derivatives 1..4 (5 x 3), then psi_r, psi_r', psi_r''.
* gains ``gn`` (14): K_1..K_4 diagonals (4 x 3, row k = K_(k+1)), then k_psi1, k_psi2.
* law output ``out`` (:data:`OUT_SIZE`): rotor forces f_1..f_4 [N], tau_B (3) [N m], v_u [N/s^2].
* baseline gains ``lg`` (:data:`LGAINS_SIZE`): SE(3) k_x, k_v, k_R, k_W (4 x 3); PID k_d, k_p, k_i,
  k_R, k_W (5 x 3) and the integral limit; see :func:`quadfl.sim.engine.law_gains_vector`.
"""

from __future__ import annotations

import math

_KERNELS: list[str] = []


def kernel(fn):
    """Mark ``fn`` as a kernel: plain Python until :func:`jit` compiles the module's kernels."""
    _KERNELS.append(fn.__name__)
    return fn


NJIT_OPTIONS = {"cache": True, "_nrt": False}
"""numba options of every kernel: cached, fastmath off (numba's default), and no reference-counted
runtime: the kernels allocate no arrays, so the runtime would only count references of array views
(an atomic increment and decrement per view: 38 % of a batch step's kernel time was those)."""


def jit() -> None:
    """Rebind every kernel of this module to its numba dispatcher (:data:`NJIT_OPTIONS`).

    Kernels call each other through module globals, so after this the compiled kernels call the
    compiled ones. numba is imported here, not at module import (it costs about 0.8 s at start-up),
    and not at all where :mod:`quadfl.sim.engine.cache` finds the ahead-of-time built module.
    """
    if globals().get("_JITTED"):
        return
    from numba import njit

    g = globals()
    for name in _KERNELS:
        g[name] = njit(**NJIT_OPTIONS)(g[name])
    g["_JITTED"] = True


__all__ = [
    "VEH_SIZE",
    "STATE_SIZE",
    "OUT_SIZE",
    "readout_mujoco",
    "fl_law",
    "fl_advance",
    "state_derivative12",
    "wrench",
    "unwrap_near",
]

# ---- layouts ------------------------------------------------------------------------------------

V_M, V_G, V_I, V_IINV, V_DIAG, V_B, V_BINV, V_COM, V_HOVER, V_LO, V_HI = 0, 1, 2, 11, 20, 21, 37, 53, 56, 57, 61
VEH_SIZE = 65

S_P, S_V, S_A, S_AD, S_R, S_Q, S_W, S_TRIG = 0, 3, 6, 9, 12, 21, 25, 28
STATE_SIZE = 34

R_YAW = 15
REF_SIZE = 18

G_KPSI = 12
GAINS_SIZE = 14

O_F, O_TAU, O_VU = 0, 4, 7
OUT_SIZE = 8

SINGULAR_TOLERANCE = 1e-3  # as quadfl.control.paper.SINGULAR_TOLERANCE (tests check they agree)
TWO_PI = 2.0 * math.pi


# ---- kinematics -----------------------------------------------------------------------------------


@kernel
def unwrap_near(angle, previous):
    """kinematics.unwrap_near: previous + wrap(angle - previous), wrap(a) = (a + pi) % 2 pi - pi."""
    return previous + ((angle - previous + math.pi) % TWO_PI - math.pi)


@kernel
def readout_mujoco(qpos, qvel, veh, has_com, yaw_prev, s):
    """The MuJoCo free joint's state in the paper's coordinates, into ``s``; returns the unwrapped yaw.

    As :meth:`quadfl.sim.plants.MujocoPlant.measure`: normalise the quaternion, XYZ Euler angles
    (kinematics.euler_components_from_quat), yaw unwrapped to the previous yaw, alpha' = J^-1 omega_B
    (eq. 2 inverted). With a COM offset c_B (``has_com``): p = qpos[:3] + R c_B and
    p' = qvel[:3] + R (omega_B x c_B); R_WB, the unit quaternion, omega_B
    and the trigonometry of alpha are stored as well.
    """
    w0, x0, y0, z0 = qpos[3], qpos[4], qpos[5], qpos[6]
    norm = math.sqrt(w0 * w0 + x0 * x0 + y0 * y0 + z0 * z0)
    w, x, y, z = w0 / norm, x0 / norm, y0 / norm, z0 / norm
    # R_WB of the unit quaternion (body -> world).
    r00 = 1.0 - 2.0 * (y * y + z * z)
    r01 = 2.0 * (x * y - w * z)
    r02 = 2.0 * (x * z + w * y)
    r10 = 2.0 * (x * y + w * z)
    r11 = 1.0 - 2.0 * (x * x + z * z)
    r12 = 2.0 * (y * z - w * x)
    r20 = 2.0 * (x * z - w * y)
    r21 = 2.0 * (y * z + w * x)
    r22 = 1.0 - 2.0 * (x * x + y * y)
    r02c = min(1.0, max(-1.0, r02))
    phi = math.atan2(-r12, r22)
    theta = math.asin(r02c)
    psi = unwrap_near(math.atan2(-r01, r00), yaw_prev)
    wx, wy, wz = qvel[3], qvel[4], qvel[5]
    sp, cp, st, ct = math.sin(psi), math.cos(psi), math.sin(theta), math.cos(theta)
    s[S_TRIG], s[S_TRIG + 1] = math.sin(phi), math.cos(phi)
    s[S_TRIG + 2], s[S_TRIG + 3], s[S_TRIG + 4], s[S_TRIG + 5] = st, ct, sp, cp
    dphi = (cp * wx - sp * wy) / ct
    s[S_A], s[S_A + 1], s[S_A + 2] = phi, theta, psi
    s[S_AD], s[S_AD + 1], s[S_AD + 2] = dphi, sp * wx + cp * wy, wz - st * dphi
    if has_com:
        cx, cy, cz = veh[V_COM], veh[V_COM + 1], veh[V_COM + 2]
        # omega_B x c_B, then R times it and R c_B.
        ux, uy, uz = wy * cz - wz * cy, wz * cx - wx * cz, wx * cy - wy * cx
        s[S_P] = qpos[0] + (r00 * cx + r01 * cy + r02 * cz)
        s[S_P + 1] = qpos[1] + (r10 * cx + r11 * cy + r12 * cz)
        s[S_P + 2] = qpos[2] + (r20 * cx + r21 * cy + r22 * cz)
        s[S_V] = qvel[0] + (r00 * ux + r01 * uy + r02 * uz)
        s[S_V + 1] = qvel[1] + (r10 * ux + r11 * uy + r12 * uz)
        s[S_V + 2] = qvel[2] + (r20 * ux + r21 * uy + r22 * uz)
    else:
        for i in range(3):
            s[S_P + i] = qpos[i]
            s[S_V + i] = qvel[i]
    s[S_R], s[S_R + 1], s[S_R + 2] = r00, r01, r02
    s[S_R + 3], s[S_R + 4], s[S_R + 5] = r10, r11, r12
    s[S_R + 6], s[S_R + 7], s[S_R + 8] = r20, r21, r22
    s[S_Q], s[S_Q + 1], s[S_Q + 2], s[S_Q + 3] = w, x, y, z
    s[S_W], s[S_W + 1], s[S_W + 2] = wx, wy, wz
    return psi


@kernel
def fill_trig(s):
    """The trigonometry of ``s``'s Euler angles into s[S_TRIG:]: sin, cos of phi, theta, psi."""
    phi, theta, psi = s[S_A], s[S_A + 1], s[S_A + 2]
    s[S_TRIG], s[S_TRIG + 1] = math.sin(phi), math.cos(phi)
    s[S_TRIG + 2], s[S_TRIG + 3] = math.sin(theta), math.cos(theta)
    s[S_TRIG + 4], s[S_TRIG + 5] = math.sin(psi), math.cos(psi)


@kernel
def complete_state(s):
    """Fill R_WB, the quaternion, omega_B and the trigonometry of ``s`` from alpha and alpha' (the
    analytic plant).

    R = Rx(phi) Ry(theta) Rz(psi) (kinematics.rotation_rows), omega_B = J(alpha) alpha' (eq. 2),
    q = qx(phi) qy(theta) qz(psi) with w >= 0 (kinematics.quat_from_euler).
    """
    phi, theta, psi = s[S_A], s[S_A + 1], s[S_A + 2]
    dphi, dtheta, dpsi = s[S_AD], s[S_AD + 1], s[S_AD + 2]
    sf, cf, st, ct, sp, cp = (
        math.sin(phi),
        math.cos(phi),
        math.sin(theta),
        math.cos(theta),
        math.sin(psi),
        math.cos(psi),
    )
    s[S_TRIG], s[S_TRIG + 1], s[S_TRIG + 2], s[S_TRIG + 3], s[S_TRIG + 4], s[S_TRIG + 5] = sf, cf, st, ct, sp, cp
    s[S_R], s[S_R + 1], s[S_R + 2] = cp * ct, -sp * ct, st
    s[S_R + 3], s[S_R + 4], s[S_R + 5] = sp * cf + cp * st * sf, cp * cf - sp * st * sf, -ct * sf
    s[S_R + 6], s[S_R + 7], s[S_R + 8] = sp * sf - cp * st * cf, sf * cp + sp * st * cf, ct * cf
    s[S_W] = cp * ct * dphi + sp * dtheta
    s[S_W + 1] = -ct * sp * dphi + cp * dtheta
    s[S_W + 2] = st * dphi + dpsi
    hcf, hsf = math.cos(0.5 * phi), math.sin(0.5 * phi)
    hct, hst = math.cos(0.5 * theta), math.sin(0.5 * theta)
    hcp, hsp = math.cos(0.5 * psi), math.sin(0.5 * psi)
    w = hcf * hct * hcp - hsf * hst * hsp
    x = hsf * hct * hcp + hcf * hst * hsp
    y = hcf * hst * hcp - hsf * hct * hsp
    z = hcf * hct * hsp + hsf * hst * hcp
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    s[S_Q], s[S_Q + 1], s[S_Q + 2], s[S_Q + 3] = w, x, y, z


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

LGAINS_SIZE = 16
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


# ---- the closed loop, one vehicle per call ------------------------------------------------------
#
# Run configuration ``cfg`` (float64, CFG_SIZE): scalars, then the gains, the controller's vehicle
# (its nominal model), the plant's vehicle (COM offset of the read-out, rotor limits, and the
# analytic plant's model) and a baseline's gains (C_LAW selects the law). Mutable per-run work
# ``wk`` (float64, WORK_SIZE); W_INT holds the PID's integral, W_WHY which singular case ended a run.

C_DT, C_CDT, C_EVERY, C_LAW, C_LIM, C_NOISE, C_WIND, C_LAG, C_COM, C_WARN = 0, 1, 2, 3, 4, 5, 6, 7, 8, 9
C_NSTD, C_WVEL, C_DRAG, C_GA, C_GB, C_GSIG, C_LOST, C_CHECKCMD, C_TAU = 10, 14, 17, 18, 19, 20, 21, 22, 23
C_GAINS = 24
C_VEH = C_GAINS + GAINS_SIZE
C_PVEH = C_VEH + VEH_SIZE
C_LGAINS = C_PVEH + VEH_SIZE
CFG_SIZE = C_LGAINS + LGAINS_SIZE

LAW_PAPER, LAW_SMALL_ANGLE, LAW_SE3, LAW_PID = 0, 1, 2, 3

W_EXT, W_YAW, W_GUST, W_OUT, W_LU, W_LUD, W_MEAS = 0, 2, 3, 6, 14, 15, 16
W_TRUE = W_MEAS + STATE_SIZE
W_INT = W_TRUE + STATE_SIZE
W_SAT, W_FAPP, W_FW, W_T, W_ERR, W_STOP, W_WHY, W_X = (
    W_INT + 3,
    W_INT + 4,
    W_INT + 8,
    W_INT + 11,
    W_INT + 12,
    W_INT + 13,
    W_INT + 14,
    W_INT + 16,
)
WORK_SIZE = W_X + 16

# Log row columns (NCOL): the schema of quadfl.sim.log.LOG_ARRAYS, then applied forces and saturation.
L_T, L_P, L_V, L_A, L_AD, L_U, L_UD, L_TAU, L_F, L_RP, L_RYAW, L_APP, L_SAT = (
    0,
    1,
    4,
    7,
    10,
    13,
    14,
    15,
    18,
    22,
    25,
    26,
    30,
)
NCOL = 31

# Exit codes of a step.
OK, SINGULAR, BAD_QACC, NONFINITE_STATE, BAD_CTRL, NONFINITE_CMD, LOST_TRACK, BAD_QPOS = 0, 1, 2, 3, 4, 5, 6, 7

DIVERGENCE_LIMIT = 1e6  # as quadfl.sim.simulate.DIVERGENCE_LIMIT (tests check they agree)
WARN_BADQPOS, WARN_BADQVEL, WARN_BADQACC, WARN_BADCTRL = 3, 4, 5, 6  # mujoco.mjtWarning values (tests check them)


@kernel
def _finite_within(x, n):
    """All |x[:n]| <= DIVERGENCE_LIMIT (NaN fails the comparison)."""
    for i in range(n):
        if not abs(x[i]) <= DIVERGENCE_LIMIT:
            return False
    return True


@kernel
def control(k, s, cfg, wk, ref, noise):
    """The controller at step k if it is a control step (every C_EVERY steps): measured state
    (true state ``s`` plus std * xi from the pre-drawn ``noise`` row k // every), the lost-track check,
    the law (C_LAW: the paper's, exact or small-angle, SE(3) or PID), the non-finite command check,
    and the law's state over control_dt (the paper's extension, the PID's integral). The logged
    thrust and thrust rate go to wk[W_LU], wk[W_LUD]. Returns an exit code."""
    every = int(cfg[C_EVERY])
    if k % every != 0:
        return OK
    if cfg[C_NOISE] == 0.0:
        code = _control_law(k, s, cfg, wk, ref)
        if code == SINGULAR:
            for i in range(STATE_SIZE):  # the state the law saw (the failure message reads W_MEAS)
                wk[W_MEAS + i] = s[i]
        return code
    m = wk[W_MEAS : W_MEAS + STATE_SIZE]
    for i in range(STATE_SIZE):
        m[i] = s[i]
    xi = noise[(k // every) % noise.shape[0]]
    for f in range(4):
        sd = cfg[C_NSTD + f]
        for i in range(3):
            m[3 * f + i] = s[3 * f + i] + sd * xi[3 * f + i]
    fill_trig(m)
    return _control_law(k, m, cfg, wk, ref)


@kernel
def _control_law(k, m, cfg, wk, ref):
    """:func:`control`'s work on the measured state ``m``: the lost-track check, the law, the
    non-finite command check and the law's state over control_dt. Returns an exit code."""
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
    """Rotor limits (clip, saturation flag), wind force (drag against wind plus gust, the gust
    advanced from the pre-drawn ``gust`` stream), the applied forces (the rotor state ``act`` with
    lag, else the clipped command). Results in wk[W_FAPP], wk[W_FW], wk[W_SAT]."""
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
        wk[W_FAPP + i] = f
    wk[W_SAT] = 1.0 if sat else 0.0
    if cfg[C_WIND] != 0.0:
        nb = gust.shape[0]
        sig = cfg[C_GSIG]
        if k == 0:
            for i in range(3):
                wk[W_GUST + i] = sig * gust[0, i]
        # Quadratic drag F = -drag |v - w| (v - w) (realism.drag_force).
        x = s[S_V] - (cfg[C_WVEL] + wk[W_GUST])
        y = s[S_V + 1] - (cfg[C_WVEL + 1] + wk[W_GUST + 1])
        z = s[S_V + 2] - (cfg[C_WVEL + 2] + wk[W_GUST + 2])
        kd = -cfg[C_DRAG] * math.sqrt(x * x + y * y + z * z)
        wk[W_FW], wk[W_FW + 1], wk[W_FW + 2] = kd * x, kd * y, kd * z
        xi = gust[(k + 1) % nb]
        a, b = cfg[C_GA], cfg[C_GB]
        for i in range(3):
            wk[W_GUST + i] = a * wk[W_GUST + i] + b * xi[i]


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
        row[L_APP + i] = act[i] if cfg[C_LAG] != 0.0 else wk[W_FAPP + i]
    row[L_RYAW] = ref[k, R_YAW]
    row[L_SAT] = wk[W_SAT]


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
    if not _finite_within(qvel, 6):
        return NONFINITE_STATE
    if not _finite_within(qpos, 7):
        return NONFINITE_STATE
    return OK


@kernel
def mujoco_vehicle_step(k, qpos, qvel, ctrl, act, xfrc, warn, cfg, wk, ref, noise, gust, row):
    """Everything between two mj_step calls for one vehicle: the check of the step into k, the
    read-out, the controller, limits and wind, the write to ``ctrl`` (and ``xfrc`` (6,), the body's
    applied force) and the log row. Returns an exit code (OK = 0)."""
    if k > 0:
        code = mujoco_check(qpos, qvel, warn, cfg[C_WARN] != 0.0)
        if code != OK:
            return code
    s = wk[W_TRUE : W_TRUE + STATE_SIZE]
    wk[W_YAW] = readout_mujoco(qpos, qvel, cfg[C_PVEH : C_PVEH + VEH_SIZE], cfg[C_COM] != 0.0, wk[W_YAW], s)
    code = control(k, s, cfg, wk, ref, noise)
    if code != OK:
        return code
    actuate(k, s, cfg, wk, gust, act)
    record(k, s, cfg, wk, ref, act, row)
    for i in range(4):
        ctrl[i] = wk[W_FAPP + i]
    if cfg[C_WIND] != 0.0:
        xfrc[0], xfrc[1], xfrc[2] = wk[W_FW], wk[W_FW + 1], wk[W_FW + 2]
    return OK


@kernel
def mujoco_run_step(k, qpos, qvel, ctrl, act, xfrc, warn, cfg, wk, ref, noise, gust, log):
    """A single run's step k (the Python loop calls this, then mj_step): row k of ``log``."""
    return mujoco_vehicle_step(k, qpos, qvel, ctrl, act, xfrc, warn, cfg, wk, ref, noise, gust, log[k])


# ---- the analytic plant's loops (compiled whole) --------------------------------------------------


@kernel
def _plant_derivative(z, f_cmd, fext, cfg, w, dz):
    """AnalyticRealismPlant's right-hand side: eqs. (3)-(4) of z = (x, f) with the rotor lag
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
def analytic_held_run(k0, k1, n, cfg, wk, ref, noise, gust, log, scratch):
    """Steps k0 .. k1 - 1 of the sampled-and-held loop on the analytic plant (z = wk[W_X:], 16).

    Returns the exit code; wk[W_STOP] is the step where the run stopped (k1 if it went on)."""
    z = wk[W_X : W_X + 16]
    s = wk[W_TRUE : W_TRUE + STATE_SIZE]
    fext = scratch[84:87]
    m_plant = cfg[C_PVEH + V_M]
    for k in range(k0, k1):
        if k > 0 and not _finite_within(z, 12):
            wk[W_STOP] = k
            return NONFINITE_STATE
        for i in range(12):
            s[i] = z[i]
        complete_state(s)
        code = control(k, s, cfg, wk, ref, noise)
        if code != OK:
            wk[W_STOP] = k
            return code
        actuate(k, s, cfg, wk, gust, z[12:16])
        record(k, s, cfg, wk, ref, z[12:16], log[k])
        if k == n:
            break
        for i in range(3):
            fext[i] = wk[W_FW + i] / m_plant if cfg[C_WIND] != 0.0 else 0.0
        analytic_plant_step(z, wk[W_FAPP : W_FAPP + 4], fext, cfg, scratch)
    wk[W_STOP] = k1
    return OK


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
    :func:`quadfl.sim.simulate._run_continuous`). Returns the exit code;
    wk[W_STOP] is the step where the run stopped (k1 if it went on)."""
    z = wk[W_X : W_X + 14]
    s = wk[W_MEAS : W_MEAS + STATE_SIZE]
    out = wk[W_OUT : W_OUT + OUT_SIZE]
    dt = cfg[C_DT]
    w = scratch[0:4]
    k1_, k2_, k3_, k4_, y = scratch[4:18], scratch[20:34], scratch[36:50], scratch[52:66], scratch[68:82]
    for k in range(k0, k1):
        if k > 0 and not _finite_within(z, 14):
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


# ---- a batch: every simulation through the same scalar kernel ------------------------------------

A_SUMSQ, A_MAXERR, A_FINALERR, A_FINALYAW, A_FMAX, A_FMIN, A_AMAX, A_AMIN, A_SAT, A_MINCOS, A_FINALT = range(11)
ACC_SIZE = 11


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
    """Online metrics of one simulation from its log row k (quadfl.sim.batch's figures); ``trig`` the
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
    metrics. A simulation that fails is marked (alive False, its code and rows = k) and its ctrl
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


@kernel
def batch_readout(qpos, qvel, veh, has_com, yaw, states):
    """:func:`readout_mujoco` of every simulation of a batch (the read-out of the Python-driven batch
    loop of batched controllers, :mod:`quadfl.sim.batch`): ``states`` (N, STATE_SIZE), ``yaw`` (N,) the
    previous yaw, updated. Returns 0."""
    for i in range(qpos.shape[0]):
        yaw[i] = readout_mujoco(qpos[i], qvel[i], veh, has_com, yaw[i], states[i])
    return 0


# ---- entry points (called from Python) with their ahead-of-time signatures ------------------------

ENTRY_POINTS: dict[str, str] = {
    "readout_mujoco": "f8(f8[::1], f8[::1], f8[::1], b1, f8, f8[::1])",
    "batch_readout": "i8(f8[:, :], f8[:, :], f8[::1], b1, f8[::1], f8[:, ::1])",
    "mujoco_run_step": "i8(i8, f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], i4[:], f8[::1], f8[::1], f8[:, ::1], "
    "f8[:, ::1], f8[:, ::1], f8[:, ::1])",
    "analytic_held_run": "i8(i8, i8, i8, f8[::1], f8[::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[::1])",
    "analytic_continuous_run": "i8(i8, i8, i8, f8[::1], f8[::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[::1])",
    "batch_step": "i8(i8, i8, f8[:, :], f8[:, :], f8[:, :], f8[:, :], f8[:, :, :], i8, i4[:, :], f8[:, ::1], f8[:, ::1], "
    "f8[:, ::1], f8[:, :, ::1], f8[:, :, ::1], f8[:, :, ::1], b1, f8[:, ::1], f8[:, ::1], i8, b1[::1], "
    "i8[::1], i8[::1])",
}
"""numba type signatures of the functions :mod:`quadfl.sim.engine` calls (the arrays' dtypes and layouts)."""
