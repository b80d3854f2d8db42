"""The compiled baselines (quadfl.sim.engine.kernels.se3_law, pid_law) against the Python classes they compile.

* Each law step by step against GeometricController / CascadedPID (the PID's integral and its
  anti-windup clamp included), on a diagonal and on a full inertia tensor with a general allocation
  B: bit for bit. The kernels are written in the classes' order of floating-point operations, and
  the classes avoid the two operations a compiled kernel cannot reproduce: ``x ** 0.5`` (libm pow,
  not sqrt; LLVM turns it into sqrt) and the matrix product of B^-1 (BLAS: another summation order,
  FMA). So the comparison is exact, not to a tolerance.
* Whole runs: compiled vs the Python loop (a wrapper hides the class from the engine), also inside
  compare's CheckedController, with the same failure semantics (singular, lost track, non-finite).
* Batches: each simulation equals its single run bit for bit.
* ``NUMBA_DISABLE_JIT=1`` in a subprocess: the kernels as the plain Python they are written in.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from conftest import run_without_jit
from quadfl.control import CascadedPID, CheckedController, GeometricController, make_controller
from quadfl.control.gains import CG1
from quadfl.control.se3 import SE3_SINGULAR_TOLERANCE
from quadfl.errors import SingularityError
from quadfl.log import LOG_ARRAYS
from quadfl.model.params import PAPER_PARAMS as P
from quadfl.model.params import QuadParams
from quadfl.model.state import QuadState
from quadfl.scenario.format import load_scenario, parse_realism, parse_scenario
from quadfl.sim import engine as E
from quadfl.sim.engine import kernels as K
from quadfl.sim.run.batch import case, simulate_batch
from quadfl.sim.run.simulate import simulate
from quadfl.trajectory.reference import ReferenceSample

K.jit()  # the law kernels called one by one below, compiled
# Products of inertia and the X layout (B is not eq. (1)'s).
FULL = QuadParams(Ixx=1.3, Iyy=1.1, Izz=2.3, Ixy=0.05, Ixz=-0.03, Iyz=0.02, frame="x")
CLASSES = {"se3": GeometricController, "pid": CascadedPID}
REALISM = {
    "rotor_limits": [0.5, 14.0],
    "rotor_lag": 0.02,
    "control_dt": 0.002,
    "seed": 3,
    "noise": {"position": 0.01, "velocity": 0.02, "attitude": 0.002, "attitude_rate": 0.01},
    "wind": {"velocity": [2.0, -1.0, 0.0], "gust_std": 1.0, "gust_time": 0.5, "drag": 0.1},
}


def test_constants_agree_with_the_python_side():
    assert K.SE3_SINGULAR_TOLERANCE == SE3_SINGULAR_TOLERANCE
    assert E.compiled_law(GeometricController(P, CG1))[0] == K.LAW_SE3
    assert E.compiled_law(CheckedController(CascadedPID(P, CG1), label="x", max_position_error=1.0))[::2] == (
        K.LAW_PID,
        1.0,
    )

    class Sub(GeometricController):  # a subclass may change the law: not compiled
        pass

    assert E.compiled_law(Sub(P, CG1)) is None


def _cases(n, seed, scale=1.0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        state = QuadState(rng.normal(size=3), rng.normal(size=3), 0.6 * rng.normal(size=3), rng.normal(size=3))
        ref = ReferenceSample(scale * rng.normal(size=(5, 3)), rng.normal(size=3) * [3.0, 1.0, 1.0])
        yield state, ref


def _row(ref):
    return E.reference_table(ReferenceSample(ref.position[None], ref.yaw[None]))[0]


def _assert_command(out, u, want):
    np.testing.assert_array_equal(out[K.O_F : K.O_F + 4], want.rotor_forces)
    np.testing.assert_array_equal(out[K.O_TAU : K.O_TAU + 3], want.torque)
    assert u == want.thrust


@pytest.mark.parametrize("params", [P, FULL], ids=["diagonal", "full-tensor"])
def test_se3_kernel_equals_the_class_bit_for_bit(params):
    ctrl = GeometricController(params, CG1)
    veh, lg = E.vehicle_vector(params), E.law_gains_vector(K.LAW_SE3, ctrl)
    out, s = np.zeros(K.OUT_SIZE), np.zeros(K.STATE_SIZE)
    for state, ref in _cases(200, 0):
        want = ctrl.step(0.0, state, ref, 0.001)
        s[:12] = state.as_vector()
        K.fill_trig(s)  # the laws take sin, cos of alpha from the state (the read-out fills them)
        why, u, u_dot, _ = K.se3_law(s, _row(ref), lg, veh, out)
        assert why == K.SE3_OK
        _assert_command(out, u, want)
        assert u_dot == want.thrust_rate
    # The two singular cases: free fall (F = 0: p_r'' = -g, no error) and F along the heading b1d.
    s[:12] = 0.0
    K.fill_trig(s)
    for acc, why_want, needle in (
        ((0.0, 0.0, -params.g), K.SE3_FREE_FALL, "free fall"),
        ((2.0, 0.0, -params.g), K.SE3_HEADING, "parallel to the heading"),
    ):
        pos = np.zeros((5, 3))
        pos[2] = acc
        ref = ReferenceSample(pos, np.zeros(3))
        with pytest.raises(SingularityError, match=needle):
            ctrl.step(0.0, QuadState.from_vector(s[:12]), ref, 0.001)
        assert K.se3_law(s, _row(ref), lg, veh, out)[0] == why_want


@pytest.mark.parametrize("params", [P, FULL], ids=["diagonal", "full-tensor"])
def test_pid_kernel_equals_the_class_step_by_step_with_its_integral(params):
    ctrl = CascadedPID(params, CG1)
    veh, lg = E.vehicle_vector(params), E.law_gains_vector(K.LAW_PID, ctrl)
    out, s, integral = np.zeros(K.OUT_SIZE), np.zeros(K.STATE_SIZE), np.zeros(3)
    clamped = 0
    for state, ref in _cases(200, 1):  # one sequence: the integral carries over, dt large enough to clamp
        want = ctrl.step(0.0, state, ref, 0.2)
        s[:12] = state.as_vector()
        K.fill_trig(s)
        singular, u = K.pid_law(s, _row(ref), lg, veh, integral, 0.2, out)
        assert not singular
        _assert_command(out, u, want)
        np.testing.assert_array_equal(integral, ctrl.integral)
        clamped += int(np.any(np.abs(integral) == ctrl.integral_limit))
    assert 20 < clamped < 200  # the anti-windup clamp engaged, and let go
    pos = np.zeros((5, 3))
    pos[2, 2] = -params.g  # free fall commanded
    ref = ReferenceSample(pos, np.zeros(3))
    ctrl.reset()
    with pytest.raises(SingularityError, match="free fall"):
        ctrl.step(0.0, QuadState.from_vector(np.zeros(12)), ref, 0.001)
    s[:] = 0.0
    K.fill_trig(s)
    assert K.pid_law(s, _row(ref), lg, veh, np.zeros(3), 0.001, out)[0]


class _Hidden:
    """A controller behind a wrapper, so that simulate takes its Python loop."""

    def __init__(self, inner):
        self.inner, self.name, self.gains, self.params = inner, inner.name, inner.gains, inner.params
        self.label = getattr(inner, "label", None)

    def reset(self):
        self.inner.reset()

    def step(self, *args):
        return self.inner.step(*args)


def _assert_same_runs(a, b, exact=True):
    assert a.metadata["status"] == b.metadata["status"], (a.metadata["message"], b.metadata["message"])
    assert a.metadata["message"] == b.metadata["message"]
    assert sorted(a.arrays) == sorted(b.arrays)
    for name in a.arrays:
        if exact:
            np.testing.assert_array_equal(a.arrays[name], b.arrays[name], err_msg=name)
        else:
            np.testing.assert_allclose(a.arrays[name], b.arrays[name], rtol=1e-11, atol=1e-11, err_msg=name)


@pytest.mark.parametrize("name", ["se3", "pid"])
@pytest.mark.parametrize(
    "engine, realism", [("mujoco", False), ("mujoco", True), ("analytic", False), ("analytic", True)]
)
def test_compiled_run_equals_the_python_loop(name, engine, realism):
    sc = load_scenario("sim1").with_overrides(duration=0.4)
    if realism:
        sc = replace(sc, realism=parse_realism(REALISM, sc.dt))
    ctrl = CLASSES[name](P, sc.gains)
    a = simulate(sc, engine, controller=ctrl)
    b = simulate(sc, engine, controller=_Hidden(ctrl))
    assert a.metadata["control"] == "held" and a.metadata["status"] == "completed"
    # The Python analytic plants apply eq. (1) as a matrix product (another summation order, FMA),
    # so the analytic runs agree to rounding; on MuJoCo the plant is the same and the runs are equal.
    _assert_same_runs(a, b, exact=engine == "mujoco")
    if name == "pid":  # the integral is handed back to the instance, as the Python loop leaves it
        c = CascadedPID(P, sc.gains)
        simulate(sc, engine, controller=_Hidden(c))
        assert ctrl.integral == c.integral


@pytest.mark.parametrize("name", ["se3", "pid"])
def test_full_tensor_vehicle_runs_equal_the_python_loop(name):
    """The Crazyflie preset: products of inertia, the X layout's B, rotor limits."""
    sc = load_scenario("crazyflie-circle").with_overrides(duration=0.5, dt=0.002)
    assert not sc.vehicle.params.inertia_is_diagonal
    ctrl = CLASSES[name](sc.vehicle.params, sc.gains)
    _assert_same_runs(simulate(sc, controller=ctrl), simulate(sc, controller=_Hidden(ctrl)))


