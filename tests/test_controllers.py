"""Baselines and user controllers: hover equilibrium, convergence, the small-angle variant
against the paper's law, the SE(3) gain match, the FILE.py:CLASS loader and its one-line errors."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import ROOT, run_main
from quadfl.cli import main
from quadfl.control import REGISTRY, ControllerError, GeometricController, make_controller, resolve_controller
from quadfl.control.api import Controller
from quadfl.control.gains import CG1, CG2
from quadfl.control.loader import CheckedController
from quadfl.control.paper import FeedbackLinearizationController, feedback_linearization_law
from quadfl.control.tuning import cascade_from_gains, position_poles
from quadfl.log import ExitStatus
from quadfl.model.dynamics import state_derivative
from quadfl.model.params import PAPER_PARAMS as P
from quadfl.model.state import QuadState
from quadfl.scenario.format import load_scenario, parse_scenario
from quadfl.sim.metrics import summarize
from quadfl.sim.run.simulate import simulate
from quadfl.trajectory.reference import ReferenceSample

EXAMPLE = str(ROOT / "scripts" / "example_controller.py")
ALL = [*REGISTRY, f"{EXAMPLE}:ExamplePD"]


def _hover_state(z: float = 1.0) -> QuadState:
    return QuadState(np.array([0.0, 0.0, z]), np.zeros(3), np.zeros(3), np.zeros(3))


def _hover_ref(z: float = 1.0) -> ReferenceSample:
    pos = np.zeros((5, 3))
    pos[0, 2] = z
    return ReferenceSample(pos, np.zeros(3))


def _scenario(x: str, y: str, z: str, yaw: str, duration: float, position, dt: float = 0.002, attitude=(0.0, 0.0, 0.0)):
    return parse_scenario(
        {
            "name": "test",
            "duration": duration,
            "dt": dt,
            "gains": "CG1",
            "initial": {"position": list(position), "attitude": list(attitude)},
            "reference": {"x": x, "y": y, "z": z, "yaw": yaw},
        }
    )


# ---- hover and convergence ------------------------------------------------------------------


@pytest.mark.parametrize("spec", ALL)
def test_hover_equilibrium_is_exact_and_needs_no_correction(spec):
    """At zero error every controller commands m g / 4 per rotor and no torque, and keeps doing so
    on MuJoCo (gravity is balanced exactly, so the state never leaves the reference)."""
    ctrl = resolve_controller(spec, P, CG1)
    assert isinstance(ctrl, Controller)
    ctrl.reset()
    out = ctrl.step(0.0, _hover_state(), _hover_ref(), 0.001)
    np.testing.assert_allclose(out.rotor_forces, P.hover_thrust / 4, rtol=1e-12)
    np.testing.assert_allclose(out.torque, 0.0, atol=1e-12)
    sc = _scenario("0", "0", "1", "0", 0.5, (0.0, 0.0, 1.0), dt=0.001)
    log = simulate(sc, "mujoco", controller=resolve_controller(spec, P, CG1))
    assert log.status is ExitStatus.COMPLETED
    # Round-off only: forces stay at m g / 4 to 1e-9 N, the position at the reference to 1e-9 m.
    assert np.abs(log.rotor_forces - P.hover_thrust / 4).max() < 1e-9
    assert np.abs(log.position_error).max() < 1e-9


@pytest.mark.parametrize("spec", ALL)
def test_converges_on_a_gentle_trajectory(spec):
    """Slow circle (0.3 rad/s, r = 1 m; required tilt 0.5 deg) from a 0.5 m offset at rest: after
    8 s the error is below 2 cm for every controller (the PD/PID ones have no jerk feedforward, so
    they keep a small lag; the feedforward designs reach ~1e-4 m)."""
    sc = _scenario("cos(0.3*t)", "sin(0.3*t)", "1", "0", 8.0, (1.0, -0.5, 1.0))
    log = simulate(sc, "mujoco", controller=resolve_controller(spec, P, CG1))
    assert log.status is ExitStatus.COMPLETED, log.message
    err = np.linalg.norm(log.position_error, axis=1)
    assert err[0] > 0.49 and err[-1] < 0.02, (err[0], err[-1])
    assert np.abs(log.yaw_error[-1]) < 0.01


# ---- the small-angle variant ----------------------------------------------------------------


def _law_outputs(eps: float, model: str, seed: int = 5) -> np.ndarray:
    """Law outputs at a state, reference and extension state all scaled by eps away from hover."""
    rng = np.random.default_rng(seed)
    d = [rng.normal(size=3) for _ in range(4)]
    dref, dyaw, du = rng.normal(size=(5, 3)), rng.normal(size=3), rng.normal(size=2)
    state = QuadState(np.array([0.0, 0.0, 1.0]) + eps * d[0], eps * d[1], eps * d[2], eps * d[3])
    ref = ReferenceSample(_hover_ref().position + eps * dref, eps * dyaw)
    out = feedback_linearization_law(state, P.hover_thrust + eps * du[0], eps * du[1], ref, CG1, P, model)
    return np.concatenate([out.rotor_forces, out.attitude_accel, [out.thrust_accel]])


def test_small_angle_equals_the_paper_law_to_first_order_near_hover():
    """Both laws agree at hover; away from it by eps the outputs move by O(eps) and differ by
    O(eps^2): halving eps divides the difference by 4 (the cubic remainder moves the ratio by
    ~1 % at these eps, hence the 5 % band) while the outputs themselves move by a factor 2."""
    hover = _law_outputs(0.0, "exact")
    np.testing.assert_array_equal(hover, _law_outputs(0.0, "small-angle"))
    diffs, moves = [], []
    for eps in (0.01, 0.005, 0.0025):
        exact = _law_outputs(eps, "exact")
        diffs.append(np.abs(exact - _law_outputs(eps, "small-angle")).max())
        moves.append(np.abs(exact - hover).max())
    for k in range(2):
        assert 3.8 < diffs[k] / diffs[k + 1] < 4.2, diffs
        assert 1.9 < moves[k] / moves[k + 1] < 2.1, moves
    assert diffs[-1] > 0 and diffs[-1] < 1e-3 * moves[-1]


def test_small_angle_departs_from_the_paper_law_at_large_tilt():
    """Held at pitch theta with hover thrust and zero position error, the exact law sees the vertical
    thrust deficit (1 - cos theta) m g in its model of p'' and commands a thrust correction
    (u'' != 0); the small-angle model (R k = (theta, 0, 1)) sees none (u'' = 0). The gap in rotor
    forces, relative to the correction itself, grows with the tilt and exceeds 10 % by 0.8 rad."""
    gaps = []
    for theta in (0.1, 0.4, 0.8):
        state = QuadState(np.array([0.0, 0.0, 1.0]), np.zeros(3), np.array([0.0, theta, 0.0]), np.zeros(3))
        a = feedback_linearization_law(state, P.hover_thrust, 0.0, _hover_ref(), CG1, P, "exact")
        b = feedback_linearization_law(state, P.hover_thrust, 0.0, _hover_ref(), CG1, P, "small-angle")
        assert b.thrust_accel == 0.0 and a.thrust_accel < 0.0
        gaps.append(np.abs(a.rotor_forces - b.rotor_forces).max() / np.abs(a.rotor_forces - P.hover_thrust / 4).max())
    assert gaps[0] < gaps[1] < gaps[2] and gaps[2] > 0.1, gaps


@pytest.mark.parametrize("model", ["exact", "small-angle"])
def test_law_solves_its_own_eq_11(model):
    """gamma = (v_phi, v_theta, v_u) solves eq. (11)-(12), N gamma = m V - H' alpha' u - 2 H alpha' u',
    with N = [u H1, u H2, R k] built from the matrix forms in kinematics (exact) or from
    R k = (theta, -phi, 1), H = H(0), H' = 0 (small angle): an independent check of each solve."""
    from quadfl.model.kinematics import thrust_direction, thrust_direction_jacobian, thrust_direction_jacobian_dot

    rng = np.random.default_rng(3)
    for _ in range(5):
        x = QuadState(rng.normal(size=3), rng.normal(size=3), 0.5 * rng.normal(size=3), rng.normal(size=3))
        ref = ReferenceSample(rng.normal(size=(5, 3)), rng.normal(size=3))
        u, ud = P.hover_thrust * (1 + 0.3 * rng.normal()), rng.normal()
        out = feedback_linearization_law(x, u, ud, ref, CG1, P, model)
        a, ad = x.attitude, x.attitude_rate
        if model == "exact":
            Rk, H, dH = thrust_direction(a), thrust_direction_jacobian(a), thrust_direction_jacobian_dot(a, ad)
        else:
            Rk, dH = np.array([a[1], -a[0], 1.0]), np.zeros((3, 3))
            H = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
        N = np.column_stack([u * H[:, 0], u * H[:, 1], Rk])
        gamma = np.array([out.attitude_accel[0], out.attitude_accel[1], out.thrust_accel])
        rhs = P.mass * out.snap_command - dH @ ad * u - 2 * H @ ad * ud
        np.testing.assert_allclose(N @ gamma, rhs, rtol=1e-10, atol=1e-9)


