"""The compiled single run is the stepped simulator's stages with the law between them.

* ``simulate()``'s compiled loop (MuJoCo's ``mj_step`` called from the compiled loop, in chunks of
  1000 steps) equals the paper's law in Python stepping a :class:`quadfl.Simulator` bit for bit, over
  more than one chunk, with every plant effect (rotor speeds, aerodynamics, ground effect, wind and
  gusts), latency and the EKF on: the same stage functions in the same order. The plant's passive
  callback, installed through the Python bindings, acts inside the compiled loop's ``mj_step``
  (otherwise the aerodynamics would be missing and the runs would differ).
* Where the loop is cut into chunks changes nothing, neither a completed run nor one that stops
  inside a chunk (the lost-track check), on both engines.
"""

from __future__ import annotations

import numpy as np
import pytest

from quadfl.control.paper import FeedbackLinearizationController
from quadfl.scenario.format import parse_scenario
from quadfl.sim.run import drivers
from quadfl.sim.run.simulate import simulate
from quadfl.sim.run.simulator import Simulator

# 1100 steps of dt = 2 ms: the compiled loop runs two chunks (1000 + 100).
EFFECTS = {
    "name": "one-loop",
    "duration": 2.2,
    "dt": 0.002,
    "gains": "CG1",
    "initial": {"position": [0.0, 0.0, 0.15], "velocity": [0.3, -0.2, 0.1], "attitude": [0.05, -0.04, 0.1]},
    "reference": {"x": "0.5*sin(t)", "y": "0.5 - 0.5*cos(t)", "z": "0.2 + 0.2*t", "yaw": "0.3*t"},
    "vehicle": {"preset": "hummingbird", "aero": {}},
    "realism": {
        "wind": {"velocity": [1.5, -0.5, 0.2], "gust_std": 0.5, "gust_time": 0.3},
        "ground_effect": {},
        "latency": 0.004,
        "seed": 4,
        "imu": {},
        "fix": {},
        "estimator": {"kind": "ekf"},
    },
}
# The paper's vehicle with noise, limits, lag and wind, flown until the lost-track check stops it.
NOISY = {
    "name": "one-loop-noisy",
    "duration": 1.5,
    "dt": 0.001,
    "gains": "CG1",
    "initial": {"position": [1.0, 0.0, 0.3]},
    "reference": {"x": "cos(t)", "y": "sin(t)", "z": "0.3", "yaw": "0"},
    "vehicle": {"preset": "paper"},
    "realism": {
        "noise": {"position": 0.01, "velocity": 0.02, "attitude": 0.01, "attitude_rate": 0.02},
        "rotor_limits": [0.0, 8.0],
        "rotor_lag": 0.02,
        "wind": {"velocity": [1.0, 0.0, 0.0], "gust_std": 0.3, "drag": 0.05},
        "control_dt": 0.002,
        "latency": 0.004,
    },
}


def _assert_same(a, b) -> None:
    assert a.metadata["status"] == b.metadata["status"], (a.metadata["message"], b.metadata["message"])
    assert a.metadata["message"] == b.metadata["message"]
    assert sorted(a.arrays) == sorted(b.arrays)
    for name in a.arrays:
        np.testing.assert_array_equal(a.arrays[name], b.arrays[name], err_msg=name)


@pytest.mark.parametrize("engine", ["mujoco", "analytic"])
def test_the_compiled_run_over_two_chunks_equals_the_law_stepping_the_simulator(engine, monkeypatch):
    sc = parse_scenario(EFFECTS)
    assert sc.n_steps > 1000  # more than one chunk of the compiled loop
    chunks = []
    run_chunks = drivers._chunks

    def counted(run, *args, **kwargs):
        return run_chunks(lambda a, b: chunks.append((a, b)) or run(a, b), *args, **kwargs)

    monkeypatch.setattr(drivers, "_chunks", counted)
    want = simulate(sc, engine, analytic_control="held")
    assert chunks == [(0, 1000), (1000, sc.n_steps + 1)]  # the compiled loop ran, in two chunks
    assert want.metadata["status"] == "completed"
    law = FeedbackLinearizationController(sc.gains, sc.vehicle.params)
    sim = Simulator(sc, engine)
    state = sim.reset()
    while not sim.done:
        state = sim.step(law.step(sim.t, state, sim.reference, sim.control_dt))
    got = sim.log()
    assert sorted(got.arrays) == sorted(want.arrays)
    for name in want.arrays:
        np.testing.assert_array_equal(got.arrays[name], want.arrays[name], err_msg=name)


@pytest.mark.parametrize("engine", ["mujoco", "analytic"])
@pytest.mark.parametrize("lost_track", [None, 0.05])
def test_where_the_loop_is_chunked_changes_nothing(engine, lost_track, monkeypatch):
    sc = parse_scenario(NOISY)
    whole = simulate(sc, engine, analytic_control="held", max_position_error=lost_track)
    if lost_track is None:
        assert whole.metadata["status"] == "completed"
    else:  # stops after the first chunk of 37 steps, inside a later one
        assert whole.metadata["status"] == "diverged" and 37 < whole.n < sc.n_steps
    (size,) = drivers._chunks.__defaults__
    monkeypatch.setattr(drivers._chunks, "__defaults__", (37,))
    chunked = simulate(sc, engine, analytic_control="held", max_position_error=lost_track)
    assert size == 1000 and drivers._chunks.__defaults__ == (37,)
    _assert_same(chunked, whole)


def test_a_compiled_loop_calling_another_mujoco_than_the_callbacks_is_refused(monkeypatch):
    """The compiled loop calls MuJoCo's C mj_step itself: where the bindings' passive callback lives in
    another library than the one it calls, the rotors' and the air's wrench would be missing, so the
    run is refused in one line (here the bindings are made to report a callback the library lacks)."""
    import ctypes

    import mujoco

    from quadfl.errors import ScenarioError

    drivers.check_passive_callback()  # the real set-up: one library
    other = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p)(lambda m, d: None)
    monkeypatch.setattr(mujoco, "get_mjcb_passive", lambda: other)
    with pytest.raises(ScenarioError, match="not the one the mujoco package's passive-force callback"):
        drivers.check_passive_callback()
    with pytest.raises(ScenarioError):
        simulate(parse_scenario(dict(EFFECTS, duration=0.01)), "mujoco")
