"""The MuJoCo side of the rotor-speed and aerodynamic plant: quadfl.sim.plant.mujoco_effects.

The Python callback is checked against MuJoCo's own force mapping (``mj_applyFT``) with the wrench
evaluated from MuJoCo's own kinematics (``mj_objectVelocity``, the rotor sites); the compiled callback
against the Python one; the rotor speeds against the RK4 solution of omega' = (omega_cmd - omega)/tau_m;
and a batch on two threads against a loop of ``mj_step``.
"""

from __future__ import annotations

import ctypes
import dataclasses
import itertools
import math

import mujoco
import numpy as np
import pytest
from mujoco import batch

from quadfl.errors import VehicleError
from quadfl.model.rotor import (
    HUMMINGBIRD_AERO,
    HUMMINGBIRD_PARAMS,
    HUMMINGBIRD_ROTOR,
    GroundEffect,
    body_wrench_B,
    ground_effect_gain,
)
from quadfl.model.vehicle import Vehicle
from quadfl.sim.plant import mujoco_effects as fx

EPS = np.finfo(float).eps
# Every aerodynamic term on: RotorPy's hummingbird has k_flap = 0, so give it a flapping coefficient
# of the size of its k_d (the term must be exercised, not its value).
AERO = dataclasses.replace(HUMMINGBIRD_AERO, k_flap=1.0e-4)
GROUND = GroundEffect(rotor_radius=0.1, floor_height=0.05, min_height_ratio=0.5)
# A COM off the body origin, so that the moment transfer com_B x F is exercised.
PARAMS_OFFSET = dataclasses.replace(HUMMINGBIRD_PARAMS, com_B=(0.012, -0.007, 0.018))


def build(params=HUMMINGBIRD_PARAMS, aero=AERO, ground=GROUND, finish=True, effects=True) -> mujoco.MjModel:
    """The hummingbird's model (RK4) with the effects added, as the effects plants build it."""
    spec = Vehicle(params=params, kind="parameters", name="hummingbird").spec()
    if effects:
        fx.add_effects(spec, params, HUMMINGBIRD_ROTOR, aero, ground, "quad")
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
    model = spec.compile()
    if effects and finish:
        fx.finish_effects(model)
    return model


