"""Closed loop: the error follows the linear dynamics (15) and (9); MuJoCo and analytic agree to
O(dt); runs are deterministic; failures keep their partial log."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from quadfl.control.gains import error_system
from quadfl.control.paper import feedback_linearization_law
from quadfl.log import ExitStatus
from quadfl.model.params import PAPER_PARAMS as P
from quadfl.scenario.format import load_scenario, parse_scenario
from quadfl.sim.run.simulate import simulate

HORIZON = 4.0  # s of Sim 1: covers the large initial transient (|f| > 500 N)


def _sim1(dt: float, duration: float = HORIZON):
    return load_scenario("sim1").with_overrides(dt=dt, duration=duration)


def _linear_prediction(log, scenario):
    """e(t) = expm((A - B K) t) e(0) (eq. 15/16) and e_psi from eq. (9), on the log's time grid."""
    A, B = error_system()
    Acl = A - B @ scenario.gains.K_matrix
    x0 = scenario.initial
    e0 = feedback_linearization_law(
        x0, P.hover_thrust, 0.0, scenario.reference.sample(0.0), scenario.gains, P
    ).position_error
    dt = scenario.dt
    Phi = expm(Acl * dt)
    e = np.empty((log.n, 12))
    e[0] = e0.reshape(-1)  # (e_p, e_p', e_p'', e_p''') stacked
    for k in range(1, log.n):
        e[k] = Phi @ e[k - 1]
    k1, k2 = scenario.gains.k_psi
    r0 = scenario.reference.sample(0.0).yaw
    y = np.array([x0.attitude[2] - r0[0], x0.attitude_rate[2] - r0[1]])
    Phi_y = expm(np.array([[0, 1], [-k1, -k2]]) * dt)
    ey = np.empty(log.n)
    for k in range(log.n):
        ey[k] = y[0]
        y = Phi_y @ y
    return e[:, :3], ey


def test_continuous_loop_is_exactly_linear():
    """The ideal closed loop (law inside RK4) follows eq. (15) and eq. (9) to RK4 precision.

    Any mistake in the law (a wrong sign or a missing term of eq. 12) leaves a gap of order 0.1 m.
    What remains is RK4's global error, 4th order in dt: the test checks that it falls by ~16 when
    dt halves, and its size at dt = 1 ms (measured 1.3e-9 m, driven by Sim 1's z reference, whose
    high derivatives at t = 0 are large: the 4th derivative is -2964 m/s^4).
    """
    gaps, yaw_gaps = [], []
    for dt in (0.002, 0.001):
        sc = _sim1(dt)
        log = simulate(sc, "analytic", analytic_control="continuous")
        assert log.status is ExitStatus.COMPLETED
        e_pred, ey_pred = _linear_prediction(log, sc)
        gaps.append(np.abs(log.position_error - e_pred).max())
        yaw_gaps.append(np.abs(log.yaw_error - ey_pred).max())
    assert 12.0 < gaps[0] / gaps[1] < 20.0, gaps
    assert 12.0 < yaw_gaps[0] / yaw_gaps[1] < 20.0, yaw_gaps
    assert gaps[1] < 1e-8 and yaw_gaps[1] < 1e-11


def test_mujoco_follows_linear_prediction_to_first_order_in_dt():
    """On MuJoCo the forces are held over each step: the gap to eq. (15) is O(dt), halving with dt."""
    gaps = []
    yaw_gaps = []
    for dt in (0.002, 0.001, 0.0005):
        sc = _sim1(dt)
        log = simulate(sc, "mujoco")
        e_pred, ey_pred = _linear_prediction(log, sc)
        gaps.append(np.abs(log.position_error - e_pred).max())
        yaw_gaps.append(np.abs(log.yaw_error - ey_pred).max())
    for g in (gaps, yaw_gaps):
        r1, r2 = g[0] / g[1], g[1] / g[2]
        assert 1.7 < r1 < 2.3 and 1.7 < r2 < 2.3, g
    # size: the initial error is ~1.5 m and the held thrust lags the ideal by dt/2 per step
    assert gaps[1] < 0.05 * 1.5


