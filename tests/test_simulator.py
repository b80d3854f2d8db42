"""The stepped simulator (quadfl.Simulator, quadfl.BatchSimulator) against the closed-loop runner.

* A Simulator stepped with a controller's commands equals ``simulate()`` flown by that controller,
  bit for bit: an open-loop controller (a precomputed command sequence, a user's Python controller:
  simulate's Python loops) on both engines, without and with the realism toggles, and with rotor
  speeds, aerodynamics, ground effect and latency; and the paper's law in Python stepping the
  Simulator equals simulate()'s compiled loop with that law (noise and latency on: the state the
  Simulator returns is what the law reads).
* BatchSimulator lane k equals a single Simulator of lane k's case (its overrides), bit for bit.
* A reset in the middle of a batch restarts only its lanes; a failing lane ends only itself.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from quadfl.control.api import Command
from quadfl.control.paper import FeedbackLinearizationController
from quadfl.scenario.format import load_scenario, parse_realism, parse_scenario
from quadfl.sim.run.batch.overrides import case
from quadfl.sim.run.simulate import simulate
from quadfl.sim.run.simulator import BatchSimulator, Simulator, Wrench

REALISM = {
    "rotor_limits": [0.5, 14.0],
    "rotor_lag": 0.02,
    "control_dt": 0.002,
    "seed": 3,
    "noise": {"position": 0.01, "velocity": 0.02, "attitude": 0.002, "attitude_rate": 0.01},
    "wind": {"velocity": [2.0, -1.0, 0.0], "gust_std": 1.0, "gust_time": 0.5, "drag": 0.1},
    "latency": 0.003,
}
# Rotor speeds, RotorPy's aerodynamics, ground effect, wind and gusts, latency, limits that bind.
EFFECTS = {
    "name": "stepped-effects",
    "duration": 0.3,
    "dt": 0.002,
    "gains": "CG1",
    "initial": {"position": [0.0, 0.0, 0.15], "velocity": [0.3, -0.2, 0.1], "attitude": [0.05, -0.04, 0.1]},
    "reference": {"x": "0.5*sin(t)", "y": "0.5 - 0.5*cos(t)", "z": "0.2 + 0.2*t", "yaw": "0.3*t"},
    "vehicle": {"preset": "hummingbird", "aero": {"k_flap": 2e-6}, "rotor": {"rotor_speed_min": 420.0}},
    "realism": {
        "wind": {"velocity": [1.5, -0.5, 0.2], "gust_std": 0.5, "gust_time": 0.3, "drag": 0.02},
        "ground_effect": {},
        "rotor_limits": [0.0, 1.3],
        "latency": 0.004,
        "seed": 4,
    },
}


class OpenLoop:
    """A user's controller that ignores the state: it returns a precomputed command sequence."""

    name = "open-loop"

    def __init__(self, forces: np.ndarray, mixer: np.ndarray):
        self.forces, self.mixer, self.i = forces, mixer, 0

    def reset(self) -> None:
        self.i = 0

    def step(self, t, state, ref, dt) -> Command:
        f = self.forces[self.i]
        self.i += 1
        w = self.mixer @ f
        return Command(rotor_forces=f, thrust=float(w[0]), torque=w[1:], thrust_rate=0.25 * self.i)


def _commands(sc, n: int, seed: int = 7) -> np.ndarray:
    """Commands about hover: a random walk of each rotor's force (tilts of a few degrees)."""
    p = sc.plant_vehicle.params
    walk = np.cumsum(np.random.default_rng(seed).normal(size=(n, 4)), axis=0) * 0.004 * p.hover_thrust
    return p.hover_forces + walk


def _fly(sim: Simulator, controller) -> None:
    """The loop simulate() runs, driven from outside: the controller reads what step() returns."""
    controller.reset()
    state = sim.reset()
    while not sim.done:
        state = sim.step(controller.step(sim.t, state, sim.reference, sim.control_dt))


def _assert_same(a, b) -> None:
    assert a.metadata["status"] == b.metadata["status"], (a.metadata["message"], b.metadata["message"])
    assert sorted(a.arrays) == sorted(b.arrays)
    for name in a.arrays:
        np.testing.assert_array_equal(a.arrays[name], b.arrays[name], err_msg=name)