def random_state(model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
    """A tumbling vehicle near the floor (hubs 0.3 R to 3 R above it: the ground-effect cap is hit), in wind."""
    q = rng.normal(size=4)
    data.qpos[:3] = rng.uniform(-1, 1, 2).tolist() + [GROUND.floor_height + rng.uniform(0.03, 0.3)]
    data.qpos[3:7] = q / np.linalg.norm(q)
    data.qvel[:3] = rng.normal(scale=4.0, size=3)
    data.qvel[3:6] = rng.normal(scale=6.0, size=3)
    data.act[:] = rng.uniform(200.0, 1400.0, 4)
    data.ctrl[:] = rng.uniform(0.0, 1500.0, 4)
    fx.set_wind(data, rng.normal(scale=5.0, size=3))


def test_layout_and_build():
    """The coefficients sit in their documented slots; the actuators are force-free filters with tau_m."""
    model = build(PARAMS_OFFSET)
    vec = model.numeric(fx.NUMERIC_NAME).data
    assert vec.shape == (fx.LAYOUT_SIZE,) and vec[fx.SLOT_MAGIC] == fx.MAGIC
    b = model.body("quad").id
    assert vec[fx.SLOT_BODY] == b and vec[fx.SLOT_DOF] == model.jnt_dofadr[model.body_jntadr[b]]
    assert vec[fx.SLOT_K_ETA] == HUMMINGBIRD_ROTOR.k_eta and vec[fx.SLOT_K_M] == HUMMINGBIRD_ROTOR.k_m
    np.testing.assert_array_equal(vec[fx.SLOT_YAW : fx.SLOT_YAW + 4], PARAMS_OFFSET.rotor_yaw_signs)
    np.testing.assert_array_equal(
        vec[fx.SLOT_ROTOR_POS : fx.SLOT_ROTOR_POS + 12], PARAMS_OFFSET.rotor_positions.ravel()
    )
    np.testing.assert_array_equal(vec[fx.SLOT_COM : fx.SLOT_COM + 3], PARAMS_OFFSET.com)
    assert vec[fx.SLOT_AERO + 6] == AERO.k_h and vec[fx.SLOT_GROUND + 1] == GROUND.floor_height
    assert model.na == 4 and model.nuserdata == 3 and fx.wind_slice(model) == slice(0, 3)
    np.testing.assert_array_equal(model.actuator_dyntype, mujoco.mjtDyn.mjDYN_FILTER)
    np.testing.assert_array_equal(model.actuator_dynprm[:, 0], HUMMINGBIRD_ROTOR.tau_m)
    assert not model.actuator_gainprm.any() and not model.actuator_biasprm.any()
    # the compiled callback is available here, and its struct offsets (found on two probe models at
    # import) hold this third model's pointers and size
    assert fx.OFFSETS is not None, fx.OFFSETS_ERROR
    data = mujoco.MjData(model)
    for obj, names in ((model, ("numeric_adr", "numeric_size", "numeric_data")), (data, fx._DATA_POINTERS)):
        for name in names:
            word = ctypes.c_uint64.from_address(obj._address + getattr(fx.OFFSETS, name)).value
            assert word == getattr(obj, name).ctypes.data, name
    assert ctypes.c_int64.from_address(model._address + fx.OFFSETS.nnumeric).value == model.nnumeric


def test_python_passive_is_body_wrench_through_mj_applyFT():
    """python_passive adds body_wrench_B's force and moment applied at the world COM, as mj_applyFT maps them.

    The expected wrench is evaluated from MuJoCo's own kinematics, not the module's: the COM velocity from
    mj_objectVelocity, the hub heights from the rotor sites. Both sides are a few dozen float operations
    on O(1) numbers, so they agree to ~1e-15 relative; 1e-12 of the wrench's size leaves room for
    rounding only (a wrong frame, sign or lever arm is an O(1) error).
    """
    rng = np.random.default_rng(18)
    model = build(PARAMS_OFFSET)
    data = mujoco.MjData(model)
    b = model.body("quad").id
    com_B = PARAMS_OFFSET.com
    sites = [model.site(f"thrust{i + 1}").id for i in range(4)]
    capped = boosted = 0
    for _ in range(25):
        random_state(model, data, rng)
        mujoco.mj_forward(model, data)  # no callback: kinematics, qfrc_passive = 0
        R = data.xmat[b].reshape(3, 3)
        vel = np.zeros(6)  # (angular, linear) of the COM frame, world axes
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, b, vel, 0)
        wind_W = data.userdata[:3]
        hub_z = data.site_xpos[sites, 2]
        capped += int(np.sum(hub_z - GROUND.floor_height < GROUND.min_height_ratio * GROUND.rotor_radius))
        gain = ground_effect_gain(GROUND, hub_z)
        force_B, moment_B = body_wrench_B(
            HUMMINGBIRD_ROTOR,
            AERO,
            PARAMS_OFFSET.rotor_positions - com_B,
            PARAMS_OFFSET.rotor_yaw_signs,
            R.T @ (vel[3:] - wind_W),
            R.T @ vel[:3],
            data.act,
            thrust_gain=gain,
        )
        expected = np.zeros(model.nv)
        mujoco.mj_applyFT(model, data, R @ force_B, R @ moment_B, data.xipos[b], b, expected)
        assert np.all(gain >= 1.0)
        boosted += int(np.any(gain > 1.01))
        data.qfrc_passive[:] = 0.0
        fx.python_passive(model, data)
        scale = np.abs(force_B).sum() + np.abs(moment_B).sum()
        np.testing.assert_allclose(data.qfrc_passive, expected, rtol=0, atol=1e-12 * scale)
    assert capped > 0 and boosted > 10  # the ground effect acted, and some hubs were below its validity cap


@pytest.mark.parametrize(("aero", "ground"), list(itertools.product([AERO, None], [GROUND, None])))
def test_compiled_callback_equals_python(aero, ground):
    """Same qfrc_passive (and qacc) from the compiled and the Python callback, inside mj_forward.

    The compiled callback writes body_wrench_B's operations in the same order; only numpy's 3x3 products
    may round differently, so the two agree to a few ulps of the largest component.
    """
    rng = np.random.default_rng(7)
    model = build(PARAMS_OFFSET, aero, ground)
    data = mujoco.MjData(model)
    for _ in range(20):
        random_state(model, data, rng)
        with fx.effects_callback(compiled=False):
            mujoco.mj_forward(model, data)
            ref, ref_acc = data.qfrc_passive.copy(), data.qacc.copy()
        with fx.effects_callback(compiled=True):
            assert mujoco.get_mjcb_passive() is not fx.python_passive
            mujoco.mj_forward(model, data)
        assert np.any(ref != 0.0)
        np.testing.assert_allclose(data.qfrc_passive, ref, rtol=0, atol=8 * EPS * np.abs(ref).max())
        np.testing.assert_allclose(data.qacc, ref_acc, rtol=0, atol=64 * EPS * np.abs(ref_acc).max())


