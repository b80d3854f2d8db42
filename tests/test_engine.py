"""The compiled engine (quadfl.sim.engine.kernels, quadfl.sim.engine) against the Python semantics it compiles.

* Each kernel against its Python original (the law, eqs. (3)-(4), the MuJoCo read-out), on a
  diagonal and on a full inertia tensor: to the last bit where the formulas are the same, else to
  rounding.
* Whole runs: compiled vs the Python loop of quadfl.sim.run.simulate (a wrapper hides the paper's law from
  the engine), and compiled vs the same kernels run as plain Python (``NUMBA_DISABLE_JIT=1`` in a
  subprocess), so the kernels cannot drift from their Python semantics.
"""

from __future__ import annotations

import json
import math
import sys
import types
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
import pytest

from conftest import run_without_jit
from quadfl.control.gains import CG1
from quadfl.control.paper import SINGULAR_TOLERANCE, FeedbackLinearizationController, feedback_linearization_law
from quadfl.model.dynamics import state_derivative
from quadfl.model.params import PAPER_PARAMS as P
from quadfl.model.params import QuadParams
from quadfl.model.state import QuadState
from quadfl.scenario.format import load_scenario, parse_realism
from quadfl.sim import engine as E
from quadfl.sim.engine import kernels as K
from quadfl.sim.plant import MujocoPlant, mujoco_state
from quadfl.sim.run.loop import DIVERGENCE_LIMIT
from quadfl.sim.run.simulate import simulate
from quadfl.trajectory.reference import ReferenceSample

K.jit()  # the kernels called one by one below, compiled (the runs use quadfl.sim.engine.cache's entry points)
FULL = QuadParams(Ixx=1.3, Iyy=1.1, Izz=2.3, Ixy=0.05, Ixz=-0.03, Iyz=0.02)

REALISM = {
    "rotor_limits": [0.5, 14.0],
    "rotor_lag": 0.02,
    "control_dt": 0.002,
    "seed": 3,
    "noise": {"position": 0.01, "velocity": 0.02, "attitude": 0.002, "attitude_rate": 0.01},
    "wind": {"velocity": [2.0, -1.0, 0.0], "gust_std": 1.0, "gust_time": 0.5, "drag": 0.1},
}


def test_constants_agree_with_the_python_side():
    assert K.SINGULAR_TOLERANCE == SINGULAR_TOLERANCE
    assert K.DIVERGENCE_LIMIT == DIVERGENCE_LIMIT
    assert K.WARN_BADQACC == int(mujoco.mjtWarning.mjWARN_BADQACC)
    assert K.WARN_BADCTRL == int(mujoco.mjtWarning.mjWARN_BADCTRL)
    assert K.WARN_BADQPOS == int(mujoco.mjtWarning.mjWARN_BADQPOS)
    assert K.WARN_BADQVEL == int(mujoco.mjtWarning.mjWARN_BADQVEL)


def test_every_kernel_module_is_hashed_compiled_and_exported(tmp_path):
    """The kernels live in modules by role (quadfl.sim.engine.kernels gathers them). Each module that
    defines a kernel is in KERNEL_MODULES, so that the ahead-of-time module's name (the cache tag)
    and numba's cache folder change when any of them changes (a stale build would otherwise run old
    code); after K.jit() no module holds a kernel as plain Python (a compiled kernel calling a
    plain one would not compile); every entry point is on the facade."""
    from quadfl.sim.engine import cache, compiling

    defining = {fn.__module__ for fn in compiling._KERNELS}
    assert defining <= set(K.KERNEL_MODULES), defining - set(K.KERNEL_MODULES)
    assert set(compiling.kernels()) >= set(K.ENTRY_POINTS)
    plain = {id(fn) for fn in compiling._KERNELS}
    for module in K.kernel_modules():
        held = [name for name, value in vars(module).items() if id(value) in plain]
        assert not held, (module.__name__, held)
    # The tag follows the source of every kernel module, not only the facade's.
    tag = cache._tag()
    laws = Path(sys.modules["quadfl.sim.engine.laws"].__file__)
    edited = tmp_path / "laws.py"
    edited.write_bytes(laws.read_bytes() + b"\n# edited\n")
    modules = K.kernel_modules()
    fake = [
        types.SimpleNamespace(__name__=m.__name__, __file__=str(edited) if m.__name__.endswith(".laws") else m.__file__)
        for m in modules
    ]
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(K, "kernel_modules", lambda: fake)
        assert cache._tag() != tag
    assert cache._tag() == tag


