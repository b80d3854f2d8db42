"""Geometric tracking control on SE(3): Lee, Leok & McClamroch, "Geometric tracking control of a
quadrotor UAV on SE(3)", IEEE CDC 2010, eqs. (15)-(16), written for the z-up world of this project.

    F   = -k_x e_x - k_v e_v + m g e3 + m p_r''            (desired force, world frame)
    u   = F . R e3                                         (total thrust)
    b3c = F / |F|,  b2c = b3c x b1d / |b3c x b1d|,  b1c = b2c x b3c,  R_c = [b1c b2c b3c]
    e_R = vee(R_c^T R - R^T R_c) / 2,  e_W = W - R^T R_c W_c
    M   = -k_R e_R - k_W e_W + W x I W - I (hat(W) R^T R_c W_c - R^T R_c W_c')

with b1d = (cos psi_r, sin psi_r, 0) (the paper's heading direction) and W_c, W_c' from the exact
first and second derivatives of R_c. Those need F' and F'', i.e. the vehicle's acceleration and
jerk; like the paper's law, they come from the model: p'' = u R e3 / m - g e3 and
m p''' = u' R e3 + u R hat(W) e3 with u' = F'.R e3 + F.(R hat(W) e3).

The attitude is a rotation matrix: the law itself has no Euler-angle singularity. It is singular
only where F = 0 (free fall commanded) or b3c is parallel to b1d (heading undefined). The state it
receives through :class:`~quadfl.control.api.Controller` is in Euler angles; R and W = J alpha' are
rebuilt from them exactly (alpha' is finite wherever cos(theta) != 0).

Note on yaw: b1d fixes the body x axis projected on the plane normal to b3. For psi_r = 0 this is
exactly the XYZ Euler psi = 0 used by the paper and the metrics; for psi_r != 0 at large tilt the
two yaw conventions differ, so the logged psi - psi_r of this controller is partly convention.

Gains: :func:`~quadfl.control.tuning.cascade_from_gains` -- k_x = m a0, k_v = m a1 (the slow
pole pair of the paper's eq. (15)), k_R = I b0, k_W = I b1 per axis for roll/pitch (the fast pair)
and I_zz (k_psi1, k_psi2) for yaw. Linearised about hover its closed loop has the paper's poles.
"""

from __future__ import annotations

import math

import numpy as np

from quadfl.control._vec import add, columns, cross, dot, matvec, norm, scale, sub, unit_with_derivatives
from quadfl.control.api import Command
from quadfl.control.gains import Gains
from quadfl.control.tuning import cascade_from_gains
from quadfl.errors import SingularityError
from quadfl.model.kinematics import Trig, euler_jacobian_rows, rotation_rows
from quadfl.model.params import QuadParams
from quadfl.model.state import QuadState
from quadfl.trajectory.reference import ReferenceSample

__all__ = ["GeometricController", "SE3_SINGULAR_TOLERANCE"]

SE3_SINGULAR_TOLERANCE = 1e-6
"""|F| < tol m g or |b3c x b1d| < tol counts as singular."""