def test_other_models_pass_through_the_callback_installed_once():
    """A model without the numeric is stepped bit for bit as without a callback, with the compiled
    callback installed (it stays installed: once per process) and with the Python reference; the
    reference is the compiled one again once its context ends."""
    plain = build(effects=False)
    data = mujoco.MjData(plain)
    qvel0 = np.random.default_rng(3).normal(size=6)

    def run() -> np.ndarray:
        mujoco.mj_resetData(plain, data)
        data.qvel[:] = qvel0
        data.ctrl[:] = 1.3
        for _ in range(5):
            mujoco.mj_step(plain, data)
        assert not data.qfrc_passive.any()
        return np.concatenate([data.qpos, data.qvel])

    runs = []
    try:
        fx.install_callback()
        native = mujoco.get_mjcb_passive()
        assert native is not None and native is not fx.python_passive
        runs.append(run())
        with fx.effects_callback():  # installing again changes nothing, leaving uninstalls nothing
            assert mujoco.get_mjcb_passive() is native
        assert mujoco.get_mjcb_passive() is native
        with fx.effects_callback(compiled=False):
            assert mujoco.get_mjcb_passive() is fx.python_passive
            runs.append(run())
        assert mujoco.get_mjcb_passive() is native
        mujoco.set_mjcb_passive(None)
        bare = run()
        fx.install_callback()  # something else replaced it: installed again
        assert mujoco.get_mjcb_passive() is native
    finally:
        fx.install_callback()
    for with_cb in runs:
        np.testing.assert_array_equal(with_cb, bare)


def test_rotor_speeds_follow_first_order_lag_in_rk4():
    """Held commands: omega_n = omega_cmd + (omega_0 - omega_cmd) P(z)^n, P RK4's stability polynomial, z = -dt/tau_m.

    The filter is linear, so MuJoCo's RK4 gives that sequence to rounding (1e-12 of the step size); it
    differs from the exact exponential by at most n |z|^5 / 120 |omega_0 - omega_cmd| (RK4's local error,
    O(dt^5)), here 2.7e-6 of the step per step at dt = 1 ms, tau_m = 5 ms. The actuators apply no force.
    """
    model = build()
    data = mujoco.MjData(model)
    dt, tau = model.opt.timestep, HUMMINGBIRD_ROTOR.tau_m
    z = -dt / tau
    P = 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24
    omega0 = np.array([300.0, 800.0, 1200.0, 50.0])
    cmd = np.array([900.0, 400.0, 1200.0, 1500.0])
    data.act[:] = omega0
    data.ctrl[:] = cmd
    with fx.effects_callback():
        for n in range(1, 6):
            mujoco.mj_step(model, data)
            step = np.abs(omega0 - cmd)
            rk4 = cmd + (omega0 - cmd) * P**n
            exact = cmd + (omega0 - cmd) * math.exp(n * z)
            np.testing.assert_allclose(data.act, rk4, rtol=0, atol=1e-12 * (step.max() + 1.0))
            assert np.all(np.abs(data.act - exact) <= n * abs(z) ** 5 / 120 * step + 1e-9)
            assert not data.actuator_force.any() and not data.qfrc_actuator.any()
    assert np.abs(rk4 - exact).max() > 1e-4  # the bound is not vacuous: RK4's error is visible


def test_hover_keyframe_balances_gravity():
    """The 'hover' keyframe (forces in the template) becomes rotor speeds with k_eta omega^2 = m g / 4: no acceleration."""
    model = build(ground=None)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("hover").id)
    omega_h = math.sqrt(HUMMINGBIRD_PARAMS.mass * HUMMINGBIRD_PARAMS.g / 4 / HUMMINGBIRD_ROTOR.k_eta)
    np.testing.assert_allclose(data.act, omega_h, rtol=1e-15)
    np.testing.assert_allclose(data.ctrl, omega_h, rtol=1e-15)
    with fx.effects_callback():
        mujoco.mj_forward(model, data)
    # |qacc| ~ g eps: the thrust k_eta omega_h^2 rounds to m g / 4 within a few ulps
    np.testing.assert_allclose(data.qacc, 0.0, atol=64 * EPS * HUMMINGBIRD_PARAMS.g)
    mujoco.set_mjcb_passive(None)  # without the callback (installed once per process) the vehicle falls
    try:
        mujoco.mj_forward(model, data)
    finally:
        fx.install_callback()
    assert data.qacc[2] == pytest.approx(-HUMMINGBIRD_PARAMS.g)


