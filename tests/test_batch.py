"""Batched closed loop (quadfl.sim.run.batch) and the realism toggles (quadfl.scenario.realism).

Each simulation of a batch must equal its single run bit for bit (same code, same order of floating
point operations, libm transcendental functions in the state read-out); the physics checks derive
their tolerances from the model and the integrator, as stated next to each.
"""

from __future__ import annotations

from dataclasses import replace

import mujoco
import numpy as np
import pytest

from quadfl.control.gains import CG1
from quadfl.errors import ScenarioError
from quadfl.log import LOG_ARRAYS
from quadfl.model.params import PAPER_PARAMS
from quadfl.model.state import QuadState
from quadfl.scenario.format import load_scenario, parse_realism, parse_scenario
from quadfl.sim.metrics import summarize
from quadfl.sim.plant import AnalyticPlant, build_mujoco_model
from quadfl.sim.run.batch import case, simulate_batch
from quadfl.sim.run.simulate import simulate

SIM1 = load_scenario("sim1")


def _assert_same_as_single(res, scenario, overrides, i, extra=("applied_forces", "saturated")):
    sc, plant = case(scenario, overrides, i)
    single = simulate(sc, plant_params=plant)
    logged = res.log(i)
    assert logged.metadata["status"] == single.metadata["status"]
    assert logged.metadata["message"] == single.metadata["message"]
    names = list(LOG_ARRAYS) + [k for k in extra if k in single.arrays]
    for name in names:
        np.testing.assert_array_equal(logged.arrays[name], single.arrays[name], err_msg=f"sim {i}: {name}")
    return single


def test_batch_equals_single_runs_paper_model():
    sc = SIM1.with_overrides(duration=0.3)
    ov = {
        "initial.position.x": np.array([0.0, 0.4, -0.3]),
        "initial.velocity.z": np.array([0.0, 0.5, -0.2]),
        "initial.attitude.psi": np.array([0.0, 1.0, 3.1]),  # near pi: the yaw unwrap per simulation
        "initial.attitude_rate.phi": np.array([0.0, 0.2, -0.1]),
    }
    res = simulate_batch(sc, overrides=ov)
    assert list(res.status) == ["completed"] * 3
    for i in range(3):
        single = _assert_same_as_single(res, sc, ov, i)
        # Online metrics agree with quadfl.sim.metrics.summarize of the full log (summation order differs:
        # running sum vs numpy's pairwise mean, so a few ulp; 1e-12 relative is far above that).
        m = summarize(single)
        for key in (
            "final_position_error",
            "rms_position_error",
            "max_position_error",
            "final_yaw_error",
            "peak_rotor_force",
            "min_rotor_force",
            "max_tilt",
        ):
            np.testing.assert_allclose(res.metrics[key][i], getattr(m, key), rtol=1e-12, atol=1e-15, err_msg=key)


def test_n_equals_one_and_default_scenario_path():
    sc = SIM1.with_overrides(duration=0.05)
    res = simulate_batch(sc)  # no overrides: N = 1, the scenario as it is
    assert res.n == 1 and res.rows[0] == sc.n_steps + 1
    single = simulate(sc)
    for name in LOG_ARRAYS:
        np.testing.assert_array_equal(res.log(0).arrays[name], single.arrays[name], err_msg=name)


def test_batch_equals_single_runs_with_every_toggle_and_plant_mismatch():
    sc = SIM1.with_overrides(duration=0.25)
    sc = replace(
        sc,
        realism=parse_realism(
            {
                "rotor_limits": [0.5, 14.0],
                "rotor_lag": 0.02,
                "control_dt": 0.002,
                "seed": 3,
                "noise": {"position": 0.01, "velocity": 0.02, "attitude": 0.002, "attitude_rate": 0.01},
                "wind": {"velocity": [2.0, -1.0, 0.0], "gust_std": 1.0, "gust_time": 0.5, "drag": 0.1},
            },
            sc.dt,
        ),
    )
    ov = {
        "plant.mass": np.array([2.0, 2.3, 1.7]),
        "plant.inertia_scale": np.array([1.0, 1.2, 0.8]),
        "plant.Izz": np.array([2.4832, 2.0, 2.4]),  # each a rigid body: Izz <= Ixx + Iyy = 2.4832
        "plant.arm_length": np.array([0.2, 0.22, 0.18]),
        "plant.c": np.array([0.01, 0.012, 0.008]),
        "realism.seed": np.array([1, 2, 3]),
        "realism.rotor_lag": np.array([0.02, 0.04, 0.01]),
        "realism.rotor_limits.max": np.array([14.0, 11.0, 40.0]),
        "realism.wind.drag": np.array([0.1, 0.2, 0.05]),
    }
    res = simulate_batch(sc, overrides=ov, nthread=2)
    for i in range(3):
        single = _assert_same_as_single(res, sc, ov, i)
        assert single.metadata["plant_params"]["mass"] == ov["plant.mass"][i]