def _failing(reference: dict, duration: float = 0.2) -> object:
    return parse_scenario(
        {
            "name": "fail",
            "duration": duration,
            "dt": 0.001,
            "gains": "CG1",
            "initial": {"position": [0.0, 0.0, 1.0]},
            "reference": reference,
        }
    )


FREE_FALL = {"x": "0", "y": "0", "z": "1 - 0.5*9.81*t**2", "yaw": "0"}
HEADING = {"x": "t**2", "y": "0", "z": "1 - 0.5*9.81*t**2", "yaw": "0"}  # F = (2 m, 0, 0): along b1d


@pytest.mark.parametrize(
    "name, reference, needle",
    [
        ("se3", FREE_FALL, "desired force |F|"),
        ("se3", HEADING, "parallel to the heading"),
        ("pid", FREE_FALL, "desired thrust vector ~ 0"),
    ],
)
def test_failures_report_as_the_python_loop(name, reference, needle):
    sc = _failing(reference)
    for engine in ("mujoco", "analytic"):
        ctrl = CLASSES[name](P, sc.gains)
        a, b = simulate(sc, engine, controller=ctrl), simulate(sc, engine, controller=_Hidden(ctrl))
        assert a.metadata["status"] == "singular" and needle in a.metadata["message"]
        _assert_same_runs(a, b, exact=engine == "mujoco")
    # Non-finite commands end the run as diverged (a gain made NaN), plain and checked.
    sc = _failing({"x": "0", "y": "0", "z": "1", "yaw": "0"})
    for wrap in (lambda c: c, lambda c: CheckedController(c, label="mine")):
        ctrl = CLASSES[name](P, sc.gains)
        ctrl.k_p = ctrl.k_x = (0.0, float("nan"), 0.0)
        a, b = simulate(sc, controller=wrap(ctrl)), simulate(sc, controller=_Hidden(wrap(ctrl)))
        assert a.metadata["status"] == "diverged" and "commanded non-finite rotor forces" in a.metadata["message"]
        _assert_same_runs(a, b)


