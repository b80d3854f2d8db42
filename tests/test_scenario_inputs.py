"""Scenario inputs of the plant (items 5, 6 and 7): controller options and the ``[controller]`` table,
scenarios without gains, ``[initial]`` quaternion / body_rate / attitude_deg, likely mistakes refused
(degrees as radians, a waypoint course run past its end, unknown keys), ``[plant]`` starting from
``[vehicle]``, the banded waypoint solve (long courses in linear memory), bounded TOML, LQR warnings
caught at the source, and every field of a user controller's command checked.

Every bad input is one :class:`~quadfl.errors.QuadflError` line naming the key, with no warning
printed before it; the property tests mutate scenario and waypoint tables at random.
"""

from __future__ import annotations

import copy
import math
import textwrap
import time
import tracemalloc
import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import ROOT, assert_one_line_error, run_main
from quadfl.control import (
    CascadedPID,
    CheckedController,
    ControllerError,
    resolve_controller,
    scenario_controller,
)
from quadfl.control.gains import CG1
from quadfl.errors import DivergenceError, QuadflError, ScenarioError
from quadfl.model import kinematics
from quadfl.model.state import QuadState
from quadfl.model.vehicle import PRESETS, parse_vehicle
from quadfl.scenario.format import check_duration, load_scenario, parse_controller_options, parse_scenario, read_toml
from quadfl.trajectory.reference import ReferenceSample
from quadfl.trajectory.waypoints import MAX_WAYPOINTS, WaypointTrajectory, _hermite_matrices, min_derivative_knots

EPS = np.finfo(float).eps

BASE = {
    "name": "t",
    "duration": 0.02,
    "dt": 0.001,
    "gains": "CG1",
    "engine": "analytic",
    "initial": {"position": [0.0, 0.0, 0.0]},
    "reference": {"x": "0", "y": "0", "z": "0", "yaw": "0"},
}

CONTROLLER_FILE = textwrap.dedent('''
    import numpy as np
    from quadfl import Command, command_from_wrench


    class Hover:
        """Hover thrust, no torque; takes no gains. ``bad`` corrupts one field of the command."""

        name = "hover"

        def __init__(self, params, k_eta=1.0, kp=(1.0, 1.0, 1.0), bad=None):
            self.params, self.k_eta, self.kp, self.bad = params, k_eta, kp, bad

        def reset(self):
            pass

        def step(self, t, state, ref, dt):
            c = command_from_wrench(self.params.mass * self.params.g, np.zeros(3), self.params)
            if self.bad == "thrust":
                return Command(c.rotor_forces, float("nan"), c.torque)
            if self.bad == "torque":
                return Command(c.rotor_forces, c.thrust, np.array([0.0, np.inf, 0.0]))
            if self.bad == "thrust_rate":
                return Command(c.rotor_forces, c.thrust, c.torque, thrust_rate=-np.inf)
            if self.bad == "shape":
                return Command(c.rotor_forces, np.ones(2), c.torque)
            return c


    class NeedsGains:
        name = "needs"

        def __init__(self, params, gains):
            self.params, self.gains = params, gains

        def reset(self):
            pass

        def step(self, t, state, ref, dt):
            return command_from_wrench(self.params.mass * self.params.g, np.zeros(3), self.params)
    ''')


def _with(path: str, value, base: dict | None = None, delete: bool = False) -> dict:
    d = copy.deepcopy(base or BASE)
    *parents, leaf = path.split(".")
    node = d
    for p in parents:
        node = node.setdefault(p, {})
    if delete:
        del node[leaf]
    else:
        node[leaf] = value
    return d


def _error(data: dict, pattern: str, **kw) -> str:
    """The one-line ScenarioError of ``data``, with no warning emitted on the way."""
    with warnings.catch_warnings(record=True) as caught, np.errstate(all="warn"):
        warnings.simplefilter("always")
        with pytest.raises(QuadflError, match=pattern) as info:
            parse_scenario(data, **kw)
    assert not caught, [str(w.message) for w in caught]
    assert "\n" not in str(info.value)
    return str(info.value)


@pytest.fixture()
def ctrl_dir(tmp_path) -> Path:
    (tmp_path / "ctrl.py").write_text(CONTROLLER_FILE)
    return tmp_path


# ---- item 5: [controller], --controller-option, gains optional -----------------------------------


def test_controller_table_options_reach_the_constructor(ctrl_dir):
    data = _with("controller", {"name": "ctrl.py:Hover", "options": {"k_eta": 2.5, "kp": [6.5, 6.5, 15]}})
    del data["gains"]
    sc = parse_scenario(data, "s.toml", ctrl_dir)
    assert not sc.gains_given
    # The relative path is the scenario folder's, whatever the working directory.
    assert sc.controller == f"{ctrl_dir.as_posix()}/ctrl.py:Hover"
    ctrl = scenario_controller(sc)
    assert isinstance(ctrl, CheckedController) and ctrl.label == "Hover"
    assert (ctrl.inner.k_eta, ctrl.inner.kp) == (2.5, [6.5, 6.5, 15])
    # --controller-option updates the file's options (TOML values: numbers, lists, bare words).
    cli = parse_controller_options(["k_eta=5.4e-6", "kp=[1, 2, 3]", "bad=none"])
    assert cli == {"k_eta": 5.4e-6, "kp": [1, 2, 3], "bad": "none"}
    ctrl = scenario_controller(sc, None, cli)
    assert (ctrl.inner.k_eta, ctrl.inner.kp, ctrl.inner.bad) == (5.4e-6, [1, 2, 3], "none")