def test_failed_simulations_stop_with_reason_while_others_run():
    sc = SIM1.with_overrides(duration=0.1)
    # Sim 1 starts at theta = 1.5707 (|cos theta| = 8e-5 < 1e-3: singular at t = 0); sim 2 at
    # |p'| = 2e6 m/s (> the 1e6 divergence limit after the first step).
    ov = {"initial.attitude.theta": np.array([0.0, 1.5707, 0.0]), "initial.velocity.x": np.array([0.0, 0.0, 2e6])}
    res = simulate_batch(sc, overrides=ov, record="full")
    assert list(res.status) == ["completed", "singular", "diverged"]
    assert list(res.rows) == [sc.n_steps + 1, 0, 1]
    assert "singular" in res.messages[1] and "diverged" in res.messages[2]
    for i in range(3):
        _assert_same_as_single(res, sc, ov, i)
    assert not res.metrics["converged"][1] and not res.metrics["converged"][2]
    # The completed simulation's figures are finite; the failed ones never leak NaN into the envelope
    # of the rows they recorded.
    assert np.isfinite([v[0] for v in res.metrics.values()]).all()
    assert np.isnan(res.envelope[1]).all() and np.isfinite(res.envelope[0]).all()


def test_mass_mismatch_gives_the_steady_offset_of_eqs_4_and_15():
    """Plant mass m_p = rho m, controller nominal m, hover reference z_r = 1, CG1.

    At hover the plant needs u = m_p g (eq. 4: z'' = u / m_p - g = 0), but the controller's model
    derivative is e_z'' = u / m - g = (rho - 1) g != 0, and e', e''' = 0. The law has no integral
    action, so the equilibrium of eq. (15), 0 = -K3 e'' - K1 e, leaves
        e_z = -(K3 / K1) (rho - 1) g      (heavier plant: below the reference; lighter: above).
    The real z loop is rho e'''' + rho K4 e''' + rho K3 e'' + K2 e' + K1 e = -K3 (rho - 1) g (the
    plant's p'''' is u'' / m_p, the law's model u'' / m), so the transient decays at the slowest
    root of that quartic; after T the remaining transient is below |e_ss| e^(sigma T) times a modest
    factor (10 here; the initial error is (0, 0) in e, e', and e_ss sets the scale).
    """
    text = {
        "name": "hover",
        "duration": 15.0,
        "dt": 0.005,
        "gains": "CG1",
        "initial": {"position": [0.0, 0.0, 1.0]},
        "reference": {"x": "0", "y": "0", "z": "1", "yaw": "0"},
    }
    sc = parse_scenario(text)
    rho = np.array([1.0, 1.1, 0.9])
    res = simulate_batch(sc, overrides={"plant.mass": rho * PAPER_PARAMS.mass}, record="full")
    assert (res.status == "completed").all()
    K1, K2, K3, K4 = CG1.K[:, 2]
    g = PAPER_PARAMS.g
    for i, r in enumerate(rho):
        predicted = -(K3 / K1) * (r - 1.0) * g
        sigma = max(np.roots([r, r * K4, r * K3, K2, K1]).real)
        tol = 10.0 * max(abs(predicted), 1e-3) * np.exp(sigma * sc.duration) + 1e-9
        ez = res.log(i).position_error[-1]
        assert abs(ez[2] - predicted) < tol, (r, ez[2], predicted, tol)
        assert abs(ez[0]) < 1e-9 and abs(ez[1]) < 1e-9  # no offset off the thrust axis
    # +10 %: about -1.085 m with CG1 (K3 / K1 = 1.106).
    assert -1.09 < res.log(1).position_error[-1, 2] < -1.08