@pytest.mark.parametrize("name", ["se3", "pid"])
def test_checked_controller_compiles_with_its_lost_track_limit(name):
    """compare's wrapper: the lost-track limit is checked in the kernel, with the Python message."""
    sc = _failing({"x": "3*t", "y": "0", "z": "1", "yaw": "0"}, duration=0.5)  # from rest: the error grows
    ctrl = CheckedController(CLASSES[name](P, sc.gains), label=f"{name}-checked", max_position_error=0.05)
    assert E.compiled_law(ctrl) is not None
    a, b = simulate(sc, controller=ctrl), simulate(sc, controller=_Hidden(ctrl))
    assert a.metadata["status"] == "diverged" and "lost track" in a.metadata["message"] and a.n > 10
    _assert_same_runs(a, b)


@pytest.mark.parametrize("name", ["se3", "pid"])
def test_batch_equals_single_runs(name):
    sc = load_scenario("sim1").with_overrides(duration=0.25)
    sc = replace(sc, realism=parse_realism(REALISM, sc.dt))
    ov = {
        "plant.mass": np.array([2.0, 2.3, 1.7, 2.0]),
        "plant.inertia_scale": np.array([1.0, 1.2, 0.8, 1.0]),
        "realism.seed": np.array([1, 2, 3, 4]),
        "realism.rotor_lag": np.array([0.02, 0.04, 0.01, 0.02]),
        "initial.attitude.psi": np.array([0.0, 1.0, 3.1, 0.0]),
        "initial.velocity.x": np.array([0.0, 0.0, 0.0, 2e6]),
    }  # the last one diverges
    res = simulate_batch(sc, overrides=ov, controller=name, nthread=2)
    assert list(res.status) == ["completed"] * 3 + ["diverged"] and res.metadata["controller"] == name
    for i in range(4):
        sci, plant = case(sc, ov, i)
        single = simulate(sci, plant_params=plant, controller=make_controller(name, P, sc.gains))
        logged = res.log(i)
        assert logged.metadata["status"] == single.metadata["status"]
        assert logged.metadata["message"] == single.metadata["message"]
        for key in [*LOG_ARRAYS, "applied_forces", "saturated"]:
            np.testing.assert_array_equal(logged.arrays[key], single.arrays[key], err_msg=f"sim {i}: {key}")