def _random_cases(n=40, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        state = QuadState(rng.normal(size=3), rng.normal(size=3), 0.6 * rng.normal(size=3), rng.normal(size=3))
        ref = ReferenceSample(rng.normal(size=(5, 3)), rng.normal(size=3))
        yield state, ref, P.hover_thrust + 3 * rng.normal(), rng.normal()


@pytest.mark.parametrize("params", [P, FULL], ids=["diagonal", "full-tensor"])
@pytest.mark.parametrize("thrust_model", ["exact", "small-angle"])
def test_compiled_law_equals_the_python_law(params, thrust_model):
    veh, gn = E.vehicle_vector(params), E.gains_vector(CG1)
    out = np.zeros(K.OUT_SIZE)
    s = np.zeros(K.STATE_SIZE)
    for state, ref, u, ud in _random_cases():
        want = feedback_linearization_law(state, u, ud, ref, CG1, params, thrust_model)
        s[:12] = state.as_vector()
        K.fill_trig(s)  # the law takes sin, cos of alpha from the state (the read-out fills them)
        r = E.reference_table(ReferenceSample(ref.position[None], ref.yaw[None]))[0]
        singular = K.fl_law(s, u, ud, r, gn, veh, thrust_model == "small-angle", out)
        assert singular == bool(want.singular)
        np.testing.assert_array_equal(out[K.O_TAU : K.O_TAU + 3], want.torque)
        np.testing.assert_array_equal(out[K.O_F : K.O_F + 4], want.rotor_forces)
        assert out[K.O_VU] == want.thrust_accel


@pytest.mark.parametrize("params", [P, FULL], ids=["diagonal", "full-tensor"])
def test_compiled_dynamics_equal_eqs_3_4(params):
    veh = E.vehicle_vector(params)
    dx = np.zeros(12)
    rng = np.random.default_rng(1)
    for _ in range(40):
        x = np.concatenate([rng.normal(size=9) * 0.7, rng.normal(size=3)])
        u, tau = 20 + rng.normal(), rng.normal(size=3)
        K.state_derivative12(x, u, tau[0], tau[1], tau[2], veh, dx)
        np.testing.assert_array_equal(dx, state_derivative(x, u, tau, params))


def _python_measure(plant, yaw_prev):
    """The read-out in Python floats (quadfl.model.kinematics), as MujocoPlant.measure computed it before it
    called the compiled kernel: the semantics the kernel must keep."""
    from quadfl.model.kinematics import (
        Trig,
        euler_components_from_quat,
        euler_rates_components,
        rotation_rows,
        unwrap_near,
    )

    qpos, qvel = plant.data.qpos.tolist(), plant.data.qvel.tolist()
    w, x, y, z = qpos[3:7]
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    phi, theta, psi = euler_components_from_quat(w / norm, x / norm, y / norm, z / norm)
    psi = unwrap_near(psi, yaw_prev)
    c = Trig(phi, theta, psi)
    position, velocity = np.array(qpos[:3]), np.array(qvel[:3])
    if plant.com_B is not None:
        R = np.array(rotation_rows(c))
        position = position + R @ plant.com_B
        velocity = velocity + R @ np.cross(np.array(qvel[3:6]), plant.com_B)
    return QuadState(position, velocity, np.array((phi, theta, psi)), np.array(euler_rates_components(c, *qvel[3:6])))


@pytest.mark.parametrize("com", [(0.0, 0.0, 0.0), (0.02, -0.01, 0.05)])
def test_compiled_readout_equals_mujoco_plant_measure(com):
    plant = MujocoPlant(0.001, com_B=np.array(com))
    veh = E.vehicle_vector(P)
    veh[K.V_COM : K.V_COM + 3] = com
    s = np.zeros(K.STATE_SIZE)
    rng = np.random.default_rng(2)
    for _ in range(30):
        st = QuadState(
            rng.normal(size=3), rng.normal(size=3), np.array([0.5, -0.4, 3.0]) * rng.normal(size=3), rng.normal(size=3)
        )
        plant.reset(st)
        measured = plant.measure()  # the kernel itself (single runs, batches and batched controllers share it)
        want = _python_measure(plant, float(st.attitude[2]))
        yaw = K.readout_mujoco(plant.data.qpos, plant.data.qvel, veh, any(com), float(st.attitude[2]), s)
        for name, off in (
            ("position", K.S_P),
            ("velocity", K.S_V),
            ("attitude", K.S_A),
            ("attitude_rate", K.S_AD),
            ("body_rate", K.S_W),
            ("quaternion", K.S_Q),
        ):
            np.testing.assert_array_equal(getattr(measured, name).ravel(), s[off : off + getattr(measured, name).size])
        np.testing.assert_array_equal(measured.rotation.ravel(), s[K.S_R : K.S_R + 9])
        assert yaw == want.attitude[2]
        # The trigonometry the laws and metrics take from the state: math.sin, math.cos of its angles.
        assert list(s[K.S_TRIG : K.S_TRIG + 6]) == [f(a) for a in s[K.S_A : K.S_A + 3] for f in (math.sin, math.cos)]
        np.testing.assert_array_equal(s[K.S_A : K.S_A + 3], want.attitude)
        np.testing.assert_array_equal(s[K.S_AD : K.S_AD + 3], want.attitude_rate)
        tol = 0.0 if not any(com) else 1e-15  # R from the quaternion here, from the Euler angles there
        np.testing.assert_allclose(s[K.S_P : K.S_P + 3], want.position, rtol=0, atol=tol)
        np.testing.assert_allclose(s[K.S_V : K.S_V + 3], want.velocity, rtol=0, atol=4 * tol)
        # The extra state: R_WB, the unit quaternion, omega_B.
        q = plant.data.qpos[3:7] / np.linalg.norm(plant.data.qpos[3:7])
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, q)
        np.testing.assert_allclose(s[K.S_R : K.S_R + 9], R, atol=1e-15)
        np.testing.assert_array_equal(s[K.S_W : K.S_W + 3], plant.data.qvel[3:6])
        _, qvel = mujoco_state(st)
        np.testing.assert_allclose(s[K.S_W : K.S_W + 3], qvel[3:], atol=1e-14)


