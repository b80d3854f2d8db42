"""Read-out kernels: the MuJoCo free joint's state in the paper's coordinates (eq. 2), one vehicle or a batch.

The formulas are :mod:`quadfl.model.kinematics`', in the same order of floating-point operations.
"""

from __future__ import annotations

import math

from quadfl.sim.engine.compiling import kernel
from quadfl.sim.engine.layout import S_A, S_AD, S_P, S_Q, S_R, S_TRIG, S_V, S_W, TWO_PI, V_COM

# ---- kinematics -----------------------------------------------------------------------------------


@kernel
def unwrap_near(angle, previous):
    """kinematics.unwrap_near: previous + wrap(angle - previous), wrap(a) = (a + pi) % 2 pi - pi."""
    return previous + ((angle - previous + math.pi) % TWO_PI - math.pi)


@kernel
def readout_mujoco(qpos, qvel, veh, has_com, yaw_prev, s):
    """The MuJoCo free joint's state in the paper's coordinates, into ``s``; returns the unwrapped yaw.

    As :meth:`quadfl.sim.plant.MujocoPlant.measure`: normalise the quaternion, XYZ Euler angles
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


@kernel
def batch_readout(qpos, qvel, veh, has_com, yaw, states):
    """:func:`readout_mujoco` of every simulation of a batch (the read-out of the Python-driven batch
    loop of batched controllers, :mod:`quadfl.sim.run.batch`): ``states`` (N, STATE_SIZE), ``yaw`` (N,) the
    previous yaw, updated. Returns 0."""
    for i in range(qpos.shape[0]):
        yaw[i] = readout_mujoco(qpos[i], qvel[i], veh, has_com, yaw[i], states[i])
    return 0