def test_small_angle_batch_equals_single_and_default_law_is_unchanged():
    rng = np.random.default_rng(1)
    n = 5
    state = QuadState(*(0.3 * rng.normal(size=(n, 3)) for _ in range(4)))
    ref = ReferenceSample(rng.normal(size=(n, 5, 3)), rng.normal(size=(n, 3)))
    u, ud = P.hover_thrust + rng.normal(size=n), rng.normal(size=n)
    batch = feedback_linearization_law(state, u, ud, ref, CG1, P, "small-angle")
    for i in range(n):
        s_i = QuadState(state.position[i], state.velocity[i], state.attitude[i], state.attitude_rate[i])
        one = feedback_linearization_law(
            s_i, u[i], ud[i], ReferenceSample(ref.position[i], ref.yaw[i]), CG1, P, "small-angle"
        )
        np.testing.assert_allclose(batch.rotor_forces[i], one.rotor_forces, rtol=1e-12, atol=1e-12)
    # The default argument is the exact model, bit for bit.
    for a, b in (
        (
            feedback_linearization_law(state, u, ud, ref, CG1, P),
            feedback_linearization_law(state, u, ud, ref, CG1, P, "exact"),
        ),
    ):
        np.testing.assert_array_equal(a.rotor_forces, b.rotor_forces)
    with pytest.raises(ValueError, match="thrust_model"):
        FeedbackLinearizationController(CG1, P, thrust_model="tiny-angle")