def test_wrong_option_names_the_option_and_the_nearest_name(ctrl_dir):
    data = _with("controller", {"name": "ctrl.py:Hover", "options": {"k_et": 2.5}})
    sc = parse_scenario(data, "s.toml", ctrl_dir)
    with pytest.raises(
        ControllerError, match=r"^controller\.options\.k_et: Hover\(\) takes no option 'k_et'; did you mean 'k_eta'\?$"
    ):
        scenario_controller(sc)
    sc = parse_scenario(_with("controller", {"name": "ctrl.py:Hover"}), "s.toml", ctrl_dir)
    with pytest.raises(
        ControllerError, match=r"^--controller-option kpp: Hover\(\) takes no option 'kpp'; did you mean 'kp'\?"
    ):
        scenario_controller(sc, None, {"kpp": 1})
    # A built-in controller takes its constructor's keywords as options, and refuses others.
    pid = resolve_controller("pid", sc.vehicle.params, CG1, options={"integral_limit": 0.25})
    assert isinstance(pid, CascadedPID) and pid.integral_limit == 0.25
    with pytest.raises(ControllerError, match=r"takes no option 'integral_limt'; did you mean 'integral_limit'\?"):
        resolve_controller("pid", sc.vehicle.params, CG1, options={"integral_limt": 0.25})
    for bad in ("k_eta", "=3", "class=1", "gains=1", "k=[1,"):
        with pytest.raises(QuadflError, match=r"^--controller-option"):
            parse_controller_options([bad])


def test_controller_option_on_the_command_line(ctrl_dir):
    scenario = ctrl_dir / "s.toml"
    scenario.write_text(
        textwrap.dedent("""
        name = "hover"
        duration = 0.01
        dt = 0.001
        engine = "analytic"
        [initial]
        position = [0.0, 0.0, 0.0]
        [reference]
        x = "0"
        y = "0"
        z = "0"
        yaw = "0"
        [controller]
        name = "ctrl.py:Hover"
        options = { k_eta = 2.0 }
    """)
    )
    proc = run_main("run", str(scenario), "--quiet", "--controller-option", "k_etaa=3")
    assert_one_line_error(proc, "--controller-option k_etaa", "did you mean 'k_eta'?")
    proc = run_main(
        "run", str(scenario), "--quiet", "--controller-option", "kp=[1, 2, 3]", "--controller-option", "k_eta=3"
    )
    assert proc.returncode == 0, proc.stderr


def test_gains_optional_only_for_a_controller_that_takes_none(ctrl_dir):
    no_gains = _with("gains", None, delete=True)
    # The default controller is the paper's law, which uses gains: still required.
    _error(no_gains, r"^gains: missing key in <scenario>; the paper's law \(the default controller\) uses it")
    _error(_with("controller", {"name": "se3"}, no_gains), r"^gains: missing key .*controller 'se3' uses it")
    sc = parse_scenario(_with("controller", {"name": "ctrl.py:Hover"}, no_gains), "s.toml", ctrl_dir)
    assert not sc.gains_given and sc.gains_given is False
    assert scenario_controller(sc) is not None
    # The command line's --controller over it: a controller that uses gains is refused.
    with pytest.raises(ControllerError, match=r"^gains: missing key .*controller 'paper' uses it"):
        scenario_controller(sc, "paper")
    with pytest.raises(ControllerError, match=r"^gains: missing key .*NeedsGains\(\) requires gains"):
        scenario_controller(sc, f"{ctrl_dir}/ctrl.py:NeedsGains")
    # Given gains reach a class that takes them; the file's flag says so.
    sc = parse_scenario(_with("controller", {"name": "ctrl.py:NeedsGains"}), "s.toml", ctrl_dir)
    assert sc.gains_given and scenario_controller(sc).inner.gains == CG1
    # Unknown [controller] keys suggest the nearest.
    _error(
        _with("controller", {"name": "ctrl.py:Hover", "optoins": {}}),
        r"^controller\.optoins: unknown key; did you mean 'options'\?",
        base_dir=ctrl_dir,
    )
    _error(_with("controller", {"options": {"class": 1}}), r"^controller\.options\.class: 'class' is not a keyword")
    # The name is checked when the file is read (a file's code is run only when the controller is built).
    _error(_with("controller", {"name": "sE3"}), r"^controller\.name: unknown controller 'sE3'; did you mean 'se3'\?")
    _error(
        _with("controller", {"name": "nope.py:X"}), r"^controller\.name: no such file '.*/nope\.py'", base_dir=ctrl_dir
    )
    _error(_with("controller", {"name": "ctrl.py:"}), r"^controller\.name: expected FILE\.py:CLASS", base_dir=ctrl_dir)


@pytest.mark.parametrize(
    "bad, pattern",
    [
        ("thrust", r"non-finite thrust \(nan\) at t = 0\.0000 s"),
        ("torque", r"non-finite torque \(\[0\.0, inf, 0\.0\]\)"),
        ("thrust_rate", r"infinite thrust_rate"),
    ],
)
def test_every_command_field_is_checked(ctrl_dir, bad, pattern):
    """Finite rotor forces with a non-finite thrust, torque or thrust_rate no longer "complete" with NaN
    in every row: the run ends as diverged at the first such step (its partial log kept)."""
    from quadfl.log import ExitStatus
    from quadfl.sim.run.simulate import simulate

    sc = parse_scenario(_with("controller", {"name": "ctrl.py:Hover", "options": {"bad": bad}}), "s.toml", ctrl_dir)
    ctrl = scenario_controller(sc)
    state = QuadState(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))
    with pytest.raises(DivergenceError, match=pattern):
        ctrl.step(0.0, state, sc.reference.sample(0.0), sc.dt)
    log = simulate(sc, controller=ctrl)
    assert log.status is not ExitStatus.COMPLETED and "non-finite" in log.message or "infinite" in log.message
    ok = scenario_controller(parse_scenario(_with("controller", {"name": "ctrl.py:Hover"}), "s.toml", ctrl_dir))
    assert np.isfinite(ok.step(0.0, state, sc.reference.sample(0.0), sc.dt).thrust)