def _scenarios():
    sim1 = load_scenario("sim1").with_overrides(duration=0.3)
    return {
        "plain": sim1,
        "realism-latency": replace(sim1, realism=parse_realism(REALISM, sim1.dt)),
        "effects-latency": parse_scenario(EFFECTS),
    }


@pytest.mark.parametrize("engine", ["mujoco", "analytic"])
@pytest.mark.parametrize("which", ["plain", "realism-latency", "effects-latency"])
def test_an_open_loop_controller_steps_the_simulator_as_simulate_flies_it(engine, which):
    sc = _scenarios()[which]
    every = sc.realism.control_every(sc.dt)
    ctrl = OpenLoop(_commands(sc, sc.n_steps // every + 1), np.asarray(sc.vehicle.params.mixer))
    want = simulate(sc, engine, controller=ctrl, analytic_control="held")
    sim = Simulator(sc, engine)
    _fly(sim, ctrl)
    got = sim.log(controller=ctrl)
    _assert_same(got, want)
    assert got.metadata == want.metadata
    assert got.n == sc.n_steps + 1 and sim.status.value == "completed"


@pytest.mark.parametrize("engine", ["mujoco", "analytic"])
def test_the_paper_law_stepping_the_simulator_equals_the_compiled_closed_loop(engine):
    """The state step() returns is the law's input (delayed by the latency, with the measurement
    noise): the Python law reading it flies the compiled loop's run, bit for bit."""
    sc = _scenarios()["realism-latency"]
    law = FeedbackLinearizationController(sc.gains, sc.vehicle.params)
    want = simulate(sc, engine, controller=law, analytic_control="held")  # compiled
    sim = Simulator(sc, engine)
    _fly(sim, FeedbackLinearizationController(sc.gains, sc.vehicle.params))
    _assert_same(sim.log(), want)


def test_commands_as_a_wrench_or_rotor_forces_log_eq_1():
    sc = load_scenario("sim1").with_overrides(duration=0.01)
    p = sc.vehicle.params
    a, b = Simulator(sc), Simulator(sc)
    a.reset(), b.reset()
    tau = np.array([0.01, -0.02, 0.003])
    sa = a.step(Wrench(p.hover_thrust, tau))
    sb = b.step(p.rotor_forces(p.hover_thrust, tau))
    np.testing.assert_array_equal(sa.as_vector(), sb.as_vector())
    row = a.log().arrays
    np.testing.assert_allclose(row["torque"][0], tau, atol=1e-12)  # B B^-1 = I to rounding
    assert row["thrust"][0] == pytest.approx(p.hover_thrust, abs=1e-12)


def test_a_non_finite_command_ends_the_run_as_simulate_does():
    sc = load_scenario("sim1").with_overrides(duration=0.05)
    sim = Simulator(sc)
    sim.reset()
    for _ in range(10):
        sim.step(sc.vehicle.params.hover_forces)
    sim.step([np.nan, 1.0, 1.0, 1.0])
    assert sim.terminated and sim.done and sim.status.value == "diverged"
    assert "non-finite rotor forces at t = 0.0100 s" in sim.message
    assert sim.log().n == 10
    with pytest.raises(Exception, match="reset"):
        sim.step(sc.vehicle.params.hover_forces)


OVERRIDES = {
    "plant.mass": np.array([1.9, 2.0, 2.15]),
    "initial.position.x": np.array([-0.05, 0.0, 0.08]),
    "realism.noise.position": np.array([0.0, 0.01, 0.02]),
}


def _batch_scenario():
    sc = load_scenario("sim1").with_overrides(duration=0.1)
    r = dict(REALISM, latency=0.0)
    return replace(sc, realism=parse_realism(r, sc.dt))


@pytest.mark.parametrize("engine", ["mujoco", "analytic"])
def test_batch_lane_k_equals_a_single_simulator_of_its_case(engine):
    sc = _batch_scenario()
    n = 3
    bs = BatchSimulator(sc, n, OVERRIDES, engine=engine, record=True)
    singles = []
    for i in range(n):
        sc_i, plant = case(sc, OVERRIDES, i)
        s = Simulator(sc_i, engine, plant_params=plant)
        singles.append((s, s.reset()))
    cmds = _commands(sc, sc.n_steps + 1)
    law = FeedbackLinearizationController(sc.gains, sc.vehicle.params)
    state = bs.reset()
    k = 0
    while not bs.done.all():
        forces = np.stack([cmds[k] + 0.01 * i for i in range(n)])
        state = bs.step(forces)
        for i, (s, _) in enumerate(singles):
            st = s.step(forces[i])
            np.testing.assert_array_equal(state.as_vector()[i], st.as_vector(), err_msg=f"lane {i} step {k}")
            np.testing.assert_array_equal(state.quaternion[i], st.quaternion)
        k += 1
    assert bs.truncated.all() and not bs.terminated.any()
    for i, (s, _) in enumerate(singles):
        _assert_same(bs.log(i), s.log())
    del law


@pytest.mark.parametrize("engine", ["mujoco", "analytic"])
def test_a_reset_in_the_middle_of_a_batch_restarts_only_its_lanes(engine):
    sc = _batch_scenario()
    n = 3
    cmds = _commands(sc, 200)
    forces = lambda k: np.stack([cmds[k] + 0.01 * i for i in range(n)])  # noqa: E731
    plain = BatchSimulator(sc, n, OVERRIDES, engine=engine)
    reset = BatchSimulator(sc, n, OVERRIDES, engine=engine)
    fresh = BatchSimulator(sc, n, OVERRIDES, engine=engine)
    states = [plain.step(forces(k)).as_vector() for k in range(20)]
    for k in range(10):
        reset.step(forces(k))
    reset.reset(lanes=np.array([False, True, False]))
    np.testing.assert_array_equal(reset.t, [10 * reset.control_dt, 0.0, 10 * reset.control_dt])
    for k in range(10, 20):
        got = reset.step(forces(k)).as_vector()
        np.testing.assert_array_equal(got[[0, 2]], states[k][[0, 2]])  # the others fly on
        want = fresh.step(forces(k)).as_vector()  # lane 1 starts again with these commands
        np.testing.assert_array_equal(got[1], want[1])


def test_a_failing_lane_ends_alone_and_says_why():
    sc = load_scenario("sim1").with_overrides(duration=0.05)
    bs = BatchSimulator(sc, 3)
    f = np.tile(sc.vehicle.params.hover_forces, (3, 1))
    bs.step(f)
    bad = f.copy()
    bad[1, 2] = np.inf
    st = bs.step(bad)
    assert bs.terminated.tolist() == [False, True, False] and bs.nonfinite.tolist() == [False, True, False]
    assert not bs.diverged.any() and not bs.singular.any()
    assert "non-finite rotor forces" in bs.messages()[1]
    frozen = st.as_vector()[1].copy()
    for _ in range(3):
        st = bs.step(f)
    np.testing.assert_array_equal(st.as_vector()[1], frozen)
    assert bs.t[0] == pytest.approx(5 * bs.dt) and bs.t[1] == pytest.approx(bs.dt)
    bs.reset(lanes=[1])
    assert not bs.terminated.any()


def test_lanes_in_groups_on_threads_equal_one_batch():
    """At N >= 2 x LANE_MIN on two threads the lanes run in two groups, each on its own Batch and
    thread; every state, failure, log and a reset of one lane in each group equal one Batch's
    (nthread=1) bit for bit, with rotor lag, latency, and noise and gusts read past their first
    256-row block (0.6 s: 300 noise rows at control_dt 2 ms, 600 gust rows)."""
    sc = load_scenario("sim1").with_overrides(duration=0.6)
    sc = replace(sc, realism=parse_realism(REALISM, sc.dt))
    n = 32
    ov = {"plant.mass": np.linspace(1.8, 2.2, n), "realism.seed": np.arange(n)}
    grouped = BatchSimulator(sc, n, ov, nthread=2, record=True)
    one = BatchSimulator(sc, n, ov, nthread=1, record=True)
    assert len(grouped._groups) == 2 and len(one._groups) == 1
    cmds = _commands(sc, 400)
    for k in range(400):
        if grouped.done.all():
            break
        forces = cmds[k] + 0.001 * np.arange(n)[:, None]
        if k == 40:
            forces[3, 1] = np.nan  # lane 3 ends here (group 0)
        if k == 80:
            for b in (grouped, one):
                b.reset(lanes=[5, 20])  # one lane in each group
        a, b = grouped.step(forces), one.step(forces)
        np.testing.assert_array_equal(a.as_vector(), b.as_vector(), err_msg=f"step {k}")
    assert grouped.truncated.sum() == n - 1 and grouped.terminated.tolist() == one.terminated.tolist()
    assert grouped.messages() == one.messages() and "non-finite" in grouped.messages()[3]
    np.testing.assert_array_equal(grouped.t, one.t)
    for i in (0, 3, 5, 20, 31):
        _assert_same(grouped.log(i), one.log(i))
    grouped.close()


# ---- with a state estimator ----------------------------------------------------------------------

# The EKF on the sensors (IMU at 1 kHz, so a 0.3 s run reads past the first 256-row block of its
# stream and a batch refills it), fixes between IMU samples on the analytic plant's 2 ms step.
SENSORS = {
    "imu": {"rate": 1000.0, "gyro_noise": 0.003, "accel_noise": 0.05, "gyro_bias_walk": 1e-3, "gyro_bias_std": 0.01},
    "fix": {"rate": 200.0, "position_noise": 0.005, "attitude_noise": 0.01},
}


def _estimated(kind: str = "ekf", duration: float = 0.3):
    sc = load_scenario("sim1").with_overrides(duration=duration)
    r = dict(REALISM, latency=0.002, **SENSORS, estimator={"kind": kind})
    return replace(sc, realism=parse_realism(r, sc.dt))


@pytest.mark.parametrize("engine", ["mujoco", "analytic"])
@pytest.mark.parametrize("kind", ["ekf", "complementary"])
def test_the_law_stepping_a_simulator_with_an_estimator_equals_the_compiled_closed_loop(engine, kind):
    """step() returns the estimate (delayed, with the measurement noise): the Python law reading it
    flies simulate()'s compiled run with the estimator, bit for bit (the same kernels)."""
    sc = _estimated(kind)
    want = simulate(sc, engine, analytic_control="held")
    assert "estimate_position" in want.arrays
    sim = Simulator(sc, engine)
    _fly(sim, FeedbackLinearizationController(sc.gains, sc.vehicle.params))
    _assert_same(sim.log(), want)


def test_a_batch_with_an_estimator_runs_compiled_and_equals_its_single_runs(monkeypatch):
    import quadfl.sim.run.loop
    from quadfl.sim.run.batch import simulate_batch

    sc = _estimated()
    ov = dict(OVERRIDES, **{"realism.seed": np.array([3, 8, 13])})
    singles = [simulate(*case(sc, ov, i)[:1], plant_params=case(sc, ov, i)[1]) for i in range(3)]

    def no_python_loop(*args, **kwargs):
        raise AssertionError("a batch with an estimator ran the Python loop")

    monkeypatch.setattr(quadfl.sim.run.loop, "run_held", no_python_loop)
    for group in (True, False):  # on lanes (a Batch and a thread each), and on one Batch
        res = simulate_batch(sc, 3, ov, nthread=2, group=group)
        assert res.metadata["controller_mode"] == "compiled"
        for i, log in enumerate(singles):
            assert res.status[i] == log.metadata["status"] == "completed"
            for name in ("position", "attitude", "estimate_position", "estimate_attitude_rate", "applied_forces"):
                np.testing.assert_array_equal(res.arrays[name][i], log.arrays[name], err_msg=f"{name} lane {i}")


@pytest.mark.parametrize("engine", ["mujoco", "analytic"])
def test_batch_lanes_with_an_estimator_equal_single_simulators_and_restart_alone(engine):
    sc = _estimated(duration=0.3)
    n = 3
    bs = BatchSimulator(sc, n, OVERRIDES, engine=engine, record=True)
    singles = [Simulator(*case(sc, OVERRIDES, i)[:1], engine, plant_params=case(sc, OVERRIDES, i)[1]) for i in range(n)]
    for s in singles:
        s.reset()
    cmds = _commands(sc, sc.n_steps + 1)
    k = 0
    while not bs.done.all():
        forces = np.stack([cmds[k] + 0.01 * i for i in range(n)])
        state = bs.step(forces)
        for i, s in enumerate(singles):
            np.testing.assert_array_equal(state.as_vector()[i], s.step(forces[i]).as_vector(), err_msg=f"{i} {k}")
        k += 1
    for i, s in enumerate(singles):
        _assert_same(bs.log(i), s.log())
    # a lane reset restarts its estimator and its sensor streams: it flies the first steps again
    bs.reset(lanes=[1])
    first = singles[1]
    first.reset()
    for k in range(5):
        forces = np.stack([cmds[k] + 0.01 * i for i in range(n)])
        np.testing.assert_array_equal(bs.step(forces).as_vector()[1], first.step(forces[1]).as_vector())
