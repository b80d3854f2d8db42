"""An example user controller for ``quadfl run/compare --controller scripts/example_controller.py:ExamplePD``.

It shows the whole contract of :class:`quadfl.Controller` (every name it uses is imported from ``quadfl``):

* the constructor is called as ``ExamplePD(params=..., gains=...)`` with the vehicle's parameters
  (:class:`quadfl.QuadParams`: mass, inertia, g, mixer) and the scenario's gains
  (:class:`quadfl.Gains`; this controller ignores them and uses its own);
* ``name`` labels the logs and the comparison table;
* ``reset()`` restores the internal state (here an altitude-error integral) before each run;
* ``step(t, state, ref, dt)`` returns a :class:`quadfl.Command` for [t, t + dt).

The law is a plain cascaded PD: a desired thrust vector F = m (p_r'' + g k - k_p e - k_d e'), the
thrust u = F . R k, Euler-angle setpoints from F, and body torques from an attitude PD. It tracks
gentle trajectories; it makes no claim beyond being a readable template.

``ExamplePDBatched`` (below) is the same law for batches (``batched = True``: ``step`` on arrays with
a leading N axis), which ``quadfl sweep`` and ``quadfl compare`` run on ``mujoco.batch``:
``quadfl compare --controllers paper scripts/example_controller.py:ExamplePDBatched --out out/cmp``.
"""

from __future__ import annotations

import math

import numpy as np

from quadfl import Command, Gains, QuadParams, QuadState, ReferenceSample, command_from_wrench, euler_jacobian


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


class ExamplePDBatched:
    """The same cascaded PD as :class:`ExamplePD`, written for batches (``batched = True``).

    ``quadfl sweep`` and ``quadfl compare`` then run it on ``mujoco.batch``, N simulations per
    ``step`` call: every state field has a leading N axis (``state.position`` (N, 3),
    ``state.rotation`` (N, 3, 3)), ``ref.position`` is (N, 5, 3) and ``ref.yaw`` (N, 3), and the
    command's ``rotor_forces`` must be (N, 4). ``quadfl run`` steps it as a batch of one. Written
    element by element (no matrix products, which may sum in another order for another N), each
    simulation of a batch equals its single run bit for bit.
    """

    name = "example-pd-batched"
    batched = True

    def __init__(self, params: QuadParams, gains: Gains):
        self.params = params
        self.kp, self.kd, self.ki_z = 2.0, 2.5, 0.2
        self.k_att, self.k_rate = 25.0, 8.0
        self.reset()

    def reset(self) -> None:
        self.z_integral = 0.0  # becomes an (N,) array at the first step

    def step(self, t: float, state: QuadState, ref: ReferenceSample, dt: float) -> Command:
        m, g = self.params.mass, self.params.g
        e = state.position - ref.position[:, 0]  # (N, 3)
        ev = state.velocity - ref.position[:, 1]
        a = ref.position[:, 2] - self.kp * e - self.kd * ev
        fx, fy, fz = m * a[:, 0], m * a[:, 1], m * ((a[:, 2] - self.ki_z * self.z_integral) + g)
        phi, theta, psi = state.attitude[:, 0], state.attitude[:, 1], state.attitude[:, 2]
        sf, cf, st, ct, sp, cp = np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta), np.sin(psi), np.cos(psi)
        thrust = fx * st + fy * (-ct * sf) + fz * (ct * cf)  # F . R k
        norm = np.sqrt(fx * fx + fy * fy + fz * fz)
        # Euler-angle setpoints from R k = F / |F|, then the attitude PD on (phi, theta, psi).
        acc = [
            -self.k_att * (state.attitude[:, 0] - np.arctan2(-fy, fz)) - self.k_rate * state.attitude_rate[:, 0],
            -self.k_att * (state.attitude[:, 1] - np.arcsin(fx / norm)) - self.k_rate * state.attitude_rate[:, 1],
            -self.k_att * (state.attitude[:, 2] - ref.yaw[:, 0])
            - self.k_rate * (state.attitude_rate[:, 2] - ref.yaw[:, 1]),
        ]
        # omega_B' ~ J(alpha) alpha''_c (eq. 2; J' alpha' and gyroscopic terms neglected), times I.
        inertia = self.params.inertia_diag
        torque = np.stack(
            [
                inertia[0] * (cp * ct * acc[0] + sp * acc[1]),
                inertia[1] * (-ct * sp * acc[0] + cp * acc[1]),
                inertia[2] * (st * acc[0] + acc[2]),
            ],
            axis=-1,
        )
        self.z_integral = self.z_integral + e[:, 2] * dt
        # Rotor forces through B^-1 (the inverse of eq. 1), summed term by term.
        binv = self.params.mixer_inverse
        wrench = (thrust, torque[:, 0], torque[:, 1], torque[:, 2])
        forces = np.stack(
            [
                binv[i, 0] * wrench[0] + binv[i, 1] * wrench[1] + binv[i, 2] * wrench[2] + binv[i, 3] * wrench[3]
                for i in range(4)
            ],
            axis=-1,
        )
        return Command(rotor_forces=forces, thrust=thrust, torque=torque)