def test_command_field_of_the_wrong_shape_is_one_line(ctrl_dir):
    sc = parse_scenario(_with("controller", {"name": "ctrl.py:Hover", "options": {"bad": "shape"}}), "s.toml", ctrl_dir)
    state = QuadState(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))
    with pytest.raises(ControllerError, match=r"^controller Hover: thrust must have shape \(\), got \(2,\)"):
        scenario_controller(sc).step(0.0, state, ReferenceSample(np.zeros((5, 3)), np.zeros(3)), 0.001)


# ---- item 5: [initial] quaternion and body_rate; item 6: attitude in degrees --------------------


def _rotation_of_quaternion(q) -> np.ndarray:
    """R of a unit quaternion (w, x, y, z), the textbook formula (independent of quadfl.model.kinematics)."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def test_initial_quaternion_and_body_rate():
    # 0.3 rad about x: phi = 0.3 exactly (to rounding).
    q = [math.cos(0.15), math.sin(0.15), 0.0, 0.0]
    s = parse_scenario(_with("initial", {"position": [0, 0, 0], "quaternion": q})).initial
    np.testing.assert_allclose(s.attitude, [0.3, 0.0, 0.0], rtol=0, atol=4 * EPS)
    # A general orientation, typed to 4 digits (|q| = 1 within 1e-3), is normalised; R agrees with it.
    q = np.array([0.8, 0.3, -0.4, 0.33])
    q4 = np.round(q / np.linalg.norm(q), 4)
    omega = np.array([0.5, -1.0, 2.0])
    s = parse_scenario(
        _with("initial", {"position": [0, 0, 0], "quaternion": q4.tolist(), "body_rate": omega.tolist()})
    ).initial
    R = _rotation_of_quaternion(q4 / np.linalg.norm(q4))
    np.testing.assert_allclose(kinematics.rotation_matrix(s.attitude), R, rtol=0, atol=8 * EPS)
    # alpha' = J(alpha)^-1 omega_B: J alpha' gives omega back, to rounding amplified by 1 / cos(theta).
    np.testing.assert_allclose(
        kinematics.euler_jacobian(s.attitude) @ s.attitude_rate,
        omega,
        rtol=0,
        atol=16 * EPS * np.abs(omega).max() / math.cos(s.attitude[1]),
    )
    _error(
        _with("initial", {"position": [0, 0, 0], "quaternion": [1.0, 0.1, 0, 0]}),
        r"^initial\.quaternion: expected a unit quaternion .*norm 1\.00499",
    )
    _error(
        _with("initial", {"position": [0, 0, 0], "quaternion": [0, 0, 0, 0]}),
        r"^initial\.quaternion: expected a unit quaternion",
    )
    _error(
        _with("initial", {"position": [0, 0, 0], "quaternion": [1e300, 1e300, 0, 0]}),
        r"^initial\.quaternion: expected a unit",
    )
    _error(
        _with("initial", {"position": [0, 0, 0], "quaternion": [1, 0, 0]}),
        r"^initial\.quaternion: expected a list of 4 numbers",
    )
    _error(
        _with("initial", {"position": [0, 0, 0], "quaternion": [1, 0, 0, 0], "attitude": [0, 0, 0]}),
        r"^initial\.quaternion: give one of attitude \(rad\), attitude_deg or quaternion, not attitude and quaternion",
    )
    _error(
        _with("initial", {"position": [0, 0, 0], "body_rate": [0, 0, 0], "attitude_rate": [0, 0, 0]}),
        r"^initial\.body_rate: give attitude_rate .* or body_rate .*, not both",
    )
    # 90 deg of pitch from a quaternion: the Euler singularity, named on the key that gave it.
    c = math.cos(math.pi / 4)
    _error(
        _with("initial", {"position": [0, 0, 0], "quaternion": [c, 0, c, 0]}),
        r"^initial\.quaternion: theta = 1\.5708 rad .*singularity",
    )


def test_degrees_typed_as_radians_are_refused():
    msg = _error(_with("initial.attitude", [30, 0, 0]), r"^initial\.attitude: roll phi = 30 rad is beyond \+-pi/2")
    assert "attitude_deg" in msg
    _error(_with("initial.attitude", [0, -2.0, 0]), r"^initial\.attitude: pitch theta = -2 rad is beyond")
    s = parse_scenario(_with("initial.attitude_deg", [30, -10, 400]))  # yaw may be any angle
    np.testing.assert_array_equal(s.initial.attitude, np.deg2rad([30, -10, 400]))
    _error(_with("initial.attitude_deg", [95, 0, 0]), r"^initial\.attitude_deg: roll phi = 95 deg is beyond")
    _error(_with("initial.attitude_deg", [0, 90, 0]), r"^initial\.attitude_deg: .*")
    # Radians within +-pi/2 still fly as before.
    np.testing.assert_array_equal(
        parse_scenario(_with("initial.attitude", [1.5, -1.0, 7.0])).initial.attitude, [1.5, -1.0, 7.0]
    )


# ---- item 6: a course not at rest run past its end, unknown keys, [plant] from [vehicle] -----------

MOVING_END = {"waypoints": [[0, 0, 0, 1, 0], [1, 1, 0, 1, 0], [2, 2, 0, 1, 0]], "end": [[0.5, 0, 0, 0]]}


def test_course_not_at_rest_is_not_run_past_its_end():
    sc = parse_scenario(_with("reference", MOVING_END, _with("duration", 2.0)))
    assert sc.with_overrides(duration=1.5).n_steps == 1500  # shorter: fine
    with pytest.raises(
        ScenarioError, match=r"^--duration: 2\.5 s runs the waypoint course past its last waypoint \(t = 2 s\)"
    ):
        sc.with_overrides(duration=2.5)
    _error(_with("reference", MOVING_END, _with("duration", 3.0)), r"^duration: 3 s runs the waypoint course past")
    with pytest.raises(ScenarioError, match=r"^sweep\.duration: 9 s runs"):
        check_duration(sc.reference, 9.0, "sweep.duration")
    with pytest.raises(ScenarioError, match=r"^duration: 4 s runs"):
        sc.with_overrides(duration=4.0, duration_key="duration")
    check_duration(sc.reference, 2.0, "x")  # at the end itself: fine
    at_rest = parse_scenario(_with("reference", {"waypoints": MOVING_END["waypoints"]}, _with("duration", 2.0)))
    assert at_rest.with_overrides(duration=5.0).n_steps == 5000  # held at rest after its end
    check_duration(load_scenario("sim1").reference, 1e6, "x")  # expressions: no end


@pytest.mark.parametrize(
    "path, value, pattern",
    [
        ("durationn", 3.0, r"^durationn: unknown key in <scenario>; did you mean 'duration'"),
        ("initial.positon", [0, 0, 0], r"^initial\.positon: unknown key; did you mean 'position'\?"),
        ("initial.attitude_degs", [0, 0, 0], r"^initial\.attitude_degs: unknown key; did you mean 'attitude_deg'"),
        ("reference.yaww", "0", r"^reference\.yaww: unknown key; did you mean 'yaw'\?"),
        ("gains", {"q": [1, 0, 0.5, 0], "r": 1.0, "omega": 1.0}, r"^gains\.omega: unknown key; did you mean 'omega_n'"),
        ("realism.rotor_limit", [0, 10], r"^realism\.rotor_limit: unknown key; did you mean 'rotor_limits'"),
        ("realism.wind", {"velocty": [1, 0, 0]}, r"^realism\.wind\.velocty: unknown key; did you mean 'velocity'\?"),
        ("controler", {"name": "se3"}, r"^controler: unknown key in <scenario>; did you mean 'controller'\?"),
    ],
)
def test_unknown_keys_suggest_the_nearest(path, value, pattern):
    _error(_with(path, value), pattern)


def test_unknown_waypoint_key_suggests_the_nearest():
    _error(
        _with("reference", {"waypoints": MOVING_END["waypoints"], "ends": [[0, 0, 0, 0]]}),
        r"^reference\.ends: unknown key in a waypoint reference; did you mean 'end'",
    )
    _error(
        _with("reference", {"waypoint": MOVING_END["waypoints"]}),
        r"^reference\.waypoint: unknown key; did you mean 'waypoints'",
    )


def _differing(a, b) -> set[str]:
    """Names of the dataclass fields in which ``a`` and ``b`` differ."""
    from dataclasses import fields

    return {
        f.name
        for f in fields(a)
        if not np.array_equal(
            np.asarray(getattr(a, f.name), dtype=object), np.asarray(getattr(b, f.name), dtype=object)
        )
    }


def test_plant_starts_from_the_vehicle():
    vehicle = {"preset": "crazyflie"}
    sc = parse_scenario(_with("plant", {"mass": 0.033}, _with("vehicle", vehicle)))
    want = parse_vehicle({**vehicle, "mass": 0.033}, key="plant").params
    assert sc.plant.params == want and sc.plant.params.mass == 0.033
    assert sc.vehicle.params.mass == PRESETS["crazyflie"]["mass"]
    # Only the mass differs from the controller's vehicle.
    assert _differing(sc.vehicle.params, sc.plant.params) == {"mass"}
    # Without [vehicle]: the paper's vehicle with that one number changed (was "plant.inertia: missing key").
    sc = parse_scenario(_with("plant", {"mass": 2.2}))
    assert _differing(sc.vehicle.params, sc.plant.params) == {"mass"} and sc.plant.params.mass == 2.2
    # A parameter vehicle: rotor_positions in [plant] replace the vehicle's arm_length and frame.
    table = {"mass": 1.2, "inertia": [0.01, 0.012, 0.02], "arm_length": 0.2, "frame": "x", "c": 0.01}
    pos = [[0.2, 0, 0], [0, -0.25, 0], [-0.2, 0, 0], [0, 0.25, 0]]
    sc = parse_scenario(_with("plant", {"rotor_positions": pos}, _with("vehicle", table)))
    assert sc.plant.params.mass == 1.2 and np.allclose(sc.plant.params.rotor_positions_B, pos)
    # An MJCF vehicle: its mass is the file's; [plant] mass alone is refused with the reason.
    mj = {"mjcf": str(ROOT / "examples/vehicles/xframe.xml")}
    _error(_with("plant", {"mass": 2.2}, _with("vehicle", mj)), r"^plant\.mass: the \[vehicle\] is an MJCF model")


# ---- item 7: waypoints -------------------------------------------------------------------------


def _dense_knots(times, values, start, end):
    """The dense reference solve (the solver quadfl used before the banded one): the full (4 n)^2 Hessian, scipy.linalg.solve."""
    n, m = values.shape
    r = 4
    h = np.diff(times)
    knots = np.zeros((n, r, m))
    knots[:, 0], knots[0, 1:], knots[-1, 1:] = values, start, end
    _, _, Q = _hermite_matrices(r)
    T = np.empty(n)
    T[0], T[-1], T[1:-1] = h[0], h[-1], 0.5 * (h[:-1] + h[1:])
    Hm = np.zeros((n * r, n * r))
    for s in range(n - 1):
        idx = np.r_[s * r : (s + 2) * r]
        g = np.concatenate([(h[s] / T[s]) ** np.arange(r), (h[s] / T[s + 1]) ** np.arange(r)])
        Hm[np.ix_(idx, idx)] += (np.mean(h) / h[s]) ** 7 * (g[:, None] * Q * g[None, :])
    z = (knots * (T[:, None] ** np.arange(r))[..., None]).reshape(n * r, m)
    free = np.zeros((n, r), bool)
    free[1:-1, 1:] = True
    free = free.reshape(-1)
    A = Hm[np.ix_(free, free)]
    z[free] = scipy.linalg.solve(A, -Hm[np.ix_(free, ~free)] @ z[~free], assume_a="pos")
    out = z.reshape(n, r, m) / (T[:, None] ** np.arange(r))[..., None]
    out[:, 0] = values
    return out, np.linalg.cond(A)


@pytest.mark.parametrize("n", [3, 4, 7, 25])
def test_banded_solve_equals_the_dense_solve(n):
    rng = np.random.default_rng(n)
    times = np.cumsum(rng.uniform(0.3, 2.0, n))
    values, start, end = rng.normal(size=(n, 4)), rng.normal(size=(3, 4)), rng.normal(size=(3, 4))
    dense, cond = _dense_knots(times, values, start, end)
    banded = min_derivative_knots(times, values, start, end)
    # Two backward-stable solves of one SPD system differ by at most ~ cond * eps relative to the
    # solution (per dimensionless unknown); 16 covers the assembly's own rounding.
    scale = np.abs(dense).max()
    assert np.abs(banded - dense).max() <= 16 * cond * EPS * scale, (np.abs(banded - dense).max(), cond)
    np.testing.assert_array_equal(banded[:, 0], values)  # through the waypoints bit for bit


@pytest.mark.parametrize("n", [5000, 20000])
def test_long_course_solves_in_linear_memory(n):
    """20 000 waypoints asked the dense solve for a (4 n)^2 matrix, 47.7 GiB (5000 were OOM-killed).
    The banded solve holds a fixed number of per-segment arrays: the largest, the 8 x 8 segment
    matrices, is 512 B per knot; with the half-dozen (8 x 4) per-segment arrays and the (6, 3 n) band,
    4 KiB per knot bounds it, against 16 n x 8 B = 640 KiB per knot (n = 5000) for the dense matrix."""
    rng = np.random.default_rng(0)
    times = np.arange(n) * 0.5
    values = rng.normal(size=(n, 4))
    zero = np.zeros((3, 4))
    tracemalloc.start()
    try:
        knots = min_derivative_knots(times, values, zero, zero)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak <= 4096 * n, peak / n
    assert np.isfinite(knots).all()
    np.testing.assert_array_equal(knots[:, 0], values)
    # The whole course (coefficients and sampling tables) too, and it passes its waypoints.
    tr = WaypointTrajectory.from_waypoints(np.column_stack([times, values]))
    s = tr.sample(times[::997])
    np.testing.assert_allclose(s.position[:, 0], values[::997, :3], rtol=0, atol=1e-9)


def test_waypoint_count_and_magnitudes_are_bounded():
    rows = [[float(i), 0.0, 0.0, 1.0, 0.0] for i in range(MAX_WAYPOINTS + 1)]
    _error(
        _with("reference", {"waypoints": rows}),
        rf"^reference\.waypoints: {MAX_WAYPOINTS + 1} rows exceed the limit of {MAX_WAYPOINTS}$",
    )
    big = 1.7976931348623157e308
    cases = [
        ([[0, 0, 0, 1, 0], [1, big, 0, 1, 0]], r"^reference\.waypoints\[1\]: value 1\.79769e\+308 exceeds 1e\+10"),
        ([[0, 0, 0, 1, 0], [1, 0, 0, -1e300, 0]], r"^reference\.waypoints\[1\]: value -1e\+300 exceeds"),
        ([[0, 0, 0, 1, 0], [big, 0, 0, 1, 0]], r"^reference\.waypoints\[1\]: time 1\.79769e\+308 exceeds 1e\+09 s"),
        (
            [[0, 0, 0, 1, 0], [1e-300, 1, 0, 1, 0], [2e-300, 2, 0, 1, 0]],
            r"^reference\.waypoints\[1\]: a segment of 1e-300 s is shorter",
        ),
    ]
    for rows, pattern in cases:
        _error(_with("reference", {"waypoints": rows}, _with("duration", 0.001)), pattern)


def test_extreme_waypoints_on_the_command_line(tmp_path):
    """No scipy "array must not contain infs or NaNs", no overflow warning before the one line."""
    f = tmp_path / "w.toml"
    f.write_text(
        'name = "w"\nduration = 1.0\ndt = 0.001\ngains = "CG1"\n[initial]\nposition = [0.0, 0.0, 1.0]\n'
        "[reference]\nwaypoints = [[0, 0, 0, 1, 0], [1e-300, 1e308, 0, 1, 0], [1, 0, 0, 1, 0]]\n"
    )
    assert_one_line_error(run_main("run", str(f), "--quiet"), "reference.waypoints[1]: value 1e+308 exceeds")


# ---- item 7: TOML and gains --------------------------------------------------------------------


def test_deeply_nested_toml_is_one_line(tmp_path):
    f = tmp_path / "deep.toml"
    f.write_text("a = " + "[" * 200_000 + "]" * 200_000 + "\n")
    t0 = time.perf_counter()
    with pytest.raises(
        ScenarioError, match=r"^scenario: .*deep\.toml nests arrays or tables 200000 deep, more than the limit of 64$"
    ):
        load_scenario(str(f))
    assert time.perf_counter() - t0 < 30  # a guard against a hang, not a timing test
    with pytest.raises(ScenarioError, match=r"^sweep spec: .* nests arrays"):
        read_toml(f, "sweep spec")
    # Brackets inside strings and comments do not count.
    g = tmp_path / "ok.toml"
    g.write_text('s = "' + "[" * 100 + '"\n# ' + "{" * 100 + "\nt = '" + "[" * 100 + "'\nu = [[1], [2]]\n")
    assert read_toml(g)["u"] == [[1], [2]]
    assert_one_line_error(run_main("run", str(f)), "nests arrays or tables 200000 deep")


def test_large_toml_refused_before_reading(tmp_path, monkeypatch):
    import quadfl.tomlfile as tomlfile

    monkeypatch.setattr(tomlfile, "MAX_TOML_BYTES", 1000)
    f = tmp_path / "big.toml"
    f.write_text("# " + "x" * 2000 + "\n")
    with pytest.raises(ScenarioError, match=r"^scenario: .*big\.toml' has 2003 bytes, more than the limit of 1000$"):
        load_scenario(str(f))
    with pytest.raises(ScenarioError, match=r"^scenario: no such file"):
        read_toml(tmp_path / "none.toml")


def test_extreme_lqr_weights_give_one_line_and_no_warning(tmp_path):
    _error(_with("gains", {"q": [1e300, 0, 0.5, 0], "r": 1.0, "omega_n": 3.0}), r"^gains\.q: LQR design failed")
    _error(_with("gains", {"q": [1, 0, 0.5, 0], "r": 1.0, "omega_n": 1e300}), r"^gains\.omega_n: yaw gains .* overflow")
    f = tmp_path / "q.toml"
    f.write_text(
        'name = "q"\nduration = 1.0\ndt = 0.001\n[gains]\nq = [1e300, 0, 0.5, 0]\nr = 1.0\nomega_n = 3.0\n'
        '[initial]\nposition = [0.0, 0.0, 0.0]\n[reference]\nx = "0"\ny = "0"\nz = "0"\nyaw = "0"\n'
    )
    assert_one_line_error(run_main("run", str(f), "--quiet"), "gains.q: LQR design failed")


# ---- property tests: mutated scenario and waypoint tables --------------------------------------

_NUM = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**400), 10**400),
    st.sampled_from([0, 1, -1, 1e-300, 1e308, 30, 90, math.pi / 2, 1.5707963]),
)
_LEAF = st.one_of(_NUM, st.booleans(), st.text(max_size=8), st.none())
_VALUE = st.recursive(
    _LEAF,
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=12,
)
_TOP = st.sampled_from(
    [
        "name",
        "duration",
        "dt",
        "gains",
        "engine",
        "initial",
        "reference",
        "controller",
        "plant",
        "vehicle",
        "durationn",
        "controler",
    ]
)
_INITIAL = st.sampled_from(
    ["position", "velocity", "attitude", "attitude_deg", "quaternion", "attitude_rate", "body_rate", "positon"]
)
_CONTROLLER = st.sampled_from(["name", "options", "optons"])


def _vec(n):
    return st.lists(_NUM, min_size=n, max_size=n)


def _no_none(v):
    """TOML has no null: a mutation never holds None (tables drop it, arrays turn it into 0)."""
    if isinstance(v, dict):
        return {k: _no_none(x) for k, x in v.items() if x is not None}
    if isinstance(v, list):
        return [0 if x is None else _no_none(x) for x in v]
    return v


def _outcome(data: dict) -> None:
    """A parsed scenario or one QuadflError line; never another exception, a warning, or a hang."""
    data = _no_none(data)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        t0 = time.perf_counter()
        try:
            sc = parse_scenario(data, "s.toml", None)
            scenario_controller(sc)  # the [controller] table's name and options, checked when built
        except QuadflError as exc:
            assert "\n" not in str(exc) and str(exc)
        else:
            assert np.isfinite(sc.initial.as_vector()).all()
            assert sc.duration > 0 and sc.dt > 0
        assert time.perf_counter() - t0 < 20
    assert not caught, [str(w.message) for w in caught]


@settings(max_examples=250, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(
        st.tuples(
            st.sampled_from(["top", "initial", "controller"]),
            st.one_of(_TOP, _INITIAL, _CONTROLLER),
            st.one_of(_VALUE, _vec(3), _vec(4)),
            st.booleans(),
        ),
        min_size=1,
        max_size=4,
    )
)
def test_mutated_scenario_tables(mutations):
    data = copy.deepcopy(BASE)
    data["controller"] = {"name": "se3", "options": {}}
    for table, key, value, delete in mutations:
        node = data if table == "top" else data.setdefault(table, {})
        if not isinstance(node, dict):
            continue
        if delete:
            node.pop(key, None)
        else:
            node[key] = value
    _outcome(data)


_CLEAN_ROW = st.lists(st.floats(-5, 5), min_size=5, max_size=5)


@settings(max_examples=200, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(_CLEAN_ROW, min_size=0, max_size=8),
    st.sampled_from(["scaled", "scaled", "sorted", "raw"]),
    st.lists(st.tuples(st.integers(0, 7), st.integers(0, 5), st.one_of(_NUM, _VALUE)), max_size=2),
    st.one_of(st.none(), st.lists(st.lists(st.floats(-2, 2), min_size=4, max_size=4), max_size=3), _VALUE),
    st.one_of(st.none(), st.lists(_vec(4), min_size=0, max_size=4)),
    st.sampled_from([0.01, 1.0, 3.5, 100.0]),
)
def test_mutated_waypoint_tables(rows, order, mutations, start, end, duration):
    """Mostly valid courses (so that the solve itself runs) with a few hostile cells, rows or tables."""
    if order == "scaled":
        rows = [[i * 0.5] + list(r[1:]) for i, r in enumerate(rows)]
    elif order == "sorted":
        rows = sorted(rows, key=lambda r: r[0])
    for i, j, value in mutations:
        if i < len(rows):
            row = rows[i]
            if j < len(row):
                row[j] = value
            else:
                row.append(value)
    ref: dict = {"waypoints": rows}
    if start is not None:
        ref["start"] = start
    if end is not None:
        ref["end"] = end
    tracemalloc.start()
    try:
        _outcome(_with("reference", ref, _with("duration", duration)))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 64 * 2**20, peak  # 8 rows at most: a few MiB


_SCENARIO_TEXT = """name = "t"
duration = 0.02
dt = 0.001
gains = "CG1"
engine = "analytic"
[initial]
position = [0.0, 0.0, 1.0]
attitude_deg = [5.0, 0.0, 0.0]
[reference]
waypoints = [[0.0, 0.0, 0.0, 1.0, 0.0], [0.01, 0.001, 0.0, 1.0, 0.0], [0.02, 0.002, 0.0, 1.0, 0.0]]
[controller]
name = "se3"
options = {}
"""


@settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(
        st.tuples(
            st.integers(0, len(_SCENARIO_TEXT)),
            st.integers(0, 4),
            st.sampled_from(
                [
                    "[",
                    "]",
                    "{",
                    "}",
                    '"',
                    "'",
                    "#",
                    "\n",
                    "=",
                    ",",
                    "1e308",
                    "-",
                    "nan",
                    "inf",
                    "9" * 400,
                    "[" * 100,
                    "\\",
                    "x",
                    "0",
                ]
            ),
        ),
        min_size=1,
        max_size=6,
    )
)
def test_mutated_scenario_text(edits):
    """Characters cut and inserted anywhere in a scenario file: valid TOML that parses, or one line."""
    from quadfl.scenario.format import loads_toml

    text = _SCENARIO_TEXT
    for pos, cut, ins in edits:
        pos = min(pos, len(text))
        text = text[:pos] + ins + text[pos + cut :]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            parse_scenario(loads_toml(text, "s.toml"), "s.toml")
        except QuadflError as exc:
            assert "\n" not in str(exc) and str(exc)
    assert not caught, [str(w.message) for w in caught]


@settings(max_examples=300, deadline=None, derandomize=True)
@given(
    st.lists(
        st.text(max_size=20)
        | st.sampled_from(
            ["k=1", "k=[1,2", "k==", "k=nan", "k=1e999", "k=" + "[" * 200, "k={a=1}", "k='x'", "1k=2", "k=\n[x]"]
        ),
        max_size=4,
    )
)
def test_mutated_controller_options(items):
    """--controller-option values: keyword arguments, or one line naming the option."""
    try:
        out = parse_controller_options(items)
    except QuadflError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("--controller-option")
    else:
        assert all(k.isidentifier() for k in out)


_FIELD = st.one_of(
    _NUM,
    st.none(),
    st.text(max_size=3),
    st.lists(_NUM, max_size=4),
    st.builds(np.array, st.lists(_NUM.filter(lambda v: not isinstance(v, int) or abs(v) < 2**53), max_size=4)),
)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(
    _FIELD,
    _FIELD,
    _FIELD,
    st.one_of(_FIELD, st.lists(_NUM, min_size=4, max_size=4), st.lists(st.text(max_size=2), min_size=4, max_size=4)),
)
def test_mutated_commands(thrust, torque, rate, forces):
    """A user controller's command with any thrust, torque and thrust_rate: accepted only when every
    field is finite (thrust_rate may be NaN), else a DivergenceError or one ControllerError line."""
    from quadfl.control.api import Command

    class Bad:
        name = "bad"

        def reset(self):
            pass

        def step(self, t, state, ref, dt):
            return Command(forces, thrust, torque, thrust_rate=rate)

    ctrl = CheckedController(Bad())
    state = QuadState(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            out = ctrl.step(0.0, state, ReferenceSample(np.zeros((5, 3)), np.zeros(3)), 0.001)
        except (ControllerError, DivergenceError) as exc:
            assert "\n" not in str(exc)
        else:
            assert np.isfinite(np.asarray(out.thrust, float)).all() and np.isfinite(np.asarray(out.torque, float)).all()
            assert np.asarray(out.torque).shape == (3,) and np.size(out.thrust) == 1
            assert not np.isinf(np.asarray(out.thrust_rate, float)).any()
            assert np.isfinite(np.asarray(out.rotor_forces, float)).all() and np.shape(out.rotor_forces) == (4,)
    assert not caught, [str(w.message) for w in caught]


# ---- errors name the file; gains decided for the controller flown ---------------------------------

FILE_TEXT = """\
name = "f"
duration = 0.02
dt = 0.001
gains = "CG1"
engine = "analytic"

