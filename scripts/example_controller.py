"""An example user controller for ``quadfl run/compare --controller scripts/example_controller.py:ExamplePD``.

It shows the whole contract of :class:`quadfl.control_api.Controller`:

* the constructor is called as ``ExamplePD(params=..., gains=...)`` with the vehicle's parameters
  (:class:`quadfl.params.QuadParams`: mass, inertia, g, mixer) and the scenario's gains
  (:class:`quadfl.gains.Gains`; this controller ignores them and uses its own);
* ``name`` labels the logs and the comparison table;
* ``reset()`` restores the internal state (here an altitude-error integral) before each run;
* ``step(t, state, ref, dt)`` returns a :class:`quadfl.control_api.Command` for [t, t + dt).

The law is a plain cascaded PD: a desired thrust vector F = m (p_r'' + g k - k_p e - k_d e'), the
thrust u = F . R k, Euler-angle setpoints from F, and body torques from an attitude PD. It tracks
gentle trajectories; it makes no claim beyond being a readable template.
"""

from __future__ import annotations

import math

import numpy as np

from quadfl.control_api import Command, command_from_wrench
from quadfl.gains import Gains
from quadfl.kinematics import euler_jacobian
from quadfl.params import QuadParams
from quadfl.reference import ReferenceSample
from quadfl.state import QuadState


class ExamplePD:
    name = "example-pd"

    def __init__(self, params: QuadParams, gains: Gains):
        self.params = params
        self.kp, self.kd, self.ki_z = 2.0, 2.5, 0.2  # position loop [1/s^2], [1/s], [1/s^3]
        self.k_att, self.k_rate = 25.0, 8.0  # attitude loop [1/s^2], [1/s]
        self.reset()

    def reset(self) -> None:
        self.z_integral = 0.0  # int (p_z - p_rz) dt [m s]

    def step(self, t: float, state: QuadState, ref: ReferenceSample, dt: float) -> Command:
        m, g = self.params.mass, self.params.g
        e = state.position - ref.position[0]  # position error, world frame [m]
        ev = state.velocity - ref.position[1]  # velocity error [m/s]
        a = ref.position[2] - self.kp * e - self.kd * ev  # commanded acceleration [m/s^2]
        a[2] -= self.ki_z * self.z_integral
        F = m * (a + np.array([0.0, 0.0, g]))  # desired thrust vector [N]
        phi, theta, psi = state.attitude
        b3 = np.array([math.sin(theta), -math.cos(theta) * math.sin(phi), math.cos(theta) * math.cos(phi)])  # R k
        thrust = float(F @ b3)
        nF = float(np.linalg.norm(F))
        # Setpoints from R k = (sin th, -cos th sin phi, cos th cos phi) = F / |F|.
        alpha_d = np.array([math.atan2(-F[1], F[2]), math.asin(F[0] / nF), ref.yaw[0]])
        rate_d = np.array([0.0, 0.0, ref.yaw[1]])
        accel = -self.k_att * (state.attitude - alpha_d) - self.k_rate * (state.attitude_rate - rate_d)
        # alpha'' -> body angular acceleration (omega_B = J alpha'; J' alpha' and gyroscopic terms neglected).
        torque = self.params.inertia_diag * (euler_jacobian(state.attitude) @ accel)  # body torques [N m]
        self.z_integral += float(e[2]) * dt
        return command_from_wrench(thrust, torque, self.params)
