"""QuadState's sensor-side fields: rotation R_WB, quaternion (w, x, y, z), body rates omega_B."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from quadfl.control.api import Command
from quadfl.model.kinematics import euler_jacobian, quat_from_euler, rotation_matrix
from quadfl.model.params import PAPER_PARAMS as P
from quadfl.model.state import QuadState
from quadfl.scenario.format import parse_scenario
from quadfl.sim.plant import MujocoPlant
from quadfl.sim.run.simulate import simulate


def test_fields_follow_the_euler_angles_single_and_batch():
    rng = np.random.default_rng(0)
    a, ad = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    batch = QuadState(np.zeros((5, 3)), np.zeros((5, 3)), a, ad)
    np.testing.assert_allclose(batch.rotation, rotation_matrix(a), atol=1e-15)
    np.testing.assert_allclose(batch.quaternion, quat_from_euler(a), atol=1e-15)
    np.testing.assert_allclose(batch.body_rate, np.einsum("nij,nj->ni", euler_jacobian(a), ad), atol=1e-15)
    for i in range(5):
        one = QuadState(np.zeros(3), np.zeros(3), a[i], ad[i])
        np.testing.assert_allclose(one.rotation, batch.rotation[i], atol=1e-15)
        np.testing.assert_allclose(one.quaternion, batch.quaternion[i], atol=1e-15)
        np.testing.assert_allclose(one.body_rate, batch.body_rate[i], atol=1e-15)
    # dataclasses.replace derives them again from the new angles.
    moved = replace(one, attitude=np.zeros(3), attitude_rate=np.zeros(3))
    np.testing.assert_array_equal(moved.rotation, np.eye(3))
    np.testing.assert_array_equal(moved.body_rate, np.zeros(3))


def test_mujoco_plant_reports_the_free_joints_quaternion_and_rates():
    plant = MujocoPlant(0.001)
    plant.reset(QuadState(np.zeros(3), np.zeros(3), np.array([0.2, 1.5707, -2.5]), np.array([0.3, -0.1, 0.2])))
    s = plant.measure()
    q = plant.data.qpos[3:7] / np.linalg.norm(plant.data.qpos[3:7])
    np.testing.assert_array_equal(s.quaternion, q)
    np.testing.assert_array_equal(s.body_rate, plant.data.qvel[3:6])
    np.testing.assert_allclose(s.rotation, plant.data.xmat[plant.body_id].reshape(3, 3), atol=1e-15)


class GeometricAttitude:
    """A user's controller written as flight stacks write them: R and omega_B, no Euler angles.

    Thrust vector F = m (p_r'' + g k - kp e - kd e'), b3_d = F/|F|, heading from psi_r;
    tau = -kR e_R - kW omega_B + omega_B x I omega_B, e_R = vee(R_d^T R - R^T R_d) / 2.
    """

    name = "geometric-attitude"

    def __init__(self, params, gains=None):
        self.params, self.gains = params, gains

    def reset(self):
        pass

    def step(self, t, state, ref, dt):
        m, g, I = self.params.mass, self.params.g, self.params.inertia
        e, ev = state.position - ref.position[0], state.velocity - ref.position[1]
        F = m * (ref.position[2] + np.array([0.0, 0.0, g]) - 2.0 * e - 3.0 * ev)
        R, w = state.rotation, state.body_rate
        b3 = F / np.linalg.norm(F)
        b1c = np.array([np.cos(ref.yaw[0]), np.sin(ref.yaw[0]), 0.0])
        b2 = np.cross(b3, b1c)
        b2 /= np.linalg.norm(b2)
        Rd = np.column_stack([np.cross(b2, b3), b2, b3])
        E = 0.5 * (Rd.T @ R - R.T @ Rd)
        eR = np.array([E[2, 1], E[0, 2], E[1, 0]])
        tau = I @ (-36.0 * eR - 12.0 * w) + np.cross(w, I @ w)
        u = float(F @ R[:, 2])
        return Command(rotor_forces=self.params.rotor_forces(u, tau), thrust=u, torque=tau)


def test_a_geometric_controller_on_rotation_and_body_rate_turns_past_two_radians():
    """A new user's case: yaw to 3 rad (where an Euler PD written as tau = I alpha''_c fails)."""
    sc = parse_scenario(
        {
            "name": "yaw3",
            "duration": 4.0,
            "dt": 0.001,
            "gains": "CG1",
            "initial": {"position": [0, 0, 1]},
            "reference": {"x": "0", "y": "0", "z": "1", "yaw": "3.0"},
        }
    )
    log = simulate(sc, "mujoco", controller=GeometricAttitude(P))
    assert log.metadata["status"] == "completed"
    assert abs(log.attitude[-1, 2] - 3.0) < 1e-3 and np.abs(log.position[-1] - [0, 0, 1]).max() < 1e-3