[initial]
position = [0.0, 0.0, 0.0]
attitude = [0.0, 0.0, 0.0]

[reference]
x = "0"
y = "0"
z = "0"
yaw = "0"
"""


@pytest.mark.parametrize(
    ("old", "new", "expected"),
    [
        ("dt = 0.001", "dt = 0.001\ndtt = 1", "dtt: unknown key in {f}; did you mean 'dt'?"),
        ("position = [", "postion = [", "initial.postion: unknown key in {f}; did you mean 'position'?"),
        ('yaw = "0"', 'yaww = "0"', "reference.yaww: unknown key in {f}; did you mean 'yaw'?"),
        ("[initial]", "[realism]\nrotor_limit = [0, 1]\n[initial]", "realism.rotor_limit: unknown key in {f}; did you"),
        ("[initial]", "[vehicle]\nmas = 1.0\n[initial]", "vehicle.mas: unknown key in {f}; did you mean 'mass'?"),
        ('gains = "CG1"', "gains = { q = [1, 0, 0.5, 0], r = 1.0 }", "gains.omega_n: missing key in {f}"),
        ("position = [0.0, 0.0, 0.0]\n", "", "initial.position: missing key in {f}"),
        ("attitude = [0.0, 0.0, 0.0]", "attitude = [2.0, 0.0, 0.0]", "is beyond +-pi/2 (90 deg); attitude is in"),
        ('x = "0"', 'x = "sin(t"', "(in {f})"),
        ("[initial]", '[controller]\nname = "sea3"\n[initial]', "controller.name: unknown controller 'sea3'; did"),
    ],
)
def test_every_scenario_key_error_names_the_file(tmp_path, old, new, expected):
    """An error at any depth of the file says which file, as the top-level keys' errors do: 'KEY:
    unknown key in FILE; ...', 'KEY: missing key in FILE', and any other 'KEY: reason (in FILE)'."""
    path = tmp_path / "s.toml"
    assert old in FILE_TEXT
    path.write_text(FILE_TEXT.replace(old, new, 1))
    with pytest.raises(ScenarioError) as info:
        load_scenario(str(path))
    text = str(info.value)
    assert expected.format(f=path) in text and text.count(str(path)) == 1 and "\n" not in text, text
    if "unknown key" not in text and "missing key" not in text:
        assert text.endswith(f"(in {path})"), text