class GeometricController:
    """Lee-Leok-McClamroch SE(3) tracking controller (stateless; see the module docstring).

    Parameters
    ----------
    params : the controller's model parameters (mass, inertia, mixer).
    gains : the paper's gains; the SE(3) gains are matched to them (``cascade_from_gains``).
    """

    name = "se3"

    def __init__(self, params: QuadParams, gains: Gains):
        self.params = params
        self.gains = gains
        design = cascade_from_gains(gains)
        a1, a0 = design.position
        m = params.mass
        self.k_x = tuple(float(m * a) for a in a0)  # [N/m]
        self.k_v = tuple(float(m * a) for a in a1)  # [N s/m]
        b1, b0 = design.attitude
        y1, y0 = design.yaw
        I = (params.Ixx, params.Iyy, params.Izz)
        self.k_R = (I[0] * b0, I[1] * b0, I[2] * y0)  # [N m/rad]
        self.k_W = (I[0] * b1, I[1] * b1, I[2] * y1)  # [N m s/rad]

    def reset(self) -> None:
        """Stateless: nothing to reset."""

    def step(self, t: float, state: QuadState, ref: ReferenceSample, dt: float) -> Command:
        p = self.params
        m, g = p.mass, p.g
        Ixx, Iyy, Izz = p.Ixx, p.Iyy, p.Izz
        pos = np.asarray(state.position, float).tolist()
        vel = np.asarray(state.velocity, float).tolist()
        phi, theta, psi = np.asarray(state.attitude, float).tolist()
        ad = tuple(np.asarray(state.attitude_rate, float).tolist())
        pr = np.asarray(ref.position, float).tolist()
        psi_r, dpsi_r, ddpsi_r = np.asarray(ref.yaw, float).tolist()

        c = Trig(phi, theta, psi)
        Rrows = rotation_rows(c)
        Rcols = columns(Rrows)
        b3 = Rcols[2]
        W = matvec(euler_jacobian_rows(c), ad)  # body angular velocity [rad/s]

        kx, kv = self.k_x, self.k_v
        ex, ev = sub(pos, pr[0]), sub(vel, pr[1])
        F = tuple(-kx[i] * ex[i] - kv[i] * ev[i] + m * pr[2][i] + (m * g if i == 2 else 0.0) for i in range(3))
        u = dot(F, b3)
        # Model-based acceleration and jerk (the paper's law does the same).
        b3_dot = matvec(Rrows, (W[1], -W[0], 0.0))  # R hat(W) e3
        acc = sub(scale(u / m, b3), (0.0, 0.0, g))
        ea = sub(acc, pr[2])
        dF = tuple(-kx[i] * ev[i] - kv[i] * ea[i] + m * pr[3][i] for i in range(3))
        u_dot = dot(dF, b3) + dot(F, b3_dot)
        jerk = scale(1.0 / m, add(scale(u_dot, b3), scale(u, b3_dot)))
        ej = sub(jerk, pr[3])
        ddF = tuple(-kx[i] * ea[i] - kv[i] * ej[i] + m * pr[4][i] for i in range(3))

        nF = norm(F)
        if nF < SE3_SINGULAR_TOLERANCE * m * g:
            raise SingularityError(
                f"singular SE(3) command at t = {t:.4f} s: desired force |F| = {nF:.3g} N (free fall)", t=t
            )
        b3c, db3c, ddb3c = unit_with_derivatives(F, dF, ddF, nF)

        cy, sy = math.cos(psi_r), math.sin(psi_r)
        b1d = (cy, sy, 0.0)
        db1d = (-sy * dpsi_r, cy * dpsi_r, 0.0)
        ddb1d = (-sy * ddpsi_r - cy * (dpsi_r * dpsi_r), cy * ddpsi_r - sy * (dpsi_r * dpsi_r), 0.0)
        C = cross(b3c, b1d)
        dC = add(cross(db3c, b1d), cross(b3c, db1d))
        ddC = add(cross(ddb3c, b1d), scale(2.0, cross(db3c, db1d)), cross(b3c, ddb1d))
        nC = norm(C)
        if nC < SE3_SINGULAR_TOLERANCE:
            raise SingularityError(
                f"singular SE(3) command at t = {t:.4f} s: thrust axis parallel to the heading b1d", t=t
            )
        b2c, db2c, ddb2c = unit_with_derivatives(C, dC, ddC, nC)
        b1c = cross(b2c, b3c)
        db1c = add(cross(db2c, b3c), cross(b2c, db3c))
        ddb1c = add(cross(ddb2c, b3c), scale(2.0, cross(db2c, db3c)), cross(b2c, ddb3c))

        # W_c = vee(R_c^T R_c'), W_c' its derivative: W_cx = b3c.b2c', W_cy = b1c.b3c', W_cz = b2c.b1c'.
        Wc = (dot(b3c, db2c), dot(b1c, db3c), dot(b2c, db1c))
        dWc = (dot(db3c, db2c) + dot(b3c, ddb2c), dot(db1c, db3c) + dot(b1c, ddb3c), dot(db2c, db1c) + dot(b2c, ddb1c))

        # e_R = vee(A - A^T) / 2 with A = R_c^T R, A_ij = b_ic . R_j.
        Rc = (b1c, b2c, b3c)
        A = [[dot(Rc[i], Rcols[j]) for j in range(3)] for i in range(3)]
        eR = (0.5 * (A[2][1] - A[1][2]), 0.5 * (A[0][2] - A[2][0]), 0.5 * (A[1][0] - A[0][1]))
        # R^T R_c x = A^T x.
        WcB = tuple(A[0][j] * Wc[0] + A[1][j] * Wc[1] + A[2][j] * Wc[2] for j in range(3))
        dWcB = tuple(A[0][j] * dWc[0] + A[1][j] * dWc[1] + A[2][j] * dWc[2] for j in range(3))
        eW = sub(W, WcB)

        ff = sub(cross(W, WcB), dWcB)  # hat(W) R^T R_c W_c - R^T R_c W_c'
        kR, kW = self.k_R, self.k_W
        if p.inertia_is_diagonal:
            IW = (Ixx * W[0], Iyy * W[1], Izz * W[2])
            Iff = (Ixx * ff[0], Iyy * ff[1], Izz * ff[2])
        else:  # the full tensor about the COM, body frame
            Imat = p.inertia.tolist()
            IW, Iff = matvec(Imat, W), matvec(Imat, ff)
        gyro = cross(W, IW)
        tau = tuple(-kR[i] * eR[i] - kW[i] * eW[i] + gyro[i] - Iff[i] for i in range(3))
        Minv = p.mixer_inverse.tolist()
        wrench = (u, *tau)
        forces = np.array([sum(Minv[i][k] * wrench[k] for k in range(4)) for i in range(4)])
        return Command(rotor_forces=forces, thrust=u, torque=np.array(tau), thrust_rate=u_dot)