def test_batch_takes_a_controller_instance_and_runs_others_one_by_one():
    sc = _failing(FREE_FALL, duration=0.05)
    checked = CheckedController(GeometricController(P, sc.gains), label="geo")
    res = simulate_batch(sc, controller=checked, n=2)
    single = simulate(sc, controller=checked)
    assert list(res.status) == ["singular"] * 2 and res.messages[0] == single.metadata["message"]
    # Without a kernel: one simulate() per simulation, the same outcome.
    hidden = simulate_batch(sc, controller=_Hidden(GeometricController(P, sc.gains)), n=2)
    assert hidden.metadata["controller_mode"] == "per-simulation" and list(hidden.status) == ["singular"] * 2
    assert list(hidden.rows) == list(res.rows)


DISABLED = r"""
import json, sys
from dataclasses import replace
import numpy as np
from quadfl.control import make_controller
from quadfl.scenario.format import load_scenario, parse_realism
from quadfl.sim.run.simulate import simulate
sc = load_scenario("sim1").with_overrides(duration=0.15)
rs = replace(sc, realism=parse_realism(json.loads(sys.argv[2]), sc.dt))
cf = load_scenario("crazyflie-circle").with_overrides(duration=0.15, dt=0.002)
logs = {}
for name in ("se3", "pid"):
    ctrl = lambda s: make_controller(name, s.vehicle.params, s.gains)
    logs[f"{name}-mujoco-realism"] = simulate(rs, "mujoco", controller=ctrl(rs))
    logs[f"{name}-analytic-realism"] = simulate(rs, "analytic", controller=ctrl(rs))
    logs[f"{name}-full-tensor"] = simulate(cf, "mujoco", controller=ctrl(cf))
np.savez(sys.argv[1], **{f"{k}:{n}": v for k, log in logs.items() for n, v in log.arrays.items()})
"""


def test_kernels_run_as_plain_python_give_the_same_runs(tmp_path):
    """NUMBA_DISABLE_JIT=1: the baseline kernels run as the Python they are written in."""
    out = tmp_path / "nojit.npz"
    run_without_jit(DISABLED, str(out), json.dumps(REALISM))
    with np.load(out) as npz:
        keys = sorted({k.split(":")[0] for k in npz.files})
        assert len(keys) == 6
        for key in keys:
            name, engine = key.split("-")[0], key.split("-")[1]
            sc = (
                load_scenario("crazyflie-circle").with_overrides(duration=0.15, dt=0.002)
                if "full" in key
                else replace(load_scenario("sim1").with_overrides(duration=0.15), realism=parse_realism(REALISM, 0.001))
            )
            log = simulate(
                sc,
                "mujoco" if engine != "analytic" else "analytic",
                controller=make_controller(name, sc.vehicle.params, sc.gains),
            )
            for arr_name, arr in log.arrays.items():
                np.testing.assert_array_equal(arr, npz[f"{key}:{arr_name}"], err_msg=f"{key}: {arr_name}")