def test_every_state_filler_caches_the_same_trigonometry():
    """complete_state (analytic plants) and fill_trig (noisy measurements, continuous stages) store
    math.sin, math.cos of the angles, as the read-out does: a law sees the same numbers from each."""
    rng = np.random.default_rng(5)
    a, b = np.zeros(K.STATE_SIZE), np.zeros(K.STATE_SIZE)
    for _ in range(50):
        a[:12] = b[:12] = rng.normal(size=12) * 2.0
        a[K.S_TRIG :] = b[K.S_TRIG :] = np.nan
        K.complete_state(a)
        K.fill_trig(b)
        want = [f(x) for x in a[K.S_A : K.S_A + 3] for f in (math.sin, math.cos)]
        assert list(a[K.S_TRIG :]) == want and list(b[K.S_TRIG :]) == want


class _Hidden:
    """The paper's controller behind a wrapper, so that simulate takes its Python loop."""

    def __init__(self, inner):
        self.inner, self.name, self.gains, self.params = inner, inner.name, inner.gains, inner.params

    def reset(self):
        self.inner.reset()

    def step(self, *args):
        return self.inner.step(*args)


def _sim1(duration):
    return load_scenario("sim1").with_overrides(duration=duration)


@pytest.mark.parametrize("engine", ["mujoco", "analytic"])
@pytest.mark.parametrize("realism", [False, True])
def test_compiled_run_equals_the_python_loop(engine, realism):
    sc = _sim1(0.4)
    if realism:
        sc = replace(sc, realism=parse_realism(REALISM, sc.dt))
    ctrl = FeedbackLinearizationController(sc.gains, P)
    assert E.compiled_law(ctrl) is not None and E.compiled_law(_Hidden(ctrl)) is None
    a = simulate(sc, engine, analytic_control="held", controller=ctrl)
    b = simulate(sc, engine, analytic_control="held", controller=_Hidden(ctrl))
    assert a.metadata["status"] == b.metadata["status"] and a.metadata["message"] == b.metadata["message"]
    assert sorted(a.arrays) == sorted(b.arrays)
    for name in a.arrays:
        if engine == "mujoco" or realism:
            np.testing.assert_array_equal(a.arrays[name], b.arrays[name], err_msg=name)
        else:  # eq. (1) as a sum here, a matrix product (another summation order) there
            np.testing.assert_allclose(a.arrays[name], b.arrays[name], rtol=1e-12, atol=1e-12, err_msg=name)


def test_singular_and_diverged_runs_report_as_the_python_loop():
    sc = _sim1(1.0)
    sc = replace(sc, initial=replace(sc.initial, attitude=np.array([0.0, 1.5705, 0.0])))
    for engine in ("mujoco", "analytic"):
        a, b = (
            simulate(sc, engine, analytic_control="held"),
            simulate(
                sc, engine, analytic_control="held", controller=_Hidden(FeedbackLinearizationController(sc.gains, P))
            ),
        )
        assert a.metadata["status"] == b.metadata["status"] == "singular"
        assert a.metadata["message"] == b.metadata["message"] and a.n == b.n


