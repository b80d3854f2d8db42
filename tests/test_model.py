"""models/quadrotor.xml against the one home of the parameters (quadfl.model.params, Table 1, eq. 1)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from quadfl.model.params import PAPER_PARAMS, QuadParams
from quadfl.model.template import load_model

P = PAPER_PARAMS


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return load_model()


def test_table1_values():
    assert (P.mass, P.Ixx, P.Iyy, P.Izz, P.g, P.c, P.arm_length) == (2.0, 1.2416, 1.2416, 2.4832, 9.81, 0.01, 0.20)


def test_mass_inertia_gravity_integrator(model):
    body = model.body("quad")
    assert body.mass[0] == P.mass
    np.testing.assert_array_equal(body.inertia, P.inertia_diag)
    np.testing.assert_array_equal(body.ipos, 0.0)  # COM at the body origin: qpos[:3] is p
    np.testing.assert_array_equal(body.iquat, [1, 0, 0, 0])  # principal axes = body axes
    np.testing.assert_array_equal(model.opt.gravity, [0, 0, -P.g])
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert model.opt.density == 0 and model.opt.viscosity == 0
    # visual geoms add no mass: total mass is the explicit inertial
    assert mujoco.mj_getTotalmass(model) == P.mass
    assert np.all(model.geom_contype == 0) and np.all(model.geom_conaffinity == 0)


def test_rotor_sites_and_gear(model):
    for i in range(4):
        site = model.site(f"thrust{i + 1}")
        np.testing.assert_allclose(site.pos, P.rotor_positions[i], rtol=0, atol=1e-15)
        np.testing.assert_array_equal(site.quat, [1, 0, 0, 0])  # thrust along body z
        act = model.actuator(i)
        assert act.name == f"rotor{i + 1}"
        assert act.trntype == mujoco.mjtTrn.mjTRN_SITE and act.trnid[0] == site.id
        np.testing.assert_array_equal(act.gear, [0, 0, 1, 0, 0, P.rotor_yaw_signs[i] * P.c])
        assert act.ctrllimited == 0  # the paper's law asks for any force, including negative


def test_wrench_equals_eq1(model):
    """The net body wrench MuJoCo applies for each unit rotor force equals the column of eq. (1)."""
    data = mujoco.MjData(model)
    mujoco.mj_resetData(model, data)
    model.opt.gravity[:] = 0.0
    try:
        columns = []
        for i in range(4):
            data.ctrl[:] = 0.0
            data.ctrl[i] = 1.0
            mujoco.mj_forward(model, data)
            # qfrc_actuator of a free joint at the origin, identity attitude: (force_W, torque_B)
            f, tau = data.qfrc_actuator[:3], data.qfrc_actuator[3:6]
            columns.append([f[2], *tau])
            np.testing.assert_allclose(f[:2], 0.0, atol=1e-15)
        np.testing.assert_allclose(np.array(columns).T, P.mixer, rtol=0, atol=1e-15)
    finally:
        model.opt.gravity[:] = [0, 0, -P.g]


def test_mixer_rank_and_inverse():
    assert np.linalg.matrix_rank(P.mixer) == 4  # the Skydio-X2 class of gear-sign bug would drop this
    np.testing.assert_allclose(P.mixer @ P.mixer_inverse, np.eye(4), atol=1e-14)
    f = np.array([1.0, 2.0, 3.0, 4.0])
    w = P.wrench(f)
    np.testing.assert_allclose(P.rotor_forces(w[0], w[1:]), f, atol=1e-12)
    # hand-checked eq. (1): u = 10, tau_x = l (f4 - f2), tau_y = l (f3 - f1), tau_z = c (-f1 + f2 - f3 + f4)
    np.testing.assert_allclose(w, [10.0, 0.2 * 2, 0.2 * 2, 0.01 * 2], atol=1e-15)


def test_hover_keyframe_holds(model):
    data = mujoco.MjData(model)
    key = model.key("hover")
    np.testing.assert_allclose(key.ctrl, P.hover_thrust / 4, rtol=0, atol=1e-12)
    mujoco.mj_resetDataKeyframe(model, data, key.id)
    for _ in range(500):
        mujoco.mj_step(model, data)
    np.testing.assert_allclose(data.qvel, 0.0, atol=1e-12)
    np.testing.assert_allclose(data.qpos, key.qpos, atol=1e-12)


def test_no_warnings_under_random_control(model):
    """Menagerie-style: step under pseudorandom control and fail on any MuJoCo warning."""
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    for _ in range(1000):
        data.ctrl[:] = P.hover_thrust / 4 + rng.normal(0, 2, 4)
        mujoco.mj_step(model, data)
    assert all(w.number == 0 for w in data.warning)


def test_params_validation():
    with pytest.raises(ValueError, match="mass"):
        QuadParams(mass=-1.0)