def test_unfinished_model_fails_loudly():
    """Without finish_effects the Python callback raises and the compiled one makes MuJoCo reject the step;
    a model where MuJoCo would skip the callback, or without 4 rotors, is refused."""
    model = build(finish=False)
    data = mujoco.MjData(model)
    with pytest.raises(VehicleError, match="finish_effects"):
        fx.python_passive(model, data)
    with fx.effects_callback():
        mujoco.mj_step(model, data)
    assert data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0
    spec = Vehicle(params=HUMMINGBIRD_PARAMS, kind="parameters", name="hummingbird").spec()
    fx.add_effects(spec, HUMMINGBIRD_PARAMS, HUMMINGBIRD_ROTOR, None, None, "quad")
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_SPRING | mujoco.mjtDisableBit.mjDSBL_DAMPER
    with pytest.raises(VehicleError, match="^option.disableflags: springs and dampers both disabled"):
        fx.finish_effects(spec.compile())
    with pytest.raises(VehicleError, match="^actuators: the rotor effects need 4"):
        spec = mujoco.MjSpec.from_string(
            "<mujoco><worldbody><body name='quad'><freejoint/></body></worldbody></mujoco>"
        )
        fx.add_effects(spec, HUMMINGBIRD_PARAMS, HUMMINGBIRD_ROTOR, None, None, "quad")


def test_batch_threads_equal_loop_with_per_simulation_coefficients():
    """On mujoco.batch's threads the compiled callback gives a loop of mj_step bit for bit, each simulation
    with its own coefficients (numeric rows) and wind (userdata rows)."""
    model = build(PARAMS_OFFSET)
    nsim, nstep = 6, 20
    rng = np.random.default_rng(5)
    b = batch.Batch(model, nsim, nthread=2)
    b.reset()
    rows = np.tile(model.numeric(fx.NUMERIC_NAME).data, (nsim, 1))
    rows[:, fx.SLOT_K_ETA] *= 1.0 + 0.1 * np.arange(nsim)
    rows[:, fx.SLOT_AERO_ON] = np.arange(nsim) % 2
    b.numeric(fx.NUMERIC_NAME).data = rows
    ws = fx.wind_slice(model)
    scratch = mujoco.MjData(model)
    for k in range(nsim):
        random_state(model, scratch, rng)
        b.qpos[k], b.qvel[k], b.act[k], b.ctrl[k] = scratch.qpos, scratch.qvel, scratch.act, scratch.ctrl
        b.userdata[k, ws] = scratch.userdata[ws]
    start = {name: getattr(b, name).copy() for name in ("qpos", "qvel", "act", "ctrl", "userdata")}
    with fx.effects_callback():
        b.step(nstep=nstep)
        for k in range(nsim):
            mk = model.__copy__()
            mk.numeric(fx.NUMERIC_NAME).data[:] = rows[k]
            dk = mujoco.MjData(mk)
            for name, value in start.items():
                getattr(dk, name)[:] = value[k]
            for _ in range(nstep):
                mujoco.mj_step(mk, dk)
            np.testing.assert_array_equal(b.qpos[k], dk.qpos)
            np.testing.assert_array_equal(b.qvel[k], dk.qvel)
            np.testing.assert_array_equal(b.act[k], dk.act)
    # the rows matter: the simulations differ from one another by their coefficients
    assert len({tuple(row) for row in np.round(b.qvel, 12)}) == nsim


def test_overlapping_runs_on_threads_keep_their_rotor_forces():
    # quadfl compare runs batches on a thread pool and a sweep its chunks side by side: a run that
    # finishes first must not take the callback away from one still flying (it would lose its rotor
    # forces and fall). Thread B flies a long run while thread A flies three short ones, each ending
    # while B flies; every run equals the same run flown alone, bit for bit.
    import threading

    import mujoco

    from quadfl.scenario.format import parse_scenario
    from quadfl.sim.run.simulate import simulate

    def scenario(duration: float, x: float):
        return parse_scenario(
            {
                "name": "threads",
                "duration": duration,
                "dt": 0.002,
                "gains": "CG1",
                "engine": "mujoco",
                "vehicle": {"preset": "hummingbird", "rotor": {}, "aero": {}},
                "initial": {"position": [x, 0.0, 0.0]},
                "reference": {"x": "0.3*sin(t)", "y": "0", "z": "0.2*t", "yaw": "0"},
            }
        )

    short = [scenario(0.2, 0.01 * i) for i in range(3)]
    long = scenario(1.0, -0.02)
    alone = [simulate(sc).arrays for sc in (*short, long)]
    got: dict[int, dict] = {}
    b_started = threading.Event()

    def a():
        b_started.wait(10)
        for i, sc in enumerate(short):
            got[i] = simulate(sc).arrays

    def b():
        b_started.set()
        got[3] = simulate(long).arrays

    mujoco.set_mjcb_passive(None)  # as in a fresh process: the first run installs it
    threads = [threading.Thread(target=a), threading.Thread(target=b)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert sorted(got) == [0, 1, 2, 3]
    for i, want in enumerate(alone):
        for name in ("position", "attitude", "rotor_speeds"):
            np.testing.assert_array_equal(got[i][name], want[name], err_msg=f"run {i} {name}")
    assert mujoco.get_mjcb_passive() is not None  # and it stays installed
