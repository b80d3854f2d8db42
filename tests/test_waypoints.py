"""Waypoint references: the minimum-snap course passes through its waypoints, is smooth
across the knots, is exactly differentiated, is optimal, and works through scenarios, logs, plots
and videos; bad input is one line naming the key."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from conftest import assert_one_line_error, run_main
from quadfl.errors import ScenarioError
from quadfl.scenario.format import load_scenario, parse_scenario
from quadfl.trajectory.waypoints import (
    WaypointTrajectory,
    _derivative_tables,
    derivative_cost,
    hermite_coefficients,
    reference_from_metadata,
)

EPS = np.finfo(float).eps

ROWS = [
    [0.0, 0.0, 0.0, 1.0, 0.0],
    [2.5, 2.0, 0.5, 1.5, 0.3],
    [5.0, 2.5, 2.5, 2.0, 1.0],
    [6.0, 1.5, 3.0, 2.2, 0.8],
    [9.5, -1.0, 1.0, 1.0, 0.2],
    [11.0, 0.0, 0.0, 1.2, 0.0],
]
# Not at rest at either end, to exercise the start/end rows: (x, y, z, yaw) velocity, acceleration, jerk.
START = [[0.5, -0.2, 0.1, 0.05], [0.3, 0.1, -0.2, 0.0], [0.1, 0.0, 0.0, 0.0]]
END = [[0.2, 0.1, 0.0, 0.0]]


@pytest.fixture(scope="module")
def course() -> WaypointTrajectory:
    return WaypointTrajectory.from_waypoints(ROWS, start=START, end=END)


def _derivative(tr: WaypointTrajectory, seg: int, tau: float, k: int) -> np.ndarray:
    """d^k/dt^k of the four outputs in segment ``seg`` at normalised time tau, from the coefficients
    (any order up to 7, beyond what sample() returns)."""
    tab = _derivative_tables(tr.coefficients, 7)[k, seg]  # (8, 4)
    h = tr.times[seg + 1] - tr.times[seg]
    return (tau ** np.arange(8)) @ tab / h**k


def test_passes_through_every_waypoint(course):
    s = course.sample(np.array([r[0] for r in ROWS]))
    np.testing.assert_allclose(s.position[:, 0], np.array(ROWS)[:, 1:4], rtol=0, atol=1e-9)
    np.testing.assert_allclose(s.yaw[:, 0], np.array(ROWS)[:, 4], rtol=0, atol=1e-9)
    # The end conditions hold: start rows at t_0, end rows at t_n (missing rows are zero).
    d0, d1 = course.sample(0.0), course.sample(ROWS[-1][0])
    for k in range(3):
        np.testing.assert_allclose(d0.position[k + 1], np.array(START[k][:3]), atol=1e-9)
        np.testing.assert_allclose(d1.position[k + 1], np.array((END + [[0.0] * 4] * 2)[k][:3]), atol=1e-9)
    np.testing.assert_allclose(d0.yaw[1:], [START[0][3], START[1][3]], atol=1e-9)


def test_builtin_course_passes_its_waypoints_and_rests():
    sc = load_scenario("suite-waypoints")
    rows = np.array(sc.reference.expressions["waypoints"])
    assert len(rows) == 6 and np.ptp(rows[:, 3]) > 0  # 3-D: z varies
    s = sc.reference.sample(rows[:, 0])
    np.testing.assert_allclose(s.position[:, 0], rows[:, 1:4], atol=1e-9)
    np.testing.assert_allclose(s.yaw[:, 0], rows[:, 4], atol=1e-9)
    np.testing.assert_allclose(s.position[[0, -1], 1:4], 0.0, atol=1e-9)  # at rest at both ends
    # The scenario starts on the course: at its first waypoint, at rest.
    np.testing.assert_array_equal(sc.initial.position, rows[0, 1:4])
    after = sc.reference.sample(np.array([15.5, 16.0]))  # held at rest after the last waypoint
    np.testing.assert_allclose(after.position[:, 0], np.tile(rows[-1, 1:4], (2, 1)), atol=1e-9)
    np.testing.assert_array_equal(after.position[:, 1:], 0.0)


def test_continuous_across_knots(course):
    """Left and right limits of every derivative at every interior knot agree (relative 1e-6) up to the
    6th order: the C^6 the optimality conditions promise (the law needs through the 4th); the 7th
    jumps (it carries the waypoint constraint), so the check would see a real break."""
    n = len(course.times)
    jumps7 = []
    for k in range(7):
        scale = max(np.abs(_derivative(course, s, tau, k)).max() for s in range(n - 1) for tau in (0.0, 0.5, 1.0))
        for i in range(1, n - 1):
            left, right = _derivative(course, i - 1, 1.0, k), _derivative(course, i, 0.0, k)
            np.testing.assert_allclose(left, right, rtol=0, atol=1e-6 * scale, err_msg=f"order {k} at knot {i}")
    for i in range(1, n - 1):
        jumps7.append(np.abs(_derivative(course, i - 1, 1.0, 7) - _derivative(course, i, 0.0, 7)).max())
    assert max(jumps7) > 1e-3
    # sample() (what the controller sees) agrees with the coefficients on both sides of a knot.
    t = course.times[2]
    s_right = course.sample(t)
    s_left = course.sample(np.nextafter(t, -np.inf))
    for k in range(5):
        tol = 1e-6 * max(1.0, np.abs(s_right.position[k]).max())
        np.testing.assert_allclose(s_left.position[k], s_right.position[k], atol=tol)


def test_derivatives_agree_with_finite_differences(course):
    """Central differences of order k-1 give order k with error h^2/6 max|p^(k+2)| (truncation) plus
    about 2 eps max|p^(k-1)| / h (rounding); the tolerance is that bound with a factor 10."""
    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(course.times[0] + 0.01, course.times[-1] - 0.01, 200))
    h = 1e-4
    plus, minus = course.sample(t + h), course.sample(t - h)
    n = len(course.times)
    bound = [
        max(np.abs(_derivative(course, s, tau, k)).max() for s in range(n - 1) for tau in np.linspace(0, 1, 11))
        for k in range(7)
    ]
    for k in range(1, 5):
        fd = (plus.position[:, k - 1] - minus.position[:, k - 1]) / (2 * h)
        tol = 10 * (h * h / 6 * bound[k + 2] + 2 * EPS * bound[k - 1] / h)
        np.testing.assert_allclose(fd, course.sample(t).position[:, k], rtol=0, atol=tol, err_msg=f"order {k}")
    for k in (1, 2):
        fd = (plus.yaw[:, k - 1] - minus.yaw[:, k - 1]) / (2 * h)
        tol = 10 * (h * h / 6 * bound[k + 2] + 2 * EPS * bound[k - 1] / h)
        np.testing.assert_allclose(fd, course.sample(t).yaw[:, k], rtol=0, atol=tol, err_msg=f"yaw order {k}")


def test_optimal_against_random_feasible_perturbations(course):
    """Perturbing the free interior derivatives (orders 1..3; the waypoints and end rows stay) never
    lowers the snap cost, and the cost has no linear term there (a stationary point)."""
    J0 = course.snap_cost()
    rng = np.random.default_rng(11)
    free = np.zeros_like(course.knots, dtype=bool)
    free[1:-1, 1:] = True
    for _ in range(50):
        delta = np.where(free, rng.normal(size=course.knots.shape), 0.0) * 10.0 ** rng.uniform(-4, 0)
        Jp = derivative_cost(course.times, hermite_coefficients(course.times, course.knots + delta))
        Jm = derivative_cost(course.times, hermite_coefficients(course.times, course.knots - delta))
        assert np.all(Jp >= J0 * (1 - 1e-12)) and np.all(Jm >= J0 * (1 - 1e-12))
        # J(+d) - J(-d) = 2 grad . d vanishes, relative to the curvature J(+d) + J(-d) - 2 J0.
        curvature = Jp + Jm - 2 * J0
        assert np.all(np.abs(Jp - Jm) <= 1e-6 * curvature + 1e-9 * J0)


def _kkt_min_snap(times: np.ndarray, values: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """An independent solve: degree-7 monomials per segment in normalised time, the cost and
    constraints written directly, continuity imposed only through the 4th derivative (what the law
    asks), solved as one KKT system. Returns coefficients (S, 8)."""
    S = len(times) - 1
    h = np.diff(times)
    nc = 8 * S

    def drow(seg: int, tau: float, k: int) -> np.ndarray:
        row = np.zeros(nc)
        for j in range(k, 8):
            row[8 * seg + j] = math.factorial(j) / math.factorial(j - k) * tau ** (j - k) / h[seg] ** k
        return row

    Q = np.zeros((nc, nc))
    for s in range(S):
        for i in range(4, 8):
            for j in range(4, 8):
                ci = math.factorial(i) / math.factorial(i - 4)
                cj = math.factorial(j) / math.factorial(j - 4)
                Q[8 * s + i, 8 * s + j] = ci * cj / (i + j - 7) / h[s] ** 7
    rows, rhs = [], []
    for s in range(S):
        rows += [drow(s, 0.0, 0), drow(s, 1.0, 0)]
        rhs += [values[s], values[s + 1]]
    for k in range(1, 4):
        rows += [drow(0, 0.0, k), drow(S - 1, 1.0, k)]
        rhs += [start[k - 1], end[k - 1]]
    for s in range(S - 1):
        for k in range(1, 5):
            rows.append(drow(s, 1.0, k) - drow(s + 1, 0.0, k))
            rhs.append(0.0)
    A = np.array(rows)
    kkt = np.block([[2 * Q, A.T], [A, np.zeros((len(rows), len(rows)))]])
    sol = np.linalg.solve(kkt, np.concatenate([np.zeros(nc), rhs]))
    return sol[:nc].reshape(S, 8)


def test_matches_an_independent_kkt_solve_with_only_c4_continuity(course):
    """The minimiser among splines that are only C^4 is our C^6 spline: the optimum is unique, and
    the derivative-space solve finds it (same polynomials to 1e-8 relative)."""
    times = course.times
    for axis in range(4):
        c = _kkt_min_snap(times, course.values[:, axis], course.start[:, axis], course.end[:, axis])
        np.testing.assert_allclose(
            c, course.coefficients[:, :, axis], rtol=0, atol=1e-8 * np.abs(c).max(), err_msg=f"axis {axis}"
        )


def test_solver_is_fast_for_six_waypoints():
    import time

    rows = load_scenario("suite-waypoints").reference.expressions["waypoints"]
    t0 = time.perf_counter()
    for _ in range(20):
        WaypointTrajectory.from_waypoints(rows)
    assert (time.perf_counter() - t0) / 20 < 0.02  # measured ~0.3 ms; generous for a loaded machine


# ---- scenarios, logs, plots, videos -------------------------------------------------------------

BASE = {
    "name": "wp",
    "duration": 12.0,
    "dt": 0.001,
    "gains": "CG1",
    "initial": {"position": [0.0, 0.0, 1.0]},
    "reference": {"waypoints": copy.deepcopy(ROWS)},
}


def _with_reference(**changes) -> dict:
    d = copy.deepcopy(BASE)
    for k, v in changes.items():
        if v is None:
            d["reference"].pop(k, None)
        else:
            d["reference"][k] = v
    return d


@pytest.mark.parametrize(
    "changes, match",
    [
        (
            dict(waypoints=[[0, 0, 0, 1, 0], [1, 1, 0, 1, 0], [1, 2, 0, 1, 0]]),
            r"reference\.waypoints\[2\]: times must be strictly increasing",
        ),
        (
            dict(waypoints=[[0, 0, 0, 1, 0], [0.5, 1, 0, 1, 0], [0.2, 2, 0, 1, 0]]),
            r"reference\.waypoints\[2\]: times must",
        ),
        (
            dict(waypoints=[[0, 0, 0, 1, 0], [1, float("nan"), 0, 1, 0]]),
            r"reference\.waypoints\[1\]: values must be finite",
        ),
        (dict(waypoints=[[0, 0, 0, 1, 0], [1, 1, 0, 1]]), r"reference\.waypoints\[1\]: expected a row of 5 numbers"),
        (dict(waypoints=[[0, 0, 0, 1, 0]]), r"reference\.waypoints: need at least 2 rows"),
        (dict(waypoints=[[0, 0, 0, 1, 0], [1, "a", 0, 1, 0]]), r"reference\.waypoints\[1\]: expected numbers"),
        (dict(waypoints="0 0 0"), r"reference\.waypoints: expected a list of rows"),
        (dict(x="cos(t)"), r"reference\.x: give either waypoints or x, y, z, yaw expressions, not both"),
        (dict(speed=1.0), r"reference\.speed: unknown key"),
        (dict(method="min-jerk"), r"reference\.method: unknown method 'min-jerk'"),
        (dict(start=[[1, 0, 0]]), r"reference\.start\[0\]: expected a row of 4 numbers"),
        (dict(start=[[0, 0, 0, 0]] * 4), r"reference\.start: expected 1 to 3 rows"),
        (
            dict(end=[[1, 0, 0, 0]]),
            r"^duration: 12 s runs the waypoint course past its last waypoint \(t = 11 s\), where it is not at rest",
        ),
    ],
)
def test_bad_waypoints_name_the_key(changes, match):
    with pytest.raises(ScenarioError, match=match):
        parse_scenario(_with_reference(**changes))


def test_bad_waypoints_on_the_command_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(
        'name = "b"\nduration = 1.0\ndt = 0.01\ngains = "CG1"\n[initial]\nposition = [0.0, 0.0, 1.0]\n'
        "[reference]\nwaypoints = [[0.0, 0, 0, 1, 0], [0.0, 1, 0, 1, 0]]\n"
    )
    assert_one_line_error(run_main("check", str(bad)), "reference.waypoints[1]", "strictly increasing")


def test_log_metadata_round_trips_and_plots_use_it():
    """A waypoint run's log names its course in metadata (JSON); the reference rebuilt from it is the
    same, so eq. (15)'s prediction of plots.linear_prediction works on the saved log."""
    from quadfl.sim.run.simulate import simulate
    from quadfl.viz.plots import linear_prediction

    sc = load_scenario("suite-waypoints").with_overrides(duration=0.5, dt=0.002)
    log = simulate(sc)
    meta = json.loads(json.dumps(log.metadata))
    ref = reference_from_metadata(meta["reference"])
    t = np.linspace(0, 16, 101)
    np.testing.assert_array_equal(ref.sample(t).position, sc.reference.sample(t).position)
    np.testing.assert_array_equal(log.ref_position, sc.reference.sample(log.t).position[:, 0])
    pred = linear_prediction(log)
    assert pred.max_position_deviation < 1e-3  # started on the course: the error stays ~0


def test_video_draws_the_waypoints():
    """The replay adds one small orange sphere per distinct waypoint to the scene (the course starts and
    ends at (0, 0, 1): 5 spheres for 6 waypoints)."""
    from quadfl.sim.run.simulate import simulate
    from quadfl.viz.render import WAYPOINT_RGBA, LogReplay, RenderError

    log = simulate(load_scenario("suite-waypoints").with_overrides(duration=0.2, dt=0.002))
    try:
        replay = LogReplay([log], 160, 120, "wide", overlay=False)
    except RenderError as exc:  # no OpenGL here: test_render skips the same way
        pytest.skip(str(exc))
    with replay:
        replay.update_scene(0.1)
        scn = replay.renderer.scene
        spheres = [scn.geoms[i] for i in range(scn.ngeom) if np.allclose(scn.geoms[i].rgba, WAYPOINT_RGBA, atol=1e-6)]
        expected = sorted({tuple(r[1:4]) for r in log.metadata["reference"]["waypoints"]})
        assert len(spheres) == len(expected) == 5
        centres = sorted(tuple(np.round(g.pos, 6)) for g in spheres)
        np.testing.assert_allclose(centres, expected, atol=1e-6)
