"""Scenario files: built-ins load; every invalid input of the format fails before simulating with one
line naming the key."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from quadfl.control.gains import CG1, CG2
from quadfl.errors import ScenarioError
from quadfl.scenario.format import builtin_names, load_scenario, parse_scenario

BASE = {
    "name": "t",
    "duration": 1.0,
    "dt": 0.001,
    "gains": "CG1",
    "engine": "mujoco",
    "initial": {
        "position": [0.0, -1.0, 0.0],
        "velocity": [0.0, 0.0, 0.0],
        "attitude": [0.0, 0.0, 0.0],
        "attitude_rate": [0.0, 0.0, 0.0],
    },
    "reference": {"x": "cos(t)", "y": "sin(t)", "z": "sqrt(t + 0.1)", "yaw": "sin(t + 0.1)/(t + 0.1)"},
}


def _with(path: str, value, delete: bool = False) -> dict:
    d = copy.deepcopy(BASE)
    *parents, leaf = path.split(".")
    node = d
    for p in parents:
        node = node[p]
    if delete:
        del node[leaf]
    else:
        node[leaf] = value
    return d


def test_builtins():
    assert {"sim1", "sim2-cg1", "sim2-cg2"} <= set(builtin_names())
    s1 = load_scenario("sim1")
    assert (s1.duration, s1.dt, s1.gains, s1.engine) == (20.0, 0.001, CG1, "mujoco")
    np.testing.assert_array_equal(s1.initial.position, [0, -1, 0])
    for name, g in (("sim2-cg1", CG1), ("sim2-cg2", CG2)):
        s = load_scenario(name)
        assert s.gains == g and s.duration >= 30.0
        np.testing.assert_array_equal(s.reference.sample(7.0).position[0], [5, 10, 15])
        assert s.reference.sample(7.0).yaw[0] == 1.0
        np.testing.assert_array_equal(s.initial.as_vector(), 0.0)


def test_defaults_and_gain_tables():
    d = _with("initial", {"position": [1.0, 2.0, 3.0]})
    s = parse_scenario(d)
    np.testing.assert_array_equal(s.initial.velocity, 0.0)
    s = parse_scenario(_with("gains", {"k_psi": [9, 6], "K": [31.6228, 47.0352, 34.9796, 8.3642]}))
    np.testing.assert_allclose(s.gains.K, CG1.K, atol=1e-4)
    s = parse_scenario(_with("gains", {"q": [1, 0, 0.5, 0], "r": 1.0, "omega_n": 0.5, "zeta": 1.0}))
    np.testing.assert_allclose(s.gains.K, CG2.K, rtol=1e-12)
    assert s.gains.k_psi == CG2.k_psi


BAD = [
    (_with("dt", None, delete=True), r"^dt: missing key"),
    (_with("reference.yaw", None, delete=True), r"^reference\.yaw: missing key"),
    (_with("initial.position", None, delete=True), r"^initial\.position: missing key"),
    (_with("dt", 0.0), r"^dt: must be positive"),
    (_with("dt", -0.001), r"^dt: must be positive"),
    (_with("duration", -5.0), r"^duration: must be positive"),
    (_with("duration", math.inf), r"^duration: must be finite"),
    (_with("dt", "fast"), r"^dt: expected a number"),
    (_with("dt", 0.0007), r"^dt: duration 1.0 is not a whole number of steps"),
    (_with("gains", "CG3"), r"^gains: unknown gains 'CG3'"),
    (_with("gains", {"k_psi": [9, 6]}), r"^gains\.K: missing key"),
    (_with("gains", {"k_psi": [9, 6], "K": [1, 2, 3]}), r"^gains\.K: expected a list of 4 numbers"),
    (_with("gains", {"k_psi": [9, -6], "K": [1, 2, 3, 4]}), r"^gains\.k_psi: must be positive"),
    (_with("gains", {"k_psi": [9, 6], "K": [1, 1, 1, 1]}), r"^gains\.K: eq\. \(15\) is not stable"),
    (_with("gains", {"q": [1, 0, 0.5, 0], "r": 0.0, "omega_n": 1.0}), r"^gains\.r: must be positive"),
    (_with("gains", {"q": [1, 0, 0.5, 0], "omega_n": 1.0}), r"^gains\.r: missing key"),
    (_with("engine", "bullet"), r"^engine: unknown engine 'bullet'"),
    (_with("initial.position", [0.0, 1.0]), r"^initial\.position: expected a list of 3 numbers"),
    (_with("initial.velocity", [0.0, math.nan, 0.0]), r"^initial\.velocity: values must be finite"),
    (_with("initial.attitude_rate", [0.0, math.inf, 0.0]), r"^initial\.attitude_rate: values must be finite"),
    (_with("initial.attitude", [0.0, math.pi / 2, 0.0]), r"^initial\.attitude: .*singular"),
    (_with("initial.attitude", [0.0, -math.pi / 2 + 1e-4, 0.0]), r"^initial\.attitude: .*singular"),
    (_with("initial.spin", [0, 0, 0]), r"^initial\.spin: unknown key"),
    (_with("durationn", 3.0), r"^durationn: unknown key"),
    (_with("reference.x", "abs(t)"), r"^reference\.x: .*not smooth"),
    (_with("reference.z", "sqrt(t - 0.5)"), r"^reference\.z: .*not finite"),
    (_with("reference.y", "sin(t"), r"^reference\.y: cannot parse"),
    (_with("reference.x", 5), None),  # a number is a valid constant expression
]


@pytest.mark.parametrize("data, pattern", BAD, ids=[p or "ok" for _, p in BAD])
def test_invalid_inputs_name_the_key(data, pattern):
    if pattern is None:
        parse_scenario(data)
        return
    with pytest.raises(ScenarioError, match=pattern) as info:
        parse_scenario(data)
    assert "\n" not in str(info.value)


def test_file_errors(tmp_path):
    with pytest.raises(ScenarioError, match=r"^scenario: no such file or built-in scenario 'nope\.toml'"):
        load_scenario("nope.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("name = 'x'\nduration = = 3\n")
    with pytest.raises(ScenarioError, match=r"is not valid TOML"):
        load_scenario(str(broken))
    nan_file = tmp_path / "nan.toml"
    nan_file.write_text(
        (tmp_path / "x").as_posix()
        and "name='n'\nduration=1.0\ndt=nan\ngains='CG1'\n[initial]\nposition=[0,0,0]\n[reference]\nx='0'\ny='0'\nz='0'\nyaw='0'\n"
    )
    with pytest.raises(ScenarioError, match=r"^dt: must be finite"):
        load_scenario(str(nan_file))


def test_overrides_validated():
    s = load_scenario("sim1")
    assert s.with_overrides(dt=0.002, duration=2.0, engine="analytic").n_steps == 1000
    with pytest.raises(ScenarioError, match=r"^--engine"):
        s.with_overrides(engine="ode")
    with pytest.raises(ScenarioError, match=r"^--dt: dt = 5"):
        s.with_overrides(dt=5.0, duration=2.0)