def test_errors_found_after_parsing_name_the_file_too(ctrl_dir, capsys):
    """The file's [controller] options and [[requirement]] formulas are checked when the run is
    prepared, after the file is parsed: their one line names the file as well."""
    from quadfl.cli import main

    path = ctrl_dir / "s.toml"
    path.write_text(FILE_TEXT + '\n[controller]\nname = "ctrl.py:Hover"\noptions = { kk = 1 }\n')
    assert main(["run", str(path), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert (
        err
        == f"quadfl: error: controller.options.kk: Hover() takes no option 'kk'; valid options: bad, k_eta, kp (in {path})"
    )
    path.write_text(FILE_TEXT + '\n[[requirement]]\nname = "r"\nformula = "always(e_pp <= 1)"\n')
    assert main(["run", str(path), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("quadfl: error: requirement 'r': unknown signal 'e_pp'") and err.endswith(f"(in {path})")


def test_gains_are_required_only_by_the_controller_flown(ctrl_dir, capsys):
    """A file without gains and without [controller] flies a --controller FILE.py:CLASS that takes none;
    a --controller that uses gains (se3, a class requiring them) is refused naming that controller
    and the file, not the paper's law; a file whose own controller uses gains flies a class that
    takes none."""
    from quadfl.cli import main

    no_gains = FILE_TEXT.replace('gains = "CG1"\n', "")
    path = ctrl_dir / "nog.toml"
    path.write_text(no_gains)
    hover = f"{ctrl_dir / 'ctrl.py'}:Hover"
    assert main(["run", str(path), "--controller", hover, "--quiet"]) == 0
    out = capsys.readouterr()
    assert "controller hover): completed at t = 0.020 s" in out.out and out.err == ""
    assert not load_scenario(str(path), controller=hover).gains_given
    for spec, who in (
        ("se3", "controller 'se3' uses it"),
        (f"{ctrl_dir / 'ctrl.py'}:NeedsGains", "NeedsGains() requires gains"),
    ):
        assert main(["run", str(path), "--controller", spec, "--quiet"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"quadfl: error: gains: missing key in {path}; ") and who in err[0]
        assert "the paper's law" not in err[0]
    # Without --controller the paper's law flies it: still refused, naming the file.
    assert main(["run", str(path), "--quiet"]) == 2
    assert f"gains: missing key in {path}; the paper's law" in capsys.readouterr().err
    # The file's own controller uses gains (se3); the one flown takes none.
    path.write_text(no_gains + '\n[controller]\nname = "se3"\n')
    assert main(["run", str(path), "--controller", hover, "--quiet"]) == 0
    assert "completed" in capsys.readouterr().out
    with pytest.raises(ScenarioError, match=r"controller 'se3' uses it"):
        load_scenario(str(path))
