"""Plant agreement: MuJoCo (models/quadrotor.xml, quaternion RK4) against eqs. (1), (3), (4)
integrated by RK4 in Euler angles, for the same held rotor-force sequence.

This validates the MJCF against the paper's model. Both integrators are 4th order, so apart from
rounding the gap is RK4 truncation error ~ C dt^4: the test checks the size at dt = 1 ms and that
the gap falls by ~2^4 when dt halves (where truncation dominates rounding).
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from quadfl.model.dynamics import state_derivative
from quadfl.model.kinematics import euler_jacobian, euler_jacobian_dot, wrap_angle
from quadfl.model.params import PAPER_PARAMS as P
from quadfl.model.state import QuadState
from quadfl.sim.metrics import tilt_angle
from quadfl.sim.plant import AnalyticPlant, MujocoPlant

START_STATES = {
    "at rest": QuadState(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)),
    "with velocity": QuadState(np.array([1.0, 2.0, 3.0]), np.array([1.0, -2.0, 0.5]), np.zeros(3), np.zeros(3)),
    "with angular velocity": QuadState(np.zeros(3), np.zeros(3), np.zeros(3), np.array([0.5, -0.4, 0.8])),
    "arbitrary": QuadState(
        np.array([0.3, -0.2, 1.0]), np.array([1.0, -2.0, 0.5]), np.array([0.2, -0.3, 0.5]), np.array([0.5, -0.4, 0.8])
    ),
}


def _forces(seed: int, n_segments: int = 20) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.normal(P.hover_thrust / 4, 8.0, (n_segments, 4))  # up to ~ +-25 N: large torques


def _run_both(x0: QuadState, dt: float, horizon: float, seed: int = 2):
    segments = _forces(seed)
    n = int(round(horizon / dt))
    mj, an = MujocoPlant(dt), AnalyticPlant(dt, P)
    mj.reset(x0)
    an.reset(x0)
    gap = np.zeros(12)
    max_tilt = 0.0
    for k in range(n):
        f = segments[min(int(k * dt / horizon * len(segments)), len(segments) - 1)]
        mj.step(f)
        an.step(f)
        xa, xb = mj.measure().as_vector(), an.measure().as_vector()
        diff = xa - xb
        # MuJoCo's phi is read in (-pi, pi] (only yaw is unwrapped); past 90 deg of tilt the analytic
        # phi runs on, so compare angles modulo 2 pi (the same rotation).
        diff[6:9] = wrap_angle(diff[6:9])
        gap = np.maximum(gap, np.abs(diff))
        max_tilt = max(max_tilt, float(tilt_angle(xb[6:9])))
    return gap.reshape(4, 3).max(axis=1), max_tilt


@pytest.mark.parametrize("name", list(START_STATES))
def test_accelerations_agree_at_t0_to_machine_precision(name):
    """MuJoCo's qacc at the start state equals eqs. (3)-(4) for the same rotor forces."""
    x0 = START_STATES[name]
    f = _forces(7)[0]
    mj = MujocoPlant(0.001)
    mj.reset(x0)
    mj.data.ctrl[:] = f
    mujoco.mj_forward(mj.model, mj.data)
    w = P.wrench(f)
    xdot = state_derivative(x0.as_vector(), w[0], w[1:], P)
    np.testing.assert_allclose(mj.data.qacc[:3], xdot[3:6], rtol=0, atol=1e-12)  # p'' [m/s^2]
    # MuJoCo's angular qacc is omega_B' = J alpha'' + J' alpha'
    a, ad, add = x0.attitude, x0.attitude_rate, xdot[9:12]
    omega_dot = euler_jacobian(a) @ add + euler_jacobian_dot(a, ad) @ ad
    np.testing.assert_allclose(mj.data.qacc[3:6], omega_dot, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", list(START_STATES))
def test_trajectories_agree_to_integration_precision(name):
    """3 s of random held forces with tilts beyond 45 deg: gap ~ RK4 truncation at dt = 1 ms.

    Tolerances: the two RK4s differ in their coordinates (quaternion vs Euler angles), so their
    truncation errors differ, ~ C dt^4 with C of the order of the 5th derivative of the motion
    (|alpha'| ~ 3 rad/s, so C ~ 3^5 ~ 250): 250 * 1e-12 * 3 s ~ 8e-10; 1e-9 leaves rounding room.
    """
    gap, max_tilt = _run_both(START_STATES[name], 0.001, 3.0)
    assert max_tilt > np.radians(45.0), "the test must exercise large attitudes"
    position, velocity, attitude, rates = gap
    assert position < 1e-9, gap
    assert velocity < 1e-9, gap
    assert attitude < 1e-9, gap
    assert rates < 1e-9, gap


def test_gap_is_fourth_order_in_dt():
    """Halving dt divides the gap by ~16: it is truncation error of two 4th-order schemes, not a
    modelling difference (which would not shrink)."""
    x0 = START_STATES["arbitrary"]
    coarse, _ = _run_both(x0, 0.02, 2.0)
    fine, _ = _run_both(x0, 0.01, 2.0)
    ratio = coarse.max() / fine.max()
    assert 10.0 < ratio < 25.0, (coarse, fine, ratio)