def test_mujoco_and_analytic_closed_loops_agree_to_order_dt():
    """Sim 1 on both engines: held-control MuJoCo vs continuous analytic, O(dt); vs held analytic,
    RK4 precision (the same discrete loop on two integrators of the same model)."""
    gaps = []
    for dt in (0.002, 0.001):
        sc = _sim1(dt)
        mj = simulate(sc, "mujoco")
        cont = simulate(sc, "analytic")
        gaps.append(np.abs(mj.position - cont.position).max())
        if dt == 0.001:
            held = simulate(sc, "analytic", analytic_control="held")
            np.testing.assert_allclose(mj.position, held.position, rtol=0, atol=1e-9)
            np.testing.assert_allclose(mj.rotor_forces, held.rotor_forces, rtol=0, atol=1e-6)  # ~500 N peaks
    assert 1.7 < gaps[0] / gaps[1] < 2.3, gaps


def test_any_scenario_runs_on_both_engines(tmp_path):
    """A user scenario (not a built-in): helix with yaw ramp from a tilted, moving start."""
    sc = parse_scenario(
        {
            "name": "helix",
            "duration": 3.0,
            "dt": 0.001,
            "gains": {"q": [1.0, 0.0, 0.5, 0.0], "r": 0.01, "omega_n": 2.0},
            "initial": {
                "position": [1.0, 0.0, 0.5],
                "velocity": [0.0, 0.5, 0.0],
                "attitude": [0.1, -0.1, 0.3],
                "attitude_rate": [0.0, 0.2, 0.0],
            },
            "reference": {"x": "cos(0.5*t)", "y": "sin(0.5*t)", "z": "0.5 + 0.2*t", "yaw": "0.3 + 0.1*t"},
        }
    )
    a, b = simulate(sc, "mujoco"), simulate(sc, "analytic")
    assert a.status is b.status is ExitStatus.COMPLETED
    assert np.abs(a.position - b.position).max() < 5e-3


def test_runs_are_bit_identical():
    sc = _sim1(0.001, 1.0)
    for engine in ("mujoco", "analytic"):
        a, b = simulate(sc, engine), simulate(sc, engine)
        for name, arr in a.arrays.items():
            np.testing.assert_array_equal(arr, b.arrays[name], err_msg=name)


def test_log_rows_and_schema():
    sc = _sim1(0.001, 0.5)
    log = simulate(sc, "mujoco")
    assert log.n == 501 and log.t[0] == 0.0 and log.t[-1] == pytest.approx(0.5, abs=1e-12)
    np.testing.assert_array_equal(log.position[0], sc.initial.position)
    assert log.thrust[0] == P.hover_thrust and log.thrust_rate[0] == 0.0
    np.testing.assert_allclose(log.rotor_forces.sum(axis=1), log.thrust, rtol=1e-12)


FREE_FALL = {
    "name": "free-fall",
    "duration": 5.0,
    "dt": 0.001,
    "gains": "CG1",
    "initial": {"position": [0.0, 0.0, 10.0]},
    # p_r'' = -g: the law must drive u -> 0, where N is singular
    "reference": {"x": "0", "y": "0", "z": "10 - 4.905*t**2", "yaw": "0"},
}


@pytest.mark.parametrize("engine", ["mujoco", "analytic"])
def test_singular_midway_keeps_partial_log(engine):
    log = simulate(parse_scenario(FREE_FALL), engine)
    assert log.status is ExitStatus.SINGULAR
    assert "singular" in log.message and "t = " in log.message and "u = " in log.message
    assert 1 < log.n < 5001
    assert np.all(np.isfinite(log.rotor_forces)) and np.all(np.isfinite(log.position))
    assert log.thrust[-1] < 0.1 * P.hover_thrust


def test_yaw_tracks_continuously_past_pi_on_mujoco():
    """A yaw ramp through +-pi (twice): the plant reports a continuous yaw and the law tracks it."""
    sc = parse_scenario(
        {
            "name": "spin",
            "duration": 5.0,
            "dt": 0.001,
            "gains": "CG1",
            "initial": {"position": [0.0, 0.0, 1.0]},
            "reference": {"x": "0", "y": "0", "z": "1", "yaw": "1.5*t"},
        }
    )
    log = simulate(sc, "mujoco")
    psi = log.attitude[:, 2]
    assert psi[-1] > 2 * np.pi  # it went past pi, and past 2 pi
    assert np.abs(np.diff(psi)).max() < 1.5 * 0.001 * 2  # no 2 pi jumps: |psi'| ~ 1.5 rad/s
    # eq. (9) from e_psi(0) = 0, e_psi'(0) = -1.5: |e_psi| <= 1.5 / (e * omega_n) ~ 0.18 rad, then decays
    assert np.abs(log.yaw_error).max() < 0.2
    assert abs(log.yaw_error[-1]) < 1e-3
