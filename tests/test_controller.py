"""The control law against an independent matrix transcription of the paper, its equilibrium,
its batch form, its singularities, and eq. (8) on the MuJoCo plant."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from quadfl.control.gains import CG1
from quadfl.control.paper import FeedbackLinearizationController, feedback_linearization_law
from quadfl.errors import SingularityError
from quadfl.model.kinematics import (
    euler_jacobian,
    euler_jacobian_dot,
    euler_rates_from_body_rates,
    thrust_direction,
    thrust_direction_jacobian,
    thrust_direction_jacobian_dot,
)
from quadfl.model.params import PAPER_PARAMS as P
from quadfl.model.state import QuadState
from quadfl.sim.plant import MujocoPlant
from quadfl.trajectory.reference import ReferenceSample, Trajectory

RNG = np.random.default_rng(5)


def _random_case(rng):
    state = QuadState(
        rng.normal(0, 1, 3),
        rng.normal(0, 1, 3),
        np.array([rng.uniform(-1.2, 1.2), rng.uniform(-1.3, 1.3), rng.uniform(-3, 3)]),
        rng.normal(0, 1, 3),
    )
    ref = ReferenceSample(position=rng.normal(0, 1, (5, 3)), yaw=rng.normal(0, 1, 3))
    return state, rng.uniform(5, 40), rng.normal(0, 10), ref


def _matrix_law(state, u, u_dot, ref, gains, params):
    """Eqs. (14), (12), (7) transcribed literally with matrices and a general linear solve."""
    m, I = params.mass, params.inertia
    a, ad = state.attitude, state.attitude_rate
    Rk, H, Hd, J, Jd = (
        thrust_direction(a),
        thrust_direction_jacobian(a),
        thrust_direction_jacobian_dot(a, ad),
        euler_jacobian(a),
        euler_jacobian_dot(a, ad),
    )
    k = np.array([0, 0, 1.0])
    p2 = -params.g * k + Rk * u / m  # eq. (4), z up
    p3 = (H @ ad * u + Rk * u_dot) / m
    e = [state.position - ref.position[0], state.velocity - ref.position[1], p2 - ref.position[2], p3 - ref.position[3]]
    Kd = [np.diag(gains.K[i]) for i in range(4)]
    V = ref.position[4] - Kd[3] @ e[3] - Kd[2] @ e[2] - Kd[1] @ e[1] - Kd[0] @ e[0]
    N = np.column_stack([u * H[:, 0], u * H[:, 1], Rk])
    gamma = np.linalg.solve(N, m * V - Hd @ ad * u - 2 * H @ ad * u_dot)
    k1, k2 = gains.k_psi
    v_psi = ref.yaw[2] - k2 * (ad[2] - ref.yaw[1]) - k1 * (a[2] - ref.yaw[0])
    v = np.array([gamma[0], gamma[1], v_psi])
    tau = I @ J @ v - np.cross(I @ J @ ad, J @ ad) + I @ Jd @ ad
    return gamma[2], v, tau, params.mixer_inverse @ np.concatenate([[u], tau])


def test_law_equals_matrix_transcription_of_the_paper():
    for _ in range(50):
        state, u, u_dot, ref = _random_case(RNG)
        out = feedback_linearization_law(state, u, u_dot, ref, CG1, P)
        v_u, v, tau, f = _matrix_law(state, u, u_dot, ref, CG1, P)
        scale = 1 + np.abs(f).max()
        np.testing.assert_allclose(out.thrust_accel, v_u, rtol=1e-10, atol=1e-9 * scale)
        np.testing.assert_allclose(out.attitude_accel, v, rtol=1e-10, atol=1e-9 * scale)
        np.testing.assert_allclose(out.torque, tau, rtol=1e-10, atol=1e-9 * scale)
        np.testing.assert_allclose(out.rotor_forces, f, rtol=1e-10, atol=1e-9 * scale)


def test_batch_equals_single():
    cases = [_random_case(RNG) for _ in range(16)]
    batch_state = QuadState(
        *(np.stack([getattr(c[0], f) for c in cases]) for f in ("position", "velocity", "attitude", "attitude_rate"))
    )
    ref = ReferenceSample(np.stack([c[3].position for c in cases]), np.stack([c[3].yaw for c in cases]))
    out = feedback_linearization_law(
        batch_state, np.array([c[1] for c in cases]), np.array([c[2] for c in cases]), ref, CG1, P
    )
    for i, (s, u, ud, r) in enumerate(cases):
        single = feedback_linearization_law(s, u, ud, r, CG1, P)
        # math.sin vs np.sin may differ in the last bit
        np.testing.assert_allclose(out.rotor_forces[i], single.rotor_forces, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(out.thrust_accel[i], single.thrust_accel, rtol=1e-12, atol=1e-10)


def test_hover_equilibrium_needs_no_correction():
    state = QuadState(np.array([1.0, 2.0, 3.0]), np.zeros(3), np.array([0, 0, 0.7]), np.zeros(3))
    ref = Trajectory.from_strings("1", "2", "3", "0.7").sample(0.0)
    out = feedback_linearization_law(state, P.hover_thrust, 0.0, ref, CG1, P)
    np.testing.assert_allclose(out.rotor_forces, P.hover_thrust / 4, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.attitude_accel, 0.0, atol=1e-12)
    assert abs(out.thrust_accel) < 1e-12


@pytest.mark.parametrize(
    "attitude, thrust, needle",
    [
        ([0.1, math.pi / 2 - 1e-5, 0.2], 19.62, r"cos\(theta\) = 1e-05"),
        ([0.1, -math.pi / 2 + 2e-4, 0.2], 19.62, r"cos\(theta\) = 0.0002"),
        ([0.1, 0.2, 0.3], 0.0, r"u = 0 N"),
    ],
)
def test_singularity_raises_with_time_and_state(attitude, thrust, needle):
    ctrl = FeedbackLinearizationController(CG1, P)
    ctrl.reset(thrust=thrust)
    state = QuadState(np.array([0.5, -0.5, 1.0]), np.zeros(3), np.array(attitude), np.zeros(3))
    ref = Trajectory.from_strings("0", "0", "1", "0").sample(1.25)
    with pytest.raises(
        SingularityError, match=rf"singular.*t = 1\.2500 s.*{needle}.*p = \[0\.5, -0\.5, 1\.0\].*alpha = "
    ):
        ctrl.compute(1.25, state, ref)


def test_singular_batch_entries_are_flagged_and_finite():
    n = 3
    att = np.array([[0, 0, 0], [0, math.pi / 2, 0], [0, 0.1, 0]], dtype=float)
    state = QuadState(np.zeros((n, 3)), np.zeros((n, 3)), att, np.ones((n, 3)))
    ref = ReferenceSample(np.ones((n, 5, 3)), np.ones((n, 3)))
    out = feedback_linearization_law(state, np.array([19.62, 19.62, 0.0]), np.zeros(n), ref, CG1, P)
    np.testing.assert_array_equal(out.singular, [False, True, True])
    assert np.all(np.isfinite(out.rotor_forces)) and np.all(np.isfinite(out.thrust_accel))


def test_mujoco_attitude_acceleration_equals_v():
    """Eq. (8) on the engine: with the law's forces applied, MuJoCo's alpha'' = v at each sample.

    alpha'' is read from qacc (omega_B' = J alpha'' + J' alpha'), at the instant the forces are
    computed, so no hold error enters: agreement to rounding, relative 1e-9 of |v|.
    """
    tr = Trajectory.from_strings("cos(t)", "sin(t)", "sqrt(t + 0.1)", "sin(t + 0.1)/(t + 0.1)")
    plant = MujocoPlant(0.001)
    plant.reset(QuadState(np.array([0.0, -1.0, 0.0]), np.zeros(3), np.zeros(3), np.zeros(3)))
    ctrl = FeedbackLinearizationController(CG1, P)
    worst = 0.0
    for k in range(1500):
        t = k * 0.001
        state = plant.measure()
        out = ctrl.step(t, state, tr.sample(t), 0.001)
        plant.data.ctrl[:] = out.rotor_forces
        if k % 50 == 0:
            mujoco.mj_forward(plant.model, plant.data)
            a, ad = state.attitude, state.attitude_rate
            alpha_ddot = euler_rates_from_body_rates(a, plant.data.qacc[3:6] - euler_jacobian_dot(a, ad) @ ad)
            worst = max(
                worst, float(np.abs(alpha_ddot - out.attitude_accel).max() / (1 + np.abs(out.attitude_accel).max()))
            )
        mujoco.mj_step(plant.model, plant.data)
    assert worst < 1e-9
