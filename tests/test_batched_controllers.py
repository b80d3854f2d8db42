"""Controllers in batches: batched user controllers (``batched = True``) on
mujoco.batch, controllers without it one simulation after another, and one compiled controller per
simulation; each simulation equals its single run bit for bit."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from conftest import ROOT
from quadfl import Command
from quadfl.control import CheckedController, ControllerError, make_controller, resolve_controller
from quadfl.control.paper import FeedbackLinearizationController
from quadfl.errors import SingularityError
from quadfl.log import LOG_ARRAYS
from quadfl.scenario.format import load_scenario, parse_realism, parse_scenario
from quadfl.sim.run.batch import batch_mode, case, simulate_batch, simulate_logs
from quadfl.sim.run.simulate import simulate

BATCHED = f"{ROOT / 'scripts' / 'example_controller.py'}:ExamplePDBatched"
SIM1 = load_scenario("sim1")
REALISM = {
    "rotor_limits": [0.5, 14.0],
    "rotor_lag": 0.02,
    "control_dt": 0.002,
    "seed": 3,
    "noise": {"position": 0.01, "velocity": 0.02, "attitude": 0.002, "attitude_rate": 0.01},
    "wind": {"velocity": [2.0, -1.0, 0.0], "gust_std": 1.0, "gust_time": 0.5, "drag": 0.1},
}


def _same(res, scenario, overrides, i, controller, extra=("applied_forces", "saturated")):
    sc, plant = case(scenario, overrides, i)
    single = simulate(sc, "mujoco", controller=controller, plant_params=plant)
    log = res.log(i)
    assert (log.metadata["status"], log.metadata["message"]) == (single.metadata["status"], single.metadata["message"])
    for name in list(LOG_ARRAYS) + [k for k in extra if k in single.arrays]:
        np.testing.assert_array_equal(log.arrays[name], single.arrays[name], err_msg=f"sim {i}: {name}")


def test_batched_example_equals_its_single_runs_with_every_toggle():
    sc = replace(SIM1.with_overrides(duration=0.25), realism=parse_realism(REALISM, SIM1.dt))
    ov = {
        "plant.mass": np.array([2.0, 2.3, 1.7]),
        "plant.inertia_scale": np.array([1.0, 1.2, 0.8]),
        "realism.seed": np.array([1, 2, 3]),
        "initial.attitude.psi": np.array([0.0, 1.0, 3.1]),
    }
    ctrl = resolve_controller(BATCHED, SIM1.vehicle.params, SIM1.gains)
    assert batch_mode(ctrl) == "batched"
    res = simulate_batch(sc, overrides=ov, controller=ctrl, nthread=2)
    assert list(res.status) == ["completed"] * 3 and res.metadata["controller_mode"] == "batched"
    for i in range(3):
        _same(res, sc, ov, i, ctrl)


class GeometricBatched:
    """A geometric controller on R and omega_B (tests/test_state.py's), written for batches."""

    name = "geometric-batched"
    batched = True

    def __init__(self, params, gains=None, fail_at=None):
        self.params, self.gains, self.fail_at = params, gains, fail_at

    def reset(self):
        pass

    def step(self, t, state, ref, dt):
        m, g, (ixx, iyy, izz) = self.params.mass, self.params.g, self.params.inertia_diag
        e, ev = state.position - ref.position[:, 0], state.velocity - ref.position[:, 1]
        F = m * (ref.position[:, 2] + np.array([0.0, 0.0, g]) - 2.0 * e - 3.0 * ev)
        R, w = state.rotation, state.body_rate
        b3 = F / np.sqrt(F[:, 0] * F[:, 0] + F[:, 1] * F[:, 1] + F[:, 2] * F[:, 2])[:, None]
        b1c = np.stack([np.cos(ref.yaw[:, 0]), np.sin(ref.yaw[:, 0]), 0.0 * ref.yaw[:, 0]], -1)
        b2 = np.cross(b3, b1c)
        b2 = b2 / np.sqrt(b2[:, 0] * b2[:, 0] + b2[:, 1] * b2[:, 1] + b2[:, 2] * b2[:, 2])[:, None]
        Rd = np.stack([np.cross(b2, b3), b2, b3], -1)

        def col(A, B, i, j):  # (A^T B)_ij element by element
            return A[:, 0, i] * B[:, 0, j] + A[:, 1, i] * B[:, 1, j] + A[:, 2, i] * B[:, 2, j]

        eR = 0.5 * np.stack(
            [
                col(Rd, R, 2, 1) - col(R, Rd, 2, 1),
                col(Rd, R, 0, 2) - col(R, Rd, 0, 2),
                col(Rd, R, 1, 0) - col(R, Rd, 1, 0),
            ],
            -1,
        )
        tau = np.array([ixx, iyy, izz]) * (-36.0 * eR - 12.0 * w)
        u = F[:, 0] * R[:, 0, 2] + F[:, 1] * R[:, 1, 2] + F[:, 2] * R[:, 2, 2]
        binv = self.params.mixer_inverse
        f = np.stack(
            [
                binv[i, 0] * u + binv[i, 1] * tau[:, 0] + binv[i, 2] * tau[:, 1] + binv[i, 3] * tau[:, 2]
                for i in range(4)
            ],
            -1,
        )
        if self.fail_at is not None and t >= self.fail_at[0]:
            if self.fail_at[1] == "singular":
                raise SingularityError(f"test singularity at t = {t:.4f} s", t=t)
            f[self.fail_at[1]] = np.nan  # one simulation's command goes non-finite
        return Command(rotor_forces=f, thrust=u, torque=tau)


def test_batched_state_fields_noise_and_com_offset_match_single_runs():
    """R, q, omega_B from the compiled read-out (as MujocoPlant.measure), noise on a COM-offset vehicle."""
    sc = parse_scenario(
        {
            "name": "yaw",
            "duration": 0.3,
            "dt": 0.001,
            "gains": "CG1",
            "initial": {"position": [0, 0, 1]},
            "reference": {"x": "0", "y": "0", "z": "1", "yaw": "3.0"},
            "vehicle": {"preset": "paper", "com": [0.01, -0.005, 0.02]},
            "realism": {"noise": {"attitude": 0.01, "attitude_rate": 0.02}, "seed": 5},
        }
    )
    ctrl = GeometricBatched(sc.vehicle.params)
    ov = {"initial.attitude.psi": np.array([0.0, 2.5]), "realism.seed": np.array([5, 6])}
    res = simulate_batch(sc, overrides=ov, controller=ctrl)
    for i in range(2):
        _same(res, sc, ov, i, ctrl)
    clean = replace(sc, realism=replace(sc.realism, noise_std=(0.0,) * 4))
    res = simulate_batch(clean, overrides=ov, controller=ctrl)
    for i in range(2):
        _same(res, clean, ov, i, ctrl)


def test_batched_failures_per_simulation_and_for_all():
    sc = SIM1.with_overrides(duration=0.1)
    ov = {"initial.position.x": np.array([0.0, 0.2, -0.2])}
    p = sc.vehicle.params
    res = simulate_batch(sc, overrides=ov, controller=GeometricBatched(p, fail_at=(0.05, 1)))
    assert list(res.status) == ["completed", "diverged", "completed"]
    assert res.messages[1] == "controller geometric-batched commanded non-finite rotor forces at t = 0.0500 s"
    assert res.rows[1] == 50 and np.isnan(res.arrays["position"][1, 50:]).all()
    for i in range(3):
        _same(res, sc, ov, i, GeometricBatched(p, fail_at=(0.05, 0) if i == 1 else None))  # alone: row 0
    res = simulate_batch(sc, overrides=ov, controller=GeometricBatched(p, fail_at=(0.03, "singular")))
    assert list(res.status) == ["singular"] * 3 and list(res.rows) == [30] * 3
    assert res.messages == ["test singularity at t = 0.0300 s"] * 3

    class WrongShape(GeometricBatched):
        def step(self, t, state, ref, dt):
            out = super().step(t, state, ref, dt)
            return Command(rotor_forces=out.rotor_forces[:, :3], thrust=out.thrust, torque=out.torque)

    with pytest.raises(ControllerError, match=r"rotor_forces of shape \(N, 4\) = \(3, 4\), got \(3, 3\)"):
        simulate_batch(sc, overrides=ov, controller=CheckedController(WrongShape(p), label="wrong"))


def test_a_controller_without_a_batch_runs_per_simulation_with_the_compiled_figures():
    """The paper's law hidden behind a wrapper: one simulate() per simulation, every toggle; logs,
    figures and envelope equal the compiled batch's bit for bit."""
    sc = replace(SIM1.with_overrides(duration=0.2), realism=parse_realism(REALISM, SIM1.dt))

    class Hidden:
        def __init__(self, inner):
            self.inner, self.name, self.gains, self.params = inner, inner.name, inner.gains, inner.params

        def reset(self):
            self.inner.reset()

        def step(self, t, state, ref, dt):
            return self.inner.step(t, state, ref, dt)

    ov = {
        "plant.mass": np.array([2.0, 1.7]),
        "realism.seed": np.array([1, 2]),
        "initial.attitude.theta": np.array([0, 1.5707]),
    }
    hidden = Hidden(FeedbackLinearizationController(sc.gains, sc.vehicle.params))
    assert batch_mode(hidden) == "per-simulation"
    a, b = simulate_batch(sc, overrides=ov), simulate_batch(sc, overrides=ov, controller=hidden)
    assert b.metadata["controller_mode"] == "per-simulation" and list(b.status) == ["completed", "singular"]
    assert list(a.rows) == list(b.rows) and a.messages == b.messages
    for name in a.arrays:
        np.testing.assert_array_equal(a.arrays[name], b.arrays[name], err_msg=name)
    for name in a.metrics:
        np.testing.assert_array_equal(a.metrics[name], b.metrics[name], err_msg=name)
    np.testing.assert_array_equal(a.envelope, b.envelope)


def test_one_compiled_controller_per_simulation_and_simulate_logs():
    """Four laws in one Batch (one configuration row each): every log is its simulate() log, arrays
    and metadata; with a batched controller beside them in a Batch of its own."""
    sc = load_scenario("suite-step").with_overrides(duration=0.3)
    p = sc.vehicle.params
    ctrls = [
        CheckedController(make_controller(n, p, sc.gains), label=n, max_position_error=50.0)
        for n in ("paper", "small-angle", "se3", "pid")
    ]
    ctrls.append(CheckedController(resolve_controller(BATCHED, p, sc.gains), label="batched", max_position_error=50.0))
    logs = simulate_logs(sc, ctrls, params=p)
    for ctrl, log in zip(ctrls, logs):
        single = simulate(sc, "mujoco", params=p, controller=ctrl)
        assert log.metadata == single.metadata and set(log.arrays) == set(single.arrays)
        for name in single.arrays:
            np.testing.assert_array_equal(log.arrays[name], single.arrays[name], err_msg=f"{ctrl.label}: {name}")
    with pytest.raises(ValueError, match="no compiled kernel"):
        simulate_batch(sc, 2, controller=["se3", resolve_controller(BATCHED, p, sc.gains)])


def test_batched_driver_figures_equal_those_of_single_runs_one_after_another():
    """The batched driver over BatchSimulator computes a batch's figures and error envelope online from
    each log row; the same controller hidden from the batch (one simulate() per simulation, its figures
    from each single log) gives them bit for bit, with every toggle and a lane that loses track mid-run.
    ``record="metrics"`` (no logs kept) gives the same figures as ``"full"``."""
    from quadfl.control.loader import SingleFromBatched

    sc = replace(SIM1.with_overrides(duration=0.2), realism=parse_realism(REALISM, SIM1.dt))
    p = sc.vehicle.params
    ov = {
        "plant.mass": np.array([2.0, 1.7, 2.2]),
        "realism.seed": np.array([1, 2, 3]),
        "initial.position.x": np.array([0.0, 0.5, -0.2]),
    }

    class Hidden:  # neither compiled nor batched: the batch runs it per simulation
        name, gains, params = "geometric-batched", None, p

        def __init__(self):
            self.inner = SingleFromBatched(GeometricBatched(p))

        def reset(self):
            self.inner.reset()

        def step(self, t, state, ref, dt):
            return self.inner.step(t, state, ref, dt)

    def checked(c):
        return CheckedController(c, label="g", max_position_error=1.5)

    batched = simulate_batch(sc, overrides=ov, controller=checked(GeometricBatched(p)), record="metrics")
    full = simulate_batch(sc, overrides=ov, controller=checked(GeometricBatched(p)))
    single = simulate_batch(sc, overrides=ov, controller=checked(Hidden()))
    assert batched.metadata["controller_mode"] == "batched" and single.metadata["controller_mode"] == "per-simulation"
    assert 0 < batched.rows[0] < sc.n_steps and list(batched.status)[0] == "diverged"  # lost track mid-run
    for other in (full, single):
        assert list(batched.rows) == list(other.rows) and batched.messages == other.messages
        for name in batched.metrics:
            np.testing.assert_array_equal(batched.metrics[name], other.metrics[name], err_msg=name)
        np.testing.assert_array_equal(batched.envelope, other.envelope)