def test_fast_circle_paper_law_tracks_where_small_angle_degrades():
    """suite-fast-circle needs 56 deg of tilt: the paper's exact law and SE(3) track it, the
    small-angle variant (same gains, same extension) loses it -- ordering with a wide margin."""
    sc = load_scenario("suite-fast-circle")
    m = {
        name: summarize(
            simulate(
                sc, "mujoco", controller=CheckedController(make_controller(name, P, sc.gains), max_position_error=50.0)
            )
        )
        for name in ("paper", "small-angle")
    }
    assert m["paper"].status == "completed" and np.degrees(m["paper"].max_tilt) > 45
    small = m["small-angle"]
    assert small.status != "completed" or small.rms_position_error > 3 * m["paper"].rms_position_error, (m,)
    assert small.status != "completed" or small.final_position_error > 10 * m["paper"].final_position_error


# ---- SE(3) and PID gains --------------------------------------------------------------------


def test_cascade_split_reproduces_the_paper_poles():
    for gains in (CG1, CG2):
        design = cascade_from_gains(gains)
        a1, a0 = design.position
        b1, b0 = design.attitude
        got = np.sort_complex(np.concatenate([np.roots([1, a1[0], a0[0]]), np.roots([1, b1, b0])]))
        np.testing.assert_allclose(got, np.sort_complex(position_poles(gains)[0]), rtol=1e-9)
    assert design.yaw == (CG2.k_psi[1], CG2.k_psi[0])


def test_se3_linearised_closed_loop_has_the_paper_poles():
    """Finite-difference Jacobian of eqs. (3)-(4) closed by the SE(3) law at hover (the law is
    static): x and y have CG1's four poles, z its slow pair, yaw the paper's double pole at -3.
    Central differences with h = 1e-6 are accurate to ~1e-8; the double pole splits by ~sqrt of
    that, hence 1e-3."""
    ctrl = GeometricController(P, CG1)
    ref = _hover_ref()

    def f(x):
        out = ctrl.step(0.0, QuadState.from_vector(x), ref, 0.0)
        w = P.wrench(out.rotor_forces)
        return state_derivative(x, w[0], w[1:], P)

    x0 = _hover_state().as_vector()
    h = 1e-6
    A = np.column_stack([(f(x0 + h * e) - f(x0 - h * e)) / (2 * h) for e in np.eye(12)])
    got = list(np.linalg.eigvals(A))
    p4 = position_poles(CG1)[0]
    slow = p4[np.abs(p4) < 2]
    for want in np.concatenate([p4, p4, slow, [-3.0, -3.0]]):  # match each wanted pole once
        k = int(np.argmin(np.abs(np.array(got) - want)))
        assert abs(got.pop(k) - want) < 1e-3, (want, got)
    assert not got