def test_saturation_is_never_exceeded_in_the_plant():
    sc = SIM1.with_overrides(duration=0.5)
    f_min, f_max = 1.0, 8.0
    for realism in ({"rotor_limits": [f_min, f_max]}, {"rotor_limits": [f_min, f_max], "rotor_lag": 0.03}):
        s = replace(sc, realism=parse_realism(realism, sc.dt))
        res = simulate_batch(s, overrides={"initial.position.x": np.array([0.0, 0.5])})
        cmd = res.arrays["rotor_forces"]
        applied = res.arrays["applied_forces"]  # ctrl after the clip; with lag, the actuator state act
        assert np.nanmax(cmd) > f_max  # the command asks for more: the limit is exercised
        assert np.nanmin(applied) >= f_min and np.nanmax(applied) <= f_max
        assert (res.metrics["time_in_saturation"] > 0).all()
        assert (res.metrics["peak_applied_force"] <= f_max).all()


def test_rotor_lag_step_response_is_first_order():
    """ctrl steps from 0 to F at t = 0 with act(0) = 0: the rotor force is F (1 - e^(-t / tau)).

    RK4 on the linear filter multiplies by the 4th-order Taylor polynomial of e^(-h / tau) per step,
    a relative error of (h / tau)^5 / 120; over n steps at most n times that.
    """
    dt, tau, F, n = 0.001, 0.02, 6.0, 200
    model = build_mujoco_model(dt, rotor_lag=tau)
    data = mujoco.MjData(model)
    mujoco.mj_resetData(model, data)
    data.ctrl[:] = F
    t, act = [], []
    for _ in range(n):
        t.append(data.time)
        act.append(data.act.copy())
        mujoco.mj_step(model, data)
    t, act = np.array(t), np.array(act)
    tol = F * n * (dt / tau) ** 5 / 120 * 2 + 1e-12
    np.testing.assert_allclose(act, F * (1 - np.exp(-t / tau))[:, None] * np.ones(4), atol=tol, rtol=0)
    mujoco.mj_forward(model, data)
    np.testing.assert_array_equal(data.actuator_force, data.act)  # force = act (gain 1, no bias)
    # The analytic plant's lag is the same filter in the same RK4.
    plant = AnalyticPlant(dt, PAPER_PARAMS, tau)
    plant.reset(QuadState(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)), rotor=np.zeros(4))
    forces = []
    for _ in range(n):
        forces.append(plant.rotor.copy())
        plant.step(np.full(4, F))
    np.testing.assert_allclose(np.array(forces), act, atol=1e-12, rtol=0)


def test_noise_is_reproducible_by_seed():
    sc = SIM1.with_overrides(duration=0.1)
    noisy = replace(sc, realism=parse_realism({"noise": {"position": 0.01, "attitude": 0.01}, "seed": 7}, sc.dt))
    a, b = simulate(noisy), simulate(noisy)
    np.testing.assert_array_equal(a.rotor_forces, b.rotor_forces)
    other = simulate(replace(noisy, realism=replace(noisy.realism, seed=8)))
    clean = simulate(sc)
    assert not np.array_equal(a.rotor_forces, other.rotor_forces)
    assert not np.array_equal(a.rotor_forces, clean.rotor_forces)
    # The true state is logged, the noise only enters through the controller: row 0 is the same.
    np.testing.assert_array_equal(a.position[0], clean.position[0])
    # Two simulations of a batch with the same seed see the same noise.
    res = simulate_batch(noisy, overrides={"realism.seed": np.array([7, 7, 8])})
    np.testing.assert_array_equal(res.arrays["rotor_forces"][0], a.rotor_forces)
    np.testing.assert_array_equal(res.arrays["rotor_forces"][1], a.rotor_forces)
    np.testing.assert_array_equal(res.arrays["rotor_forces"][2], other.rotor_forces)


