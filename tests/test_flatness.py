"""Differential flatness and the feasibility verdict.

The exact inversion agrees with the paper's law at zero tracking error and with the model it inverts;
a vehicle started on a waypoint course is commanded the predicted forces to O(dt) on MuJoCo; the
closed loop predicted from an initial error matches a simulated run to O(dt); and ``quadfl check``
gives the verdicts the physics says."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from conftest import run_main
from quadfl.control.flatness import (
    FlatStartController,
    check_feasibility,
    flat_inputs,
    flat_start,
    initial_error,
    predicted_closed_loop,
    reference_inputs,
)
from quadfl.control.gains import CG1
from quadfl.control.paper import feedback_linearization_law
from quadfl.model.dynamics import angular_acceleration, translational_acceleration
from quadfl.model.params import PAPER_PARAMS, QuadParams
from quadfl.model.state import QuadState
from quadfl.scenario.format import load_scenario, parse_scenario
from quadfl.scenario.realism import Realism
from quadfl.sim.run.simulate import simulate
from quadfl.trajectory.reference import ReferenceSample
from quadfl.trajectory.waypoints import WaypointTrajectory

# A course that starts in motion (start rows), so the flat start has u != m g, u' != 0, tilt and rates.
COURSE = {
    "waypoints": [[0.0, 0.0, 0.0, 1.0, 0.2], [1.5, 1.0, 0.8, 1.6, 0.25], [3.0, 2.0, 0.5, 1.2, 0.3]],
    "start": [[0.8, 0.2, 0.3, 0.02], [0.5, -0.4, 0.2, 0.0], [0.3, 0.2, -0.1, 0.0]],
}
# A full, non-diagonal inertia tensor (the products of inertia exercise eq. (7) in full).
FULL_INERTIA = QuadParams(Ixx=1.2, Iyy=1.3, Izz=2.4, Ixy=0.05, Ixz=-0.03, Iyz=0.02)


def _course() -> WaypointTrajectory:
    return WaypointTrajectory.from_waypoints(COURSE["waypoints"], start=COURSE["start"])


def _law_on_flat_state(ref: ReferenceSample, params: QuadParams):
    f = flat_inputs(ref, params)
    state = QuadState(ref.position[:, 0], ref.position[:, 1], f.attitude, f.attitude_rate)
    return f, feedback_linearization_law(state, f.thrust, f.thrust_rate, ref, CG1, params)


@pytest.mark.parametrize("params", [PAPER_PARAMS, FULL_INERTIA], ids=["paper", "full-inertia"])
@pytest.mark.parametrize("source", ["course", "suite-fast-circle"])
def test_inversion_equals_the_law_at_zero_tracking_error(source, params):
    """On the flat state with the flat (u, u'), the law sees zero error and commands the flat forces.
    Both evaluate the same closed forms in another order: agreement to ~1e-12 of the force scale."""
    t = np.linspace(0.0, 3.0 if source == "course" else 10.0, 301)
    ref = (_course() if source == "course" else load_scenario(source).reference).sample(t)
    f, out = _law_on_flat_state(ref, params)
    assert not f.singular.any() and not out.singular.any()
    scale = max(1.0, np.abs(f.rotor_forces).max())
    np.testing.assert_allclose(out.position_error, 0.0, atol=1e-12 * max(1.0, np.abs(ref.position).max()))
    np.testing.assert_allclose(out.rotor_forces, f.rotor_forces, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(
        out.thrust_accel, f.thrust_accel, rtol=0, atol=1e-12 * max(1.0, np.abs(f.thrust_accel).max())
    )
    if source == "suite-fast-circle":
        assert np.degrees(f.tilt).max() > 50  # far from hover: the angles are not small


def test_inversion_reproduces_the_model_it_inverts():
    """Feeding the flat (u, alpha) to eq. (4) gives p_r''; the flat (alpha, alpha', tau) to eq. (3)
    gives the flat alpha''; body rate is J alpha'. An independent check through quadfl.model.dynamics."""
    t = np.linspace(0.0, 3.0, 121)
    ref = _course().sample(t)
    for params in (PAPER_PARAMS, FULL_INERTIA):
        f = flat_inputs(ref, params, t)
        np.testing.assert_allclose(
            translational_acceleration(f.attitude, f.thrust, params), ref.position[:, 2], atol=1e-12
        )
        np.testing.assert_allclose(
            angular_acceleration(f.attitude, f.attitude_rate, f.torque, params),
            f.attitude_accel,
            atol=1e-9 * max(1.0, np.abs(f.attitude_accel).max()),
        )
        np.testing.assert_allclose(params.wrench(f.rotor_forces)[:, 0], f.thrust, atol=1e-12 * f.thrust.max())


def _course_scenario(dt: float, params: QuadParams = PAPER_PARAMS):
    state, u0, du0 = flat_start(_course(), params)
    initial = {k: np.asarray(getattr(state, k)).tolist() for k in ("position", "velocity", "attitude", "attitude_rate")}
    sc = parse_scenario(
        {
            "name": "flat-start",
            "duration": 3.0,
            "dt": dt,
            "gains": "CG1",
            "engine": "mujoco",
            "initial": initial,
            "reference": COURSE,
        }
    )
    return sc, u0, du0


def test_started_on_the_course_the_law_commands_the_flat_forces_to_order_dt():
    """MuJoCo closed loop from the flat state and dynamic extension: the commanded forces equal the
    flatness prediction up to the sample-and-hold error, O(dt). Measured gap 0.25 N at dt = 2 ms,
    0.12 N at 1 ms (forces 1..10 N): halving dt halves it (ratio 2.00), which a mistake in the course's
    derivatives, the inversion or the law (an O(1) gap) would not do."""
    gaps = []
    for dt in (2e-3, 1e-3):
        sc, u0, du0 = _course_scenario(dt)
        assert abs(u0 - PAPER_PARAMS.hover_thrust) > 0.1 and abs(du0) > 0.05  # a real dynamic-extension start
        log = simulate(sc, controller=FlatStartController(CG1, PAPER_PARAMS, u0, du0))
        assert log.status.value == "completed"
        pred = flat_inputs(sc.reference.sample(log.t), PAPER_PARAMS, log.t)
        np.testing.assert_allclose(log.rotor_forces[0], pred.rotor_forces[0], atol=1e-9)  # t = 0: exact
        gaps.append(np.abs(log.rotor_forces - pred.rotor_forces).max())
    assert gaps[0] < 0.05 * np.abs(pred.rotor_forces).max()
    assert 1.8 < gaps[0] / gaps[1] < 2.2, gaps


def test_predicted_transient_matches_a_simulated_run_to_order_dt():
    """Sim 1's first 2 s: the continuous closed loop of eq. (15) inverted by flatness against the
    MuJoCo run. Row 0 is the law's command (identical); later rows differ by the hold, O(dt):
    measured 7.3 N at 2 ms, 3.5 N at 1 ms, against peaks of 552 N."""
    gaps = []
    for dt in (2e-3, 1e-3):
        sc = load_scenario("sim1").with_overrides(duration=2.0, dt=dt)
        log = simulate(sc)
        pred = predicted_closed_loop(sc, t=log.t)
        np.testing.assert_allclose(pred.rotor_forces[0], log.rotor_forces[0], rtol=1e-12)
        gaps.append(np.abs(log.rotor_forces - pred.rotor_forces).max())
    assert gaps[1] < 0.02 * np.abs(log.rotor_forces).max()
    assert 1.8 < gaps[0] / gaps[1] < 2.3, gaps


def test_sim1_peaks_come_from_its_initial_yaw_error():
    """Sim 1's +552 / -521 N at t = 0 are the law's answer to the initial error, and that is the yaw
    error psi_r(0) - psi(0) = 0.998 rad: v_psi = 9 * 0.998 rad/s^2 -> tau_z = Izz v_psi = 21 N m,
    and c = 0.01 m makes that +-540 N per rotor. Started with the reference's yaw (and yaw rate),
    the same position error asks 44 N: less than a tenth."""
    sc = load_scenario("sim1")
    _, _, out = initial_error(sc)
    np.testing.assert_allclose(out.rotor_forces, [-519.1, 551.9, -520.6, 507.4], atol=0.1)
    r0 = sc.reference.sample(0.0)
    att = np.array([0.0, 0.0, r0.yaw[0]])
    rate = np.array([0.0, 0.0, r0.yaw[1]])
    aligned = dataclasses.replace(sc, initial=QuadState(sc.initial.position, sc.initial.velocity, att, rate))
    _, _, out2 = initial_error(aligned)
    assert np.abs(out2.rotor_forces).max() < 0.1 * np.abs(out.rotor_forces).max()


def _limited(name: str, lo: float = 0.0, hi: float = 20.0):
    sc = load_scenario(name)
    return dataclasses.replace(sc, realism=Realism(rotor_limits=(lo, hi)))


def test_check_sim1_with_real_rotors_is_infeasible_from_its_initial_error():
    """[0, 20] N rotors: what the law will command leaves the limits at once (552 N at t = 0), and the
    initial transient is a cause in its own right (beyond the limits where the reference alone is not).
    The reference is not innocent either: its yaw, psi_r'' ~ 0.3 rad/s^2, needs tau_z = Izz psi_r''
    = +-18 N per rotor through c = 0.01 m for seconds, and sqrt(t + 0.1) makes t = 0 need 10^4 N."""
    f = check_feasibility(_limited("sim1"))
    assert not f.feasible and "initial transient" in f.causes
    assert f.closed_loop_extremes.peak_force == pytest.approx(551.9, abs=0.1)
    assert f.closed_loop_extremes.peak_force_time == 0.0
    assert "reference" in f.causes and f.reference_extremes.peak_force > 1e3
    line = f.verdict()
    assert "infeasible" in line and "initial error" in line and "t = 0.000 s" in line


def test_check_gentle_course_is_feasible_and_fast_one_infeasible_along_the_reference(tmp_path):
    f = check_feasibility(_limited("suite-waypoints"))
    assert f.feasible and f.causes == ()
    assert 1.0 < f.closed_loop_extremes.min_force and f.closed_loop_extremes.peak_force < 10.0
    assert np.degrees(f.reference_extremes.max_tilt) < 10.0
    # Started on the course at rest: the predicted closed loop is the reference itself.
    np.testing.assert_allclose(f.closed_loop.rotor_forces, f.reference.rotor_forces, atol=1e-9)
    # The same course three times faster (forces ~ snap ~ 1/T^4): beyond [0, 20] N along the reference.
    sc = load_scenario("suite-waypoints")
    rows = np.array(sc.reference.expressions["waypoints"])
    rows[:, 0] /= 3.0
    fast = parse_scenario(
        {
            "name": "fast",
            "duration": 5.0,
            "dt": 0.001,
            "gains": "CG1",
            "initial": {"position": rows[0, 1:4].tolist()},
            "reference": {"waypoints": rows.tolist()},
            "realism": {"rotor_limits": [0.0, 20.0]},
        }
    )
    v = check_feasibility(fast)
    assert not v.feasible and v.causes == ("reference",)
    assert v.reference_extremes.peak_force > 20.0
    assert "the reference itself" in v.verdict()
    # The command line: a table, exit 0 / 1; run prints the verdict as one warning line first.
    path = tmp_path / "fast.toml"
    path.write_text(
        'name = "fast"\nduration = 5.0\ndt = 0.001\ngains = "CG1"\n[initial]\nposition = '
        f"{rows[0, 1:4].tolist()}\n[reference]\nwaypoints = {rows.tolist()}\n"
        "[realism]\nrotor_limits = [0.0, 20.0]\n"
    )
    proc = run_main("check", str(path))
    assert proc.returncode == 1, proc.stderr
    assert "max rotor force" in proc.stdout and "INFEASIBLE" in proc.stdout and "reference itself" in proc.stdout
    proc = run_main("run", str(path), "--duration", "0.01", "--quiet")
    warnings = [ln for ln in proc.stderr.splitlines() if ln.startswith("quadfl: warning:")]
    assert proc.returncode == 0 and len(warnings) == 1 and "infeasible" in warnings[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_check_command_feasible_exit_zero():
    proc = run_main("check", "suite-waypoints", "--rotor-limits", "0,20")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "FEASIBLE" in proc.stdout and "INFEASIBLE" not in proc.stdout


def test_reference_series_api():
    """The Python API: named arrays with units on the scenario's step grid."""
    sc = load_scenario("suite-waypoints")
    f = reference_inputs(sc)
    assert f.t.shape == (sc.n_steps + 1,) and f.rotor_forces.shape == (sc.n_steps + 1, 4)
    assert set(f.UNITS) >= {"thrust", "attitude", "body_rate", "torque", "rotor_forces"}
    np.testing.assert_allclose(f.thrust[[0, -1]], PAPER_PARAMS.hover_thrust, rtol=1e-12)  # at rest at both ends


def test_run_warning_is_one_line_and_only_with_rotor_limits(capsys):
    """warn_if_infeasible (what run and sweep call): nothing without rotor limits or when feasible; one
    stderr line otherwise. The transient is the paper's law's: for another controller only the
    reference decides (suite-helix's reference is within [0, 20] N, its transient from rest is not)."""
    from quadfl.control import make_controller
    from quadfl.studies.check import warn_if_infeasible

    assert warn_if_infeasible(load_scenario("sim1")) is None  # no limits: no check, no output
    assert warn_if_infeasible(_limited("suite-waypoints")) is None
    assert capsys.readouterr().err == ""
    line = warn_if_infeasible(_limited("suite-helix"))
    err = capsys.readouterr().err.splitlines()
    assert err == [line] and line.startswith("quadfl: warning: suite-helix: infeasible") and "initial error" in line
    se3 = make_controller("se3", PAPER_PARAMS, CG1)
    assert warn_if_infeasible(_limited("suite-helix"), se3) is None


def test_continuous_analytic_loop_starts_the_extension_where_the_controller_was_reset():
    """A controller started at (u0, u0') (not hover) keeps that start on the continuous analytic
    engine too, as on MuJoCo and the held loops."""
    from quadfl.control.flatness import FlatStartController
    from quadfl.scenario.format import load_scenario
    from quadfl.sim.run.simulate import simulate

    sc = load_scenario("suite-waypoints").with_overrides(duration=0.05)
    log = simulate(sc, "analytic", controller=FlatStartController(sc.gains, sc.vehicle.params, 20.5, 0.3))
    assert log.metadata["control"] == "continuous"
    assert log.thrust[0] == 20.5 and log.thrust_rate[0] == 0.3