# ---- the loader ---------------------------------------------------------------------------------


def test_example_controller_runs_through_the_cli(tmp_path):
    out = tmp_path / "ex.npz"
    proc = run_main("run", "suite-helix", "--duration", "1", "--controller", f"{EXAMPLE}:ExamplePD", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "completed at t = 1.000 s" in proc.stdout
    from quadfl.log import load_log

    log = load_log(out)
    assert log.metadata["controller"] == "example-pd" and log.n == 1001


def _tiny_scenario(tmp_path) -> str:
    """A hover scenario that parses fast (constant reference), 10 steps."""
    path = tmp_path / "tiny.toml"
    path.write_text(
        'name = "tiny"\nduration = 0.01\ndt = 0.001\ngains = "CG1"\n[initial]\nposition = [0.0, 0.0, 1.0]\n'
        '[reference]\nx = "0"\ny = "0"\nz = "1"\nyaw = "0"\n'
    )
    return str(path)


BAD = """
import numpy as np
from quadfl import command_from_wrench

class NoStep:
    name = "no-step"
    def __init__(self, params, gains): pass
    def reset(self): pass

class WrongSignature:
    name = "wrong"
    def __init__(self, params, gains): pass
    def reset(self): pass
    def step(self, t, state): pass

class NeedsMore:
    def __init__(self, params, gains, extra): pass

class Raises:
    name = "raises"
    def __init__(self, params, gains): self.params = params
    def reset(self): pass
    def step(self, t, state, ref, dt):
        raise ZeroDivisionError("boom\\non two lines")

class ReturnsArray:
    name = "array"
    def __init__(self, params, gains): pass
    def reset(self): pass
    def step(self, t, state, ref, dt):
        return np.ones(4)
"""


@pytest.mark.parametrize(
    "spec, needles",
    [
        ("missing.py:X", ("no such file", "missing.py")),
        ("{bad}:Nope", ("has no class 'Nope'", "NoStep")),
        ("{bad}:NoStep", ("does not satisfy the Controller protocol", "step(t, state, ref, dt)")),
        ("{bad}:WrongSignature", ("does not satisfy the Controller protocol", "accepting those 4 arguments")),
        ("{bad}:NeedsMore", ("NeedsMore(params=..., gains=...) failed", "extra")),
        ("{syntax}:X", ("importing", "SyntaxError")),
        ("{bad}", ("unknown controller",)),
        ("{bad}:np", ("is not a class",)),
    ],
)
def test_loader_errors_are_one_line(tmp_path, capsys, spec, needles):
    bad = tmp_path / "bad_ctrl.py"
    bad.write_text(BAD)
    syntax = tmp_path / "syntax_ctrl.py"
    syntax.write_text("class X(:\n    pass\n")
    spec = spec.format(bad=bad, syntax=syntax)
    with pytest.raises(ControllerError) as info:
        resolve_controller(spec, P, CG1)
    msg = str(info.value)
    assert "\n" not in msg and all(n in msg for n in needles), msg
    # and through the CLI entry point: exit 2, one line on stderr
    assert main(["run", _tiny_scenario(tmp_path), "--controller", spec]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and err[0].startswith("quadfl: error: --controller"), err


@pytest.mark.parametrize(
    "cls, needle",
    [
        ("Raises", "raised ZeroDivisionError at t = 0.0000 s: boom on two lines"),
        ("ReturnsArray", "must return a Command"),
    ],
)
def test_a_misbehaving_controller_is_a_one_line_error(tmp_path, capsys, cls, needle):
    bad = tmp_path / "bad_ctrl.py"
    bad.write_text(BAD)
    assert main(["run", _tiny_scenario(tmp_path), "--controller", f"{bad}:{cls}"]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and needle in err[0], err