def test_toggles_off_keep_the_paper_path_and_analytic_supports_toggles():
    sc = SIM1.with_overrides(duration=0.1)
    assert not sc.realism.active
    log = simulate(sc)
    assert "realism" not in log.metadata and "applied_forces" not in log.arrays
    # The analytic plant with lag, wind and limits matches MuJoCo to rounding over a short horizon
    # (both RK4 with the same held inputs; the core tests bound the engines' difference the same way).
    s = replace(
        sc,
        realism=parse_realism(
            {"rotor_lag": 0.02, "rotor_limits": [0.0, 20.0], "wind": {"velocity": [3.0, 0.0, 0.0], "drag": 0.2}}, sc.dt
        ),
    )
    mj, an = simulate(s), simulate(s, engine="analytic")
    assert an.metadata["control"] == "held"
    np.testing.assert_allclose(an.position, mj.position, atol=1e-12)
    np.testing.assert_allclose(an.arrays["applied_forces"], mj.arrays["applied_forces"], atol=1e-12)
    # The wind pushes the vehicle along +x relative to the windless run (F = drag |w - v| (w - v)).
    assert (
        mj.position[-1, 0]
        > simulate(replace(s, realism=replace(s.realism, drag=0.0, wind_velocity=(0.0, 0.0, 0.0)))).position[-1, 0]
    )


@pytest.mark.parametrize(
    "table, needle",
    [
        ({"rotor_limits": [5.0, 1.0]}, "realism.rotor_limits: need f_min < f_max"),
        ({"rotor_limits": [1.0]}, "realism.rotor_limits"),
        ({"rotor_lag": -0.1}, "realism.rotor_lag: must be >= 0"),
        ({"control_dt": 0.0015}, "realism.control_dt"),
        ({"noise": {"heading": 0.1}}, "realism.noise.heading: unknown key"),
        ({"wind": {"velocity": [1.0, 0.0, 0.0]}}, "realism.wind.drag"),
        ({"seed": -1}, "realism.seed"),
        ({"lag": 0.1}, "realism.lag: unknown key"),
    ],
)
def test_bad_realism_tables_name_the_key(table, needle):
    text = {
        "name": "x",
        "duration": 1.0,
        "dt": 0.001,
        "gains": "CG1",
        "initial": {"position": [0, 0, 0]},
        "reference": {"x": "0", "y": "0", "z": "0", "yaw": "0"},
        "realism": table,
    }
    with pytest.raises(ScenarioError, match=needle.replace(".", r"\.").replace("[", r"\[")) as exc:
        parse_scenario(text)
    assert "\n" not in str(exc.value)


def test_thread_groups_change_nothing():
    """nthread=2 with groups (each thread its own Batch and share of the law) = one Batch on 2 threads."""
    sc = SIM1.with_overrides(duration=0.05)
    ov = {"initial.position.x": np.linspace(-0.3, 0.3, 5), "initial.attitude.theta": np.array([0, 0, 1.5707, 0, 0.0])}
    a = simulate_batch(sc, overrides=ov, nthread=2, group=True)
    b = simulate_batch(sc, overrides=ov, nthread=2, group=False)
    assert list(a.status) == list(b.status) and a.messages == b.messages
    for name in a.arrays:
        np.testing.assert_array_equal(a.arrays[name], b.arrays[name], err_msg=name)
    for name in a.metrics:
        np.testing.assert_array_equal(a.metrics[name], b.metrics[name], err_msg=name)


def test_an_error_in_a_lane_reaches_the_caller():
    """Lanes run on worker threads: an exception in one (here its progress callback) is raised by
    simulate_batch, not lost in the thread, and the lane stops where it was raised."""
    sc = SIM1.with_overrides(duration=2.0)
    seen = []

    def progress(k):
        seen.append(k)
        if k >= 100:
            raise RuntimeError("stopped at step 100")

    with pytest.raises(RuntimeError, match="stopped at step 100"):
        simulate_batch(
            sc, 64, {"initial.position.x": np.linspace(-0.1, 0.1, 64)}, nthread=2, record="metrics", progress=progress
        )
    assert max(seen) == 100  # only the first lane reports; it stopped where it raised


def test_lanes_take_one_controller_per_simulation():
    """A list of compiled controllers (one per simulation, as compare passes them) is split with the
    simulations: lanes give the same runs as one Batch."""
    sc = SIM1.with_overrides(duration=0.05)
    names = ["paper", "se3", "pid", "small-angle"] * 2
    a = simulate_batch(sc, len(names), controller=names, nthread=2, group=True)
    b = simulate_batch(sc, len(names), controller=names, nthread=2, group=False)
    assert list(a.status) == list(b.status) == ["completed"] * len(names)
    for name in a.arrays:
        np.testing.assert_array_equal(a.arrays[name], b.arrays[name], err_msg=name)
    # and the simulations did fly their own laws: the paper's and SE(3)'s commands differ
    assert not np.array_equal(a.arrays["rotor_forces"][0], a.arrays["rotor_forces"][1])