DISABLED = r"""
import json, sys
from dataclasses import replace
import numpy as np
from quadfl.scenario.format import load_scenario, parse_realism
from quadfl.sim.run.simulate import simulate
sc = load_scenario("sim1").with_overrides(duration=0.15)
rs = replace(sc, realism=parse_realism(json.loads(sys.argv[2]), sc.dt))
logs = {"mujoco": simulate(sc, "mujoco"), "continuous": simulate(sc, "analytic"),
        "held-realism": simulate(rs, "analytic"), "mujoco-realism": simulate(rs, "mujoco")}
np.savez(sys.argv[1], **{f"{k}:{n}": v for k, log in logs.items() for n, v in log.arrays.items()})
"""


def test_kernels_run_as_plain_python_give_the_same_runs(tmp_path):
    """NUMBA_DISABLE_JIT=1: the kernels run as the Python they are written in."""
    out = tmp_path / "nojit.npz"
    run_without_jit(DISABLED, str(out), json.dumps(REALISM))
    sc = _sim1(0.15)
    rs = replace(sc, realism=parse_realism(REALISM, sc.dt))
    logs = {
        "mujoco": simulate(sc, "mujoco"),
        "continuous": simulate(sc, "analytic"),
        "held-realism": simulate(rs, "analytic"),
        "mujoco-realism": simulate(rs, "mujoco"),
    }
    with np.load(out) as npz:
        for key, log in logs.items():
            for name, arr in log.arrays.items():
                np.testing.assert_array_equal(arr, npz[f"{key}:{name}"], err_msg=f"{key}: {name}")


@pytest.mark.parametrize("warning", ["mjWARN_BADQPOS", "mjWARN_BADQVEL"])
def test_mujoco_bad_position_or_velocity_ends_single_and_batched_runs(warning):
    """Past 1e10 MuJoCo resets the simulation (it would fly on from rest): the kernels stop the run with
    simulate.check_plant's message, single and batch (the warning counters set by hand after a step).
    The step kernels are called as the runs call them, through the ahead-of-time entry points
    (quadfl.sim.engine.cache): the same kernels, without a second compile of the two largest ones by
    the JIT for this test's argument layouts."""
    from quadfl.sim.engine import cache
    from quadfl.sim.run.loop import check_plant

    entry = cache.load()

    w = int(getattr(mujoco.mjtWarning, warning))
    plant = MujocoPlant(0.001)
    plant.reset(QuadState(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)))
    plant.data.warning[w].number = 1
    with pytest.raises(Exception) as python_side:
        check_plant(plant, 0.001)
    cfg = E.make_config(
        dt=0.001, every=1, law=K.LAW_PAPER, params=P, gains=CG1, plant_vehicle=E.vehicle_vector(P), check_warnings=True
    )
    ref = np.zeros((2, K.REF_SIZE))
    qpos, qvel = mujoco_state(QuadState(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)))
    warn = np.zeros(8, np.int32)
    warn[w] = 1
    wk = np.zeros(K.WORK_SIZE)
    wk[K.W_EXT] = P.hover_thrust
    code = entry.mujoco_run_step(
        1,
        qpos,
        qvel,
        np.zeros(4),
        np.zeros(1),
        np.zeros(6),
        np.zeros(0),
        warn,
        cfg,
        wk,
        ref,
        np.zeros((1, 12)),
        np.zeros((1, 3)),
        np.zeros((2, K.NCOL)),
    )
    assert code == K.BAD_QPOS
    assert str(E.failure(code, 0.001, wk, cfg, "paper")) == str(python_side.value)
    assert str(python_side.value) == "diverged at t = 0.0010 s: MuJoCo reported a bad position or velocity"
    # A batch of two: the second simulation warned, the first runs on.
    n = 2
    warns = np.zeros((n, 8), np.int32)
    warns[1, w] = 1
    cfgs, wks = np.stack([cfg, cfg]), np.stack([wk, wk])
    alive, codes, rows = np.ones(n, np.bool_), np.zeros(n, np.int64), np.full(n, 2, np.int64)
    failed = entry.batch_step(
        1,
        1,
        np.stack([qpos, qpos]),
        np.stack([qvel, qvel]),
        np.zeros((n, 4)),
        np.zeros((n, 0)),
        np.zeros((n, 1, 6)),
        0,
        np.zeros((n, 0)),
        warns,
        cfgs,
        wks,
        ref,
        np.zeros((n, 1, 12)),
        np.zeros((n, 1, 3)),
        np.zeros((n, 1, K.NCOL)),
        False,
        np.zeros((n, K.ACC_SIZE)),
        np.zeros((n, 2)),
        1,
        alive,
        codes,
        rows,
    )
    assert failed == 1 and list(alive) == [True, False] and list(codes) == [K.OK, K.BAD_QPOS] and rows[1] == 1


