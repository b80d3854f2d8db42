"""Kinematics of the paper against independent references (scipy, MuJoCo, finite differences)."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from quadfl.model import kinematics as kin

RNG = np.random.default_rng(42)
ALPHAS = np.column_stack(
    [RNG.uniform(-math.pi, math.pi, 50), RNG.uniform(-1.5, 1.5, 50), RNG.uniform(-math.pi, math.pi, 50)]
)
RATES = RNG.normal(0, 2, (50, 3))


def test_rotation_matrix_is_paper_matrix_and_scipy_intrinsic_xyz():
    R = kin.rotation_matrix(ALPHAS)
    np.testing.assert_allclose(R, Rotation.from_euler("XYZ", ALPHAS).as_matrix(), atol=1e-14)
    # product form Rx Ry Rz written out independently
    for a, Ra in zip(ALPHAS[:5], R[:5]):
        f, t, p = a
        Rx = np.array([[1, 0, 0], [0, math.cos(f), -math.sin(f)], [0, math.sin(f), math.cos(f)]])
        Ry = np.array([[math.cos(t), 0, math.sin(t)], [0, 1, 0], [-math.sin(t), 0, math.cos(t)]])
        Rz = np.array([[math.cos(p), -math.sin(p), 0], [math.sin(p), math.cos(p), 0], [0, 0, 1]])
        np.testing.assert_allclose(Ra, Rx @ Ry @ Rz, atol=1e-14)
    np.testing.assert_allclose(kin.thrust_direction(ALPHAS), R[..., :, 2], atol=1e-15)


def test_quaternion_matches_mujoco_and_small_exact_cases():
    q = kin.quat_from_euler(ALPHAS)
    for a, qa in zip(ALPHAS, q):
        qm = np.zeros(4)
        mujoco.mju_euler2Quat(qm, a, "xyz")  # lower case = intrinsic in MuJoCo
        qm *= np.sign(qm[0])
        np.testing.assert_allclose(qa, qm, atol=1e-14)
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, qa)
        np.testing.assert_allclose(mat.reshape(3, 3), kin.rotation_matrix(a), atol=1e-14)
    # exact: 90 deg about x, y, z
    s = math.sqrt(0.5)
    np.testing.assert_allclose(kin.quat_from_euler([math.pi / 2, 0, 0]), [s, s, 0, 0], atol=1e-16)
    np.testing.assert_allclose(kin.quat_from_euler([0, math.pi / 2, 0]), [s, 0, s, 0], atol=1e-16)
    np.testing.assert_allclose(kin.quat_from_euler([0, 0, math.pi / 2]), [s, 0, 0, s], atol=1e-16)


@settings(max_examples=200, deadline=None)
@given(
    st.floats(-math.pi + 1e-9, math.pi - 1e-9),
    st.floats(-math.pi / 2 + 1e-6, math.pi / 2 - 1e-6),
    st.floats(-math.pi + 1e-9, math.pi - 1e-9),
)
def test_euler_quaternion_round_trip(phi, theta, psi):
    a = np.array([phi, theta, psi])
    back = kin.euler_from_quat(kin.quat_from_euler(a))
    # conditioning of asin near |theta| = pi/2 costs digits: 1e-7 rad covers theta within 1e-6 of it
    np.testing.assert_allclose(kin.wrap_angle(back - a), 0.0, atol=1e-7)
    # -q is the same rotation
    np.testing.assert_allclose(kin.wrap_angle(kin.euler_from_quat(-kin.quat_from_euler(a)) - a), 0.0, atol=1e-7)


def test_scalar_and_array_forms_agree():
    q = kin.quat_from_euler(ALPHAS)
    arr = kin.euler_from_quat(q)
    for qi, ai in zip(q, arr):
        np.testing.assert_allclose(kin.euler_components_from_quat(*map(float, qi)), ai, atol=1e-15)


def test_yaw_unwrap_past_pi():
    """A vehicle spinning about z through +-pi keeps a continuous yaw (the convention of the runner)."""
    true_yaw = np.linspace(0.0, 4.5 * math.pi, 400)  # passes +pi, 3 pi ... several times
    previous = 0.0
    measured = []
    for psi in true_yaw:
        raw = kin.euler_from_quat(kin.quat_from_euler([0.1, -0.2, psi]))[2]
        assert -math.pi <= raw <= math.pi
        previous = kin.unwrap_near(raw, previous)
        measured.append(previous)
    np.testing.assert_allclose(measured, true_yaw, atol=1e-12)
    # and backwards through -pi
    assert kin.unwrap_near(math.pi - 0.01, -math.pi + 0.01) == pytest.approx(-math.pi - 0.01)


def _fd(f, x, dx, h=1e-6):
    return (f(x + h * dx) - f(x - h * dx)) / (2 * h)


def test_H_is_derivative_of_Rk():
    # central differences: error ~ h^2 |d^3(Rk)| <= 1e-12 with h = 1e-6, plus rounding eps/h ~ 1e-10
    for i in range(3):
        e = np.eye(3)[i]
        np.testing.assert_allclose(
            _fd(kin.thrust_direction, ALPHAS, e), kin.thrust_direction_jacobian(ALPHAS)[..., i], atol=1e-9
        )


def test_time_derivatives_of_H_and_J():
    np.testing.assert_allclose(
        _fd(kin.thrust_direction_jacobian, ALPHAS, RATES), kin.thrust_direction_jacobian_dot(ALPHAS, RATES), atol=1e-8
    )
    np.testing.assert_allclose(_fd(kin.euler_jacobian, ALPHAS, RATES), kin.euler_jacobian_dot(ALPHAS, RATES), atol=1e-8)


def test_J_maps_euler_rates_to_body_rates():
    """omega_B from the quaternion derivative, independent of J: q' = q (0, omega_B) / 2."""
    h = 1e-6
    for a, ad in zip(ALPHAS[:20], RATES[:20]):
        q0, q1 = kin.quat_from_euler(a - h * ad), kin.quat_from_euler(a + h * ad)
        q1 = q1 * np.sign(np.dot(q0, q1))
        qdot = (q1 - q0) / (2 * h)
        q = kin.quat_from_euler(a)
        w, x, y, z = q
        # omega_B = 2 conj(q) q'
        conj = np.array([[w, x, y, z], [-x, w, z, -y], [-y, -z, w, x], [-z, y, -x, w]])
        omega = 2 * (conj @ qdot)[1:]
        np.testing.assert_allclose(kin.euler_jacobian(a) @ ad, omega, atol=1e-8)
        np.testing.assert_allclose(kin.euler_rates_from_body_rates(a, omega), ad, atol=1e-7)


def test_N_columns_orthogonal_and_det():
    """The closed-form N^-1 of the controller relies on these facts."""
    h1, h2 = kin.thrust_direction_jacobian(ALPHAS)[..., 0], kin.thrust_direction_jacobian(ALPHAS)[..., 1]
    rk = kin.thrust_direction(ALPHAS)
    np.testing.assert_allclose(np.sum(h1 * h2, -1), 0, atol=1e-15)
    np.testing.assert_allclose(np.sum(h1 * rk, -1), 0, atol=1e-15)
    np.testing.assert_allclose(np.sum(h2 * rk, -1), 0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(h1, axis=-1), np.abs(np.cos(ALPHAS[:, 1])), atol=1e-15)
    N = np.stack([h1, h2, rk], axis=-1)
    np.testing.assert_allclose(np.linalg.det(N), np.cos(ALPHAS[:, 1]), atol=1e-14)
