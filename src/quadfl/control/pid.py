"""Cascaded PID: position PID -> thrust vector -> Euler-angle setpoint -> attitude PD -> body torques.

The industry default (the structure of PX4 / ArduPilot multicopter controllers, without their
limits and filters):

* position loop, world frame:  a_c = p_r'' - K_d e_v - K_p e_p - K_i int(e_p) dt   (anti-windup clamp)
* thrust vector F = m (a_c + g e3); thrust u = F . R e3 (the component along the body z axis);
* attitude setpoint from F by the exact inverse of R k = (sin th, -cos th sin phi, cos th cos phi):
  theta_d = asin(F_x / |F|), phi_d = atan2(-F_y, F_z), psi_d = psi_r;
* attitude loop: PD on the Euler angles, alpha''_c = -k_R e - k_W (alpha' - alpha'_d) with
  e = alpha - alpha_d (wrapped) and alpha'_d = (0, 0, psi_r'), mapped to body axes by the Euler
  Jacobian: tau = I J(alpha) alpha''_c (in the XYZ convention the body axes are turned by psi from
  the axes of phi and theta, so J is needed even near level). No angular-acceleration feedforward,
  no J' or gyroscopic compensation -- unlike eq. (7), which cancels them exactly.

Tuning (comparable to the paper's gains, see :mod:`quadfl.control.tuning`): the position PD
part has the slow pole pair of eq. (15), s^2 + a1 s + a0, and the integrator adds a pole at
s = -a_i with a_i = sqrt(a0) / 4 (slow enough not to reshape the response):
(s^2 + a1 s + a0)(s + a_i) gives K_d = a1 + a_i, K_p = a0 + a1 a_i, K_i = a0 a_i. The attitude
PD has the fast pair (k_W = b1, k_R = b0) for roll and pitch and the paper's yaw gains for yaw.
The integral is clamped to +-``integral_limit`` [m s] per axis (anti-windup).
"""

from __future__ import annotations

import math

import numpy as np

from quadfl.control.api import Command
from quadfl.control.gains import Gains
from quadfl.control.tuning import cascade_from_gains
from quadfl.errors import SingularityError
from quadfl.model.kinematics import Trig, euler_jacobian_rows, matvec, thrust_direction_components, wrap_angle
from quadfl.model.params import QuadParams
from quadfl.model.state import QuadState
from quadfl.trajectory.reference import ReferenceSample

__all__ = ["CascadedPID"]


class CascadedPID:
    """Cascaded PID tracking controller (one vehicle). State: the position-error integral."""

    name = "pid"

    def __init__(self, params: QuadParams, gains: Gains, integral_limit: float = 0.5):
        self.params = params
        self.gains = gains
        design = cascade_from_gains(gains)
        a1, a0 = design.position
        ai = np.sqrt(a0) / 4.0
        self.k_d = tuple(float(x) for x in a1 + ai)  # [1/s]
        self.k_p = tuple(float(x) for x in a0 + a1 * ai)  # [1/s^2]
        self.k_i = tuple(float(x) for x in a0 * ai)  # [1/s^3]
        b1, b0 = design.attitude
        y1, y0 = design.yaw
        self.k_R = (b0, b0, y0)  # [1/s^2]
        self.k_W = (b1, b1, y1)  # [1/s]
        self.integral_limit = float(integral_limit)
        self.reset()

    def reset(self) -> None:
        self.integral = [0.0, 0.0, 0.0]  # int(p - p_r) dt [m s]

    def step(self, t: float, state: QuadState, ref: ReferenceSample, dt: float) -> Command:
        prm = self.params
        m, g = prm.mass, prm.g
        pos = np.asarray(state.position, float).tolist()
        vel = np.asarray(state.velocity, float).tolist()
        alpha = np.asarray(state.attitude, float).tolist()
        ad = np.asarray(state.attitude_rate, float).tolist()
        pr = np.asarray(ref.position, float).tolist()
        psi_r, dpsi_r, _ = np.asarray(ref.yaw, float).tolist()

        e = [pos[i] - pr[0][i] for i in range(3)]
        ev = [vel[i] - pr[1][i] for i in range(3)]
        a_c = [pr[2][i] - self.k_d[i] * ev[i] - self.k_p[i] * e[i] - self.k_i[i] * self.integral[i] for i in range(3)]
        F = (m * a_c[0], m * a_c[1], m * (a_c[2] + g))
        nF = math.sqrt(F[0] * F[0] + F[1] * F[1] + F[2] * F[2])
        if nF < 1e-6 * m * g:
            raise SingularityError(f"singular PID command at t = {t:.4f} s: desired thrust vector ~ 0 (free fall)", t=t)
        c = Trig(*alpha)
        b3 = thrust_direction_components(c)
        u = F[0] * b3[0] + F[1] * b3[1] + F[2] * b3[2]

        theta_d = math.asin(max(-1.0, min(1.0, F[0] / nF)))
        phi_d = math.atan2(-F[1], F[2])
        err = (wrap_angle(alpha[0] - phi_d), wrap_angle(alpha[1] - theta_d), wrap_angle(alpha[2] - psi_r))
        # PD on the Euler angles -> commanded alpha''; rotated into body axes by J (omega' ~ J alpha'').
        acc = tuple(-self.k_R[i] * err[i] - self.k_W[i] * (ad[i] - (dpsi_r if i == 2 else 0.0)) for i in range(3))
        w_dot = matvec(euler_jacobian_rows(c), acc)
        if prm.inertia_is_diagonal:
            I = (prm.Ixx, prm.Iyy, prm.Izz)
            tau = tuple(I[i] * w_dot[i] for i in range(3))
        else:  # the full tensor about the COM, body frame
            tau = matvec(prm.inertia.tolist(), w_dot)

        lim = self.integral_limit
        for i in range(3):
            self.integral[i] = min(lim, max(-lim, self.integral[i] + e[i] * dt))
        # Inverse of eq. (1), f = B^-1 (u, tau), summed term by term (as quadfl.sim.engine.kernels.pid_law; a
        # matrix product may use another summation order or FMA).
        Minv = prm.mixer_inverse.tolist()
        wrench = (u, *tau)
        forces = np.array([sum(Minv[i][k] * wrench[k] for k in range(4)) for i in range(4)])
        return Command(rotor_forces=forces, thrust=u, torque=np.array(tau))