def test_a_non_finite_command_ends_the_continuous_analytic_loop():
    """Compiled and Python continuous loops: a NaN force (here from a NaN snap in the reference at
    t = 5 ms, met first by the last RK4 stage of step 4) ends the run as diverged after row 4, with
    the held loops' message."""
    from quadfl.errors import DivergenceError
    from quadfl.sim.run import simulate as S

    sc = _sim1(0.01)
    t_grid = np.arange(sc.n_steps + 1) * sc.dt
    ref = sc.reference.sample(t_grid)
    pos = ref.position.copy()
    pos[5, 4, 0] = np.nan
    bad = ReferenceSample(pos, ref.yaw)
    ctrl = FeedbackLinearizationController(sc.gains, P)
    from quadfl.sim.run.drivers import run_single
    from quadfl.sim.run.loop import run_held

    arrays, err = run_single("analytic", "continuous", ctrl, sc, t_grid, bad, P, False)
    assert isinstance(err, DivergenceError)
    assert str(err) == "controller feedback-linearization commanded non-finite rotor forces at t = 0.0050 s"
    assert len(arrays["t"]) == 5 and np.isfinite(arrays["rotor_forces"]).all()
    ctrl.reset()
    rec = S._Recorder(sc.n_steps + 1)
    with pytest.raises(DivergenceError) as exc:
        run_held("analytic", ctrl, sc, t_grid, bad, rec, P, None, False, continuous=True)
    assert str(exc.value) == str(err) and rec.rows == 5


def test_the_python_continuous_mode_equals_the_compiled_continuous_loop():
    """A subclass of the paper's law is not compiled (it may change the law), so it flies the continuous
    mode in the Python loop (quadfl.sim.run.loop.ClosedLoopOde); unchanged, it must give the compiled
    continuous loop's run. Same formulas, summed in another order: they differ by rounding, ~1e-16 per
    step and operation, accumulated over 500 steps of a stable loop: 1e-11 m leaves three orders of
    magnitude, far below any modelling difference (one RK4 stage wrong would be ~dt^2 = 1e-6)."""

    class Subclassed(FeedbackLinearizationController):
        pass

    sc = _sim1(0.5)
    compiled = simulate(sc, "analytic")
    python = simulate(sc, "analytic", controller=Subclassed(sc.gains, P))
    assert set(compiled.arrays) == set(python.arrays)
    for name in ("position", "velocity", "attitude", "attitude_rate"):
        np.testing.assert_allclose(python.arrays[name], compiled.arrays[name], rtol=0, atol=1e-11, err_msg=name)
    np.testing.assert_allclose(python.arrays["rotor_forces"], compiled.arrays["rotor_forces"], rtol=1e-11, atol=1e-9)


@pytest.mark.parametrize("ncol", [K.NCOL, K.NCOL_EST])
def test_log_arrays_are_the_log_columns_contiguous(ncol):
    """quadfl.sim.engine.log_arrays (one compiled pass over the rows) hands back exactly the log's
    columns by name, each a C-contiguous array of the rows kept (here 37 of 50: a run that stopped
    early), with and without the estimate columns: a wrong offset, width or row count moves a number."""
    rng = np.random.default_rng(4)
    log = rng.standard_normal((50, ncol))
    log[:, K.L_SAT] = rng.integers(0, 2, 50)
    out = E.log_arrays(log, 37, extended=True, speeds=True)
    L = log[:37]
    expected = {name: L[:, c] if w == 0 else L[:, c : c + w] for name, (c, w) in E._LOG_COLUMNS.items()}
    expected |= {"applied_forces": L[:, K.L_APP : K.L_APP + 4], "saturated": L[:, K.L_SAT] == 1.0}
    expected["rotor_speeds"] = L[:, K.L_OMEGA : K.L_OMEGA + 4]
    if ncol == K.NCOL_EST:
        for j, name in enumerate(("position", "velocity", "attitude", "attitude_rate")):
            expected[f"estimate_{name}"] = L[:, K.L_EST + 3 * j : K.L_EST + 3 * j + 3]
    assert list(out) == list(expected)
    for name, arr in out.items():
        assert arr.flags.c_contiguous, name
        np.testing.assert_array_equal(arr, expected[name], err_msg=name)
        assert arr.shape == expected[name].shape and arr.dtype == expected[name].dtype, name
