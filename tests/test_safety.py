"""Scenario files are data, never code.

* The expression language: built-in and suite references mean exactly what they meant under sympy's
  ``parse_expr`` (the same sympy objects, so the same logs); code-execution payloads run nothing and
  are one line naming the axis; hang payloads are rejected within a couple of seconds.
* Finite on the horizon: a reference (or a derivative) that is not finite at a sample time, or an
  RK4 half step, is rejected before any simulation, also after --dt / --duration and in sweep specs.
* Non-finite commands end the run as diverged (exit 1, partial log), never reaching MuJoCo.
* Step counts that cannot be allocated, hostile log files: one line, exit 2.
* Property tests (hypothesis): random expression strings and random mutations of a scenario file
  through ``quadfl.cli.main`` give exit 0/1 with finite logs, or exit 2 with one ``quadfl: error:``
  line; never a traceback, never a hang.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import time
import tomllib
from dataclasses import replace
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
import sympy as sp
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from sympy.parsing.sympy_parser import convert_xor, parse_expr, standard_transformations

from quadfl.cli import main
from quadfl.control.api import Command
from quadfl.errors import LogError, ReferenceError_, ScenarioError
from quadfl.log import LOG_ARRAYS, load_log
from quadfl.scenario.format import MAX_STEPS, builtin_names, load_scenario, parse_scenario
from quadfl.sim.run.simulate import simulate
from quadfl.trajectory import expr as E
from quadfl.trajectory.reference import Trajectory

ROOT = Path(__file__).resolve().parents[1]
AXES = ("x", "y", "z", "yaw")


def _old_parse(text: str) -> sp.Expr:
    """What an eval-based reader does (trusted input only: it evaluates Python)."""
    return parse_expr(
        text, local_dict={"t": E.T, "pi": sp.pi, "e": sp.E}, transformations=standard_transformations + (convert_xor,)
    )


def _run(*args: str) -> tuple[int, str, str]:
    """In-process ``quadfl ARGS``: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(list(args))
        except SystemExit as exc:  # argparse
            rc = exc.code
    return rc, out.getvalue(), err.getvalue()


def _one_error_line(rc: int, err: str) -> str:
    assert rc == 2, (rc, err)
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("quadfl: error: "), err
    return lines[0]


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # JSON escapes are TOML basic-string escapes
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def _toml(d: dict) -> str:
    lines = [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in d.items() if not isinstance(v, dict)]
    for k, v in d.items():
        if isinstance(v, dict):
            lines.append(f"[{json.dumps(k)}]")
            lines += [f"{json.dumps(str(kk))} = {_toml_value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


BASE = {
    "name": "safety",
    "duration": 0.02,
    "dt": 0.001,
    "gains": "CG1",
    "engine": "analytic",
    "initial": {
        "position": [0.0, -1.0, 0.0],
        "velocity": [0.0, 0.0, 0.0],
        "attitude": [0.0, 0.0, 0.0],
        "attitude_rate": [0.0, 0.0, 0.0],
    },
    "reference": {"x": "cos(t)", "y": "sin(t)", "z": "sqrt(t + 0.1)", "yaw": "sin(t + 0.1)/(t + 0.1)"},
}


def _scenario_file(tmp_path: Path, name: str = "s.toml", **reference) -> Path:
    d = json.loads(json.dumps(BASE))
    d["reference"].update(reference)
    path = tmp_path / name
    path.write_text(_toml(d))
    return path


# ---- the language keeps its meaning -----------------------------------------------------------------


def _expression_corpus() -> list[str]:
    texts = []
    for name in builtin_names():
        data = tomllib.loads((resources.files("quadfl.builtin_scenarios") / f"{name}.toml").read_text())
        ref = data["reference"]
        texts += [str(ref[a]) for a in AXES if a in ref]
    for path in sorted((ROOT / "examples").glob("*.toml")):
        ref = tomllib.loads(path.read_text()).get("reference", {})
        texts += [str(ref[a]) for a in AXES if a in ref]
    # references written in the tests and the README
    texts += [
        "cos(0.5*t)",
        "sin(0.5*t)",
        "0.5 + 0.2*t",
        "0.3 + 0.1*t",
        "10 - 4.905*t**2",
        "1.5*t",
        "-4.905*t**2",
        "cos(0.3*t)",
        "sin(0.3*t)",
        "0.7",
        "1/(t - 1)",
        "t^2 + 1",
        "e**(-t)",
        "E*t",
        "1e-3*t",
        "2**-3*t",
        "(1 + t)**(1/3)",
        "t**(3/2)",
        "0x10*t",
        "1_000.5*t",
        " t ",
        "0.12345678901234567890*t",
    ]
    return sorted(set(texts))


def test_the_language_keeps_the_meaning_of_every_builtin_reference():
    corpus = _expression_corpus()
    assert {"cos(t)", "2*cos(2.7125*(t - 1 + exp(-t)))", "5/(1 + exp(-3*(t - 2.5)))", "pi/2"} <= set(corpus)
    for text in corpus:
        new, old = E.parse(text, "reference.x"), _old_parse(text)
        assert new == old and sp.srepr(new) == sp.srepr(old), text


def test_builtin_references_sample_bit_identically_to_the_old_pipeline():
    """parse_expr + diff + lambdify (a plain sympy pipeline) against Trajectory, to the last bit:
    the logs of the built-in scenarios stay bit-identical (the rest of the run did not change)."""
    t = np.arange(2001) * 0.001
    for name in ("sim1", "suite-fast-circle", "suite-step"):
        sc = load_scenario(name)
        fresh = Trajectory.from_strings(*(sc.reference.expressions[a] for a in AXES))
        for axis, order in zip(AXES, (4, 4, 4, 2)):
            assert _old_chain(sc, axis, order) == fresh.symbolic[axis], (name, axis)
        chains = {a: _old_chain(sc, a, 4) for a in ("x", "y", "z")}
        old_pos = sp.lambdify(E.T, [chains[a][k] for k in range(5) for a in ("x", "y", "z")], modules="numpy", cse=True)
        with np.errstate(all="ignore"):
            values = np.stack([np.broadcast_to(np.asarray(v, float), t.shape) for v in old_pos(t)], -1)
        np.testing.assert_array_equal(fresh.sample(t).position, values.reshape(t.shape + (5, 3)))
        # the samples kept by check_horizon for the run are those of a fresh evaluation
        grid = np.arange(sc.n_steps + 1) * sc.dt
        np.testing.assert_array_equal(sc.reference.sample(grid).position, fresh.sample(grid).position)
        np.testing.assert_array_equal(sc.reference.sample(grid).yaw, fresh.sample(grid).yaw)


def _old_chain(sc, axis, order):
    chain = [_old_parse(sc.reference.expressions[axis])]
    for _ in range(order):
        chain.append(sp.diff(chain[-1], E.T))
    return chain


# ---- code-execution payloads --------------------------------------------------------------------

PAYLOADS = [
    "__import__('os').system('touch {m}')",
    "__import__('os').system('touch {m}') + t",
    '__import__("pathlib").Path("{m}").touch()',
    "().__class__.__mro__[1].__subclasses__()",
    "[c for c in ().__class__.__base__.__subclasses__() if c.__name__ == 'Popen'][0](['touch', '{m}'])",
    "(lambda: __import__('os').system('touch {m}'))()",
    "lambda x: x",
    "exec(\"open('{m}', 'w')\")",
    "eval(\"open('{m}', 'w')\")",
    "open('{m}', 'w')",
    "compile('open(1)', 'f', 'exec')",
    "getattr(__builtins__, 'open')('{m}', 'w')",
    "__builtins__.open('{m}', 'w')",
    "globals()['__builtins__']",
    "t.__class__.__init__.__globals__",
    "sin.__globals__['__builtins__']['open']('{m}', 'w')",
    "E.__class__.__mro__",
    "exp(t).func(t)",
    "Symbol('x')",
    "sympify(\"__import__('os').system('touch {m}')\")",
    "S(\"__import__('os').system('touch {m}')\")",
    "parse_expr(\"__import__('os').system('touch {m}')\")",
    "Function('f')(t)",
    "Lambda(t, t)",
    "Integer(1)",
    "f\"{{__import__('os').system('touch {m}')}}\"",
    "(x := __import__('os')).system('touch {m}')",
    "{{__import__('os').system('touch {m}')}}",
    "t if __import__('os').system('touch {m}') else t",
    "[__import__('os').system('touch {m}')][0]",
    "sin(t, key=__import__('os').system('touch {m}'))",
    "sin(*[__import__('os').system('touch {m}')])",
    "sin(**{{'x': 1}})",
    "breakpoint()",
    "'touch {m}'",
    "t.subs(t, 1)",
    "pi.evalf(10**9)",
    "N(pi, 10**9)",
    "t < 1",
    "t and __import__('os')",
    "not t",
    "~t",
    "t @ t",
    "t % 2",
    "1j * t",
    "None",
    "...",
    "await t",
]


def test_code_execution_payloads_run_nothing_and_name_the_axis(tmp_path):
    marker = tmp_path / "marker"
    for i, payload in enumerate(PAYLOADS):
        text = payload.format(m=marker)
        axis = AXES[i % 4]
        path = _scenario_file(tmp_path, f"p{i}.toml", **{axis: text})
        rc, _, err = _run("run", str(path), "--quiet")
        line = _one_error_line(rc, err)
        assert line.startswith(f"quadfl: error: reference.{axis}: "), (payload, line)
        # the Python API: the same language
        with pytest.raises(ReferenceError_, match=rf"^reference\.{axis}: ") as info:
            Trajectory.from_strings(**{a: (text if a == axis else "0") for a in AXES})
        assert "\n" not in str(info.value)
        assert not marker.exists(), payload


def test_payloads_through_compare_sweep_and_log_metadata(tmp_path):
    marker = tmp_path / "marker"
    payload = f"__import__('os').system('touch {marker}')"
    hostile = _scenario_file(tmp_path, "hostile.toml", z=payload)
    # compare --suite FILE
    rc, _, err = _run("compare", "--suite", str(hostile), "--out", str(tmp_path / "cmp"), "--quiet")
    assert "reference.z: " in _one_error_line(rc, err)
    # a sweep spec whose base scenario is hostile
    spec = tmp_path / "spec.toml"
    spec.write_text('scenario = "hostile.toml"\nn = 2\n')
    rc, _, err = _run("sweep", str(spec), "--out", str(tmp_path / "sw"), "--quiet")
    assert "reference.z: " in _one_error_line(rc, err)
    # a log whose metadata carries the payload: plots parse it with the same language
    from quadfl.viz.plots import PlotError, linear_prediction

    log = simulate(load_scenario("sim2-cg1").with_overrides(duration=0.005, engine="analytic"))
    log.metadata["reference"]["x"] = payload
    saved = load_log(log.save(tmp_path / "hostile.npz"))
    with pytest.raises(PlotError, match="reference.x"):
        linear_prediction(saved)
    assert not marker.exists()


# ---- hang payloads ------------------------------------------------------------------------------

HANGS = [
    "9**9**9**9 * t",
    "10**10**10 * t",
    "factorial(10**9) * t",
    "t**1000**1000",
    "(1/3)**1000**1000 + t",
    "((3*t)**1000)**1000",
    "exp(1000*log(3*t))",
    "exp(1000*log(exp(1000*log(3*t))))",
    "(" * 300 + "t" + ")" * 300,
    "sin(" * 60 + "t" + ")" * 60,
    "tan(" * 20 + "t" + ")" * 20,
    "exp(" * 30 + "t" + ")" * 30,
    "+".join(["t"] * 450),
    "+".join(f"sin({k}*t)" for k in range(200)),
    "*".join(f"sin({k}*t)" for k in range(1, 40)),
    "/".join(f"(t+{k})" for k in range(1, 60)),
    "-" * 990 + "t",
]


@pytest.mark.parametrize("text", HANGS, ids=[f"hang{i}" for i in range(len(HANGS))])
def test_hang_payloads_are_rejected_within_two_seconds(text):
    t0 = time.perf_counter()
    with pytest.raises(ReferenceError_, match=r"^reference\.y: ") as info:
        Trajectory.from_strings("0", text, "1", "0")
    elapsed = time.perf_counter() - t0
    assert elapsed < 2.0, (text[:40], elapsed)
    assert "\n" not in str(info.value)


def test_bounds_are_the_documented_ones():
    # just inside and just outside each bound
    E.parse("t**1000", "reference.x")
    with pytest.raises(ReferenceError_, match="exponent"):
        E.parse("t**1001", "reference.x")
    E.parse("1e15*t", "reference.x")
    with pytest.raises(ReferenceError_, match="too large"):
        E.parse("1.1e15*t", "reference.x")
    with pytest.raises(ReferenceError_, match="too long"):
        E.parse("t" + " " * E.MAX_LENGTH, "reference.x")
    group = "(t + t + t + t + t + t + t)"  # 13 nodes
    E.parse("*".join([group] * 28), "reference.x")  # 28 * 13 + 27 = 391 nodes
    with pytest.raises(ReferenceError_, match="too large"):
        E.parse("*".join([group] * 31), "reference.x")  # 430 nodes
    E.parse("+".join(["t"] * 95), "reference.x")  # a sum of n terms nests n deep
    with pytest.raises(ReferenceError_, match="too deeply nested"):
        E.parse("+".join(["t"] * 102), "reference.x")
    # a fast circle, a figure-8 with a weave: cheap
    Trajectory.from_strings("3*sin(0.6*t)*exp(-0.1*t)", "1.5*sin(1.2*t)", "1 + 0.5*sin(0.6*t)", "atan(sin(t))")


# ---- finite on the horizon -----------------------------------------------------------------------


def test_a_reference_infinite_at_a_sample_time_is_rejected_before_simulating(tmp_path):
    path = _scenario_file(tmp_path, y="1/(t-0.005)")
    rc, out, err = _run("run", str(path), "--quiet", "--out", str(tmp_path / "x.npz"))
    line = _one_error_line(rc, err)
    assert "reference.y: " in line and "not finite at t = 0.005 s" in line
    assert not (tmp_path / "x.npz").exists() and out == ""


def test_rk4_half_steps_are_checked():
    half = 5 * 0.001 + 0.5 * 0.001  # t_5 + dt/2, as the continuous loop computes it
    data = json.loads(json.dumps(BASE))
    data["reference"]["z"] = f"1/(t - {half!r})"
    with pytest.raises(ScenarioError, match=rf"^reference\.z: .*not finite at t = {half:.6g} s"):
        parse_scenario(data)
    data["reference"]["z"] = "sqrt(t - 0.5)"  # NaN from t = 0 on
    with pytest.raises(ScenarioError, match=r"^reference\.z: .*not finite at t = 0 s"):
        parse_scenario(data)


def test_overrides_and_sweep_specs_check_the_new_horizon(tmp_path):
    bad_dt = 3 * 0.00125  # on the grid of --dt 0.00125, not on that of dt = 0.001 (nor its half steps)
    bad_end = 30 * 0.001  # beyond the file's horizon (0.02 s), inside --duration 0.04
    path = _scenario_file(tmp_path, x=f"1/(t - {bad_dt!r})", yaw=f"1/(t - {bad_end!r})")
    sc = load_scenario(str(path))
    with pytest.raises(ScenarioError, match=rf"^reference\.x: .*t = {bad_dt:.6g} s"):
        sc.with_overrides(dt=0.00125)
    with pytest.raises(ScenarioError, match=rf"^reference\.yaw: .*t = {bad_end:.6g} s"):
        sc.with_overrides(duration=0.04)
    rc, _, err = _run("run", str(path), "--quiet", "--dt", "0.00125")
    assert "reference.x: " in _one_error_line(rc, err)
    spec = tmp_path / "spec.toml"
    spec.write_text(f'scenario = "{path.name}"\nn = 2\nduration = 0.04\n')
    rc, _, err = _run("sweep", str(spec), "--out", str(tmp_path / "sw"), "--quiet")
    assert "reference.yaw: " in _one_error_line(rc, err)


def test_files_that_are_not_text_are_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b'name = "\xff\xfe"\n')
    rc, _, err = _run("run", str(bad), "--quiet")
    assert "not UTF-8" in _one_error_line(rc, err)
    rc, _, err = _run("sweep", str(bad), "--out", str(tmp_path / "sw"), "--quiet")
    assert "not UTF-8" in _one_error_line(rc, err)


def test_unallocatable_step_counts_are_one_line_before_any_allocation(tmp_path):
    data = json.loads(json.dumps(BASE))
    data["dt"] = 1e-12
    path = tmp_path / "tiny.toml"
    path.write_text(_toml(data))
    t0 = time.perf_counter()
    rc, _, err = _run("run", str(path), "--quiet")
    assert "dt: " in _one_error_line(rc, err) and "exceeds the limit" in err
    rc, _, err = _run("run", "sim1", "--quiet", "--dt", "1e-12")
    assert "--dt: " in _one_error_line(rc, err)
    spec = tmp_path / "spec.toml"
    spec.write_text('scenario = "sim1"\nn = 2\ndt = 1e-12\n')
    rc, _, err = _run("sweep", str(spec), "--out", str(tmp_path / "sw"), "--quiet")
    assert "exceeds the limit" in _one_error_line(rc, err)
    sc = load_scenario("sim2-cg1")
    with pytest.raises(ScenarioError, match="exceeds the limit"):  # the Python API, any construction
        replace(sc, dt=sc.duration / (MAX_STEPS * 10.0))
    assert time.perf_counter() - t0 < 10.0


# ---- non-finite commands end the run ---------------------------------------------------------------

NAN_CONTROLLER = """
import numpy as np
from quadfl.control.api import Command

class NaNAfter:
    name = "nan-after"

    def __init__(self, params=None, gains=None):
        self.hover = 0.25 * params.hover_thrust

    def reset(self):
        pass

    def step(self, t, state, ref, dt):
        f = np.full(4, self.hover)
        if t >= 0.005:
            f[1] = np.nan
        return Command(rotor_forces=f, thrust=float(np.sum(f)), torque=np.zeros(3))
"""


class _Bad:
    """An unwrapped controller (the Python API): NaN, or a finite force MuJoCo rejects (BADCTRL)."""

    name = "bad"

    def __init__(self, value):
        self.value = value

    def reset(self):
        pass

    def step(self, t, state, ref, dt):
        f = np.full(4, 4.905)
        if t >= 0.005:
            f[2] = self.value
        return Command(rotor_forces=f, thrust=float(np.sum(f)), torque=np.zeros(3))


@pytest.mark.parametrize("engine", ["mujoco", "analytic"])
def test_a_non_finite_command_ends_the_run_as_diverged(tmp_path, engine):
    ctrl = tmp_path / "nan_ctrl.py"
    ctrl.write_text(NAN_CONTROLLER)
    out = tmp_path / "run.npz"
    rc, _, err = _run(
        "run",
        "sim2-cg1",
        "--quiet",
        "--duration",
        "0.02",
        "--engine",
        engine,
        "--controller",
        f"{ctrl}:NaNAfter",
        "--out",
        str(out),
    )
    assert rc == 1 and "Traceback" not in err
    assert "quadfl: run failed: controller NaNAfter commanded non-finite rotor forces at t = 0.0050 s" in err
    log = load_log(out)
    assert log.metadata["status"] == "diverged" and log.n == 5
    for name in LOG_ARRAYS:
        if name != "thrust_rate":  # NaN by design for controllers that do not have u'
            assert np.isfinite(log.arrays[name]).all(), name
    # the Python loops without the CLI's wrapper, with and without realism toggles
    sc = load_scenario("sim2-cg1").with_overrides(duration=0.02)
    noisy = replace(sc, realism=replace(sc.realism, noise_std=(0.001, 0.0, 0.0, 0.0)))
    for s in (sc, noisy):
        log = simulate(s, engine, controller=_Bad(np.inf))
        assert log.metadata["status"] == "diverged" and log.n == 5
        assert log.metadata["message"] == "controller bad commanded non-finite rotor forces at t = 0.0050 s"
        assert np.isfinite(log.rotor_forces).all()


def test_mujoco_badctrl_is_a_divergence_not_a_free_fall():
    sc = load_scenario("sim2-cg1").with_overrides(duration=0.02)
    log = simulate(sc, "mujoco", controller=_Bad(1e11))  # finite, but MuJoCo zeroes it
    assert log.metadata["status"] == "diverged"
    assert "bad control" in log.metadata["message"] and "t = 0.0060 s" in log.metadata["message"]


def test_a_batch_marks_and_freezes_a_simulation_whose_commands_blow_up():
    from quadfl.sim.run.batch import case, simulate_batch

    sc = load_scenario("sim2-cg1").with_overrides(duration=0.01)
    ov = {"initial.position.x": np.array([0.0, 1e9, 0.0])}  # 1e9 m off: commands beyond MuJoCo's 1e10
    res = simulate_batch(sc, overrides=ov)
    assert list(res.status) == ["completed", "diverged", "completed"], res.messages
    assert res.messages[1] == "diverged at t = 0.0010 s: MuJoCo reported a bad control (NaN, inf or huge ctrl)"
    assert res.rows[1] == 1 and np.isnan(res.arrays["position"][1, 1:]).all()
    single = simulate(*case(sc, ov, 1)[:1], "mujoco", plant_params=case(sc, ov, 1)[1])
    assert single.metadata["message"] == res.messages[1] and single.n == res.rows[1]


def test_initial_states_mujoco_would_reset_are_refused():
    """Beyond 1e10 (mjMAXVAL) mj_step resets the simulation and the run would "complete" from rest."""
    data = json.loads(json.dumps(BASE))
    data["initial"]["velocity"] = [1e12, 0.0, 0.0]
    with pytest.raises(ScenarioError, match=r"^initial\.velocity: 1e\+12 exceeds 1e\+10"):
        parse_scenario(data)
    from quadfl.sim.run.batch import simulate_batch

    with pytest.raises(ScenarioError, match=r"^initial\.velocity\.x: 1e\+12 \(simulation 1\)"):
        simulate_batch(
            load_scenario("sim2-cg1").with_overrides(duration=0.01),
            overrides={"initial.velocity.x": np.array([0.0, 1e12])},
        )


# ---- hostile log files ------------------------------------------------------------------------------


def _write_npz(path: Path, members: dict[str, np.ndarray]) -> Path:
    with open(path, "wb") as fh:
        np.savez(fh, **members)
    return path


def test_hostile_log_files_are_one_line_errors(tmp_path):
    log = simulate(load_scenario("sim2-cg1").with_overrides(duration=0.005, engine="analytic"))
    good = {k: log.arrays[k] for k in LOG_ARRAYS}
    md = dict(log.metadata)
    variants = {
        "object": {**good, "metadata": np.array(json.dumps(md)), "t": np.array([None] * log.n, dtype=object)},
        "shape": {**good, "metadata": np.array(json.dumps(md)), "position": good["position"][:, :2]},
        "rows": {**good, "metadata": np.array(json.dumps(md)), "torque": good["torque"][:-1]},
        "ints": {**good, "metadata": np.array(json.dumps(md)), "t": np.arange(log.n)},
        "json": {**good, "metadata": np.array("{not json")},
        "list": {**good, "metadata": np.array("[1, 2]")},
        "deep": {**good, "metadata": np.array("[" * 50_000 + "]" * 50_000)},
        "huge": {**good, "metadata": np.array("x" * 1_200_000)},
        "gains": {**good, "metadata": np.array(json.dumps({**md, "gains": "CG1"}))},
        "status": {**good, "metadata": np.array(json.dumps({**md, "status": "fine"}))},
        "reference": {**good, "metadata": np.array(json.dumps({**md, "reference": {"x": {"a": 1}}}))},
        "missing": {"t": good["t"], "metadata": np.array("{}")},
    }
    for name, members in variants.items():
        path = tmp_path / f"{name}.npz"
        if name == "object":
            import zipfile

            with zipfile.ZipFile(path, "w") as zf:
                for k, v in members.items():
                    b = io.BytesIO()
                    np.save(b, v, allow_pickle=True)
                    zf.writestr(f"{k}.npy", b.getvalue())
        else:
            _write_npz(path, members)
        with pytest.raises(LogError, match=r"is not a quadfl log \(") as info:
            load_log(path)
        assert "\n" not in str(info.value), name
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(LogError, match="not an .npz archive"):
        load_log(tmp_path / "text.npz")
    # quadfl render: one line, exit 2
    rc, _, err = _run("render", str(tmp_path / "gains.npz"), "--video", str(tmp_path / "v.mp4"))
    assert "gains.npz" in _one_error_line(rc, err) and not (tmp_path / "v.mp4").exists()


# ---- property tests ----------------------------------------------------------------------------

TOKENS = [
    "t",
    "t",
    "pi",
    "E",
    "e",
    "1",
    "2.5",
    "1e3",
    "0",
    "7",
    "+",
    "-",
    "*",
    "/",
    "**",
    "^",
    "(",
    ")",
    "(",
    ")",
    "sin",
    "cos",
    "exp",
    "log",
    "sqrt",
    "tan",
    "asin",
    "atanh",
    "abs",
    ",",
    ".",
    "[",
    "]",
    "'",
    '"',
    " ",
    "__import__",
    "os",
    "lambda",
    ":",
    "=",
    "<",
    "x",
    "_",
    "!",
    "%",
    "@",
    "{",
    "}",
    "9",
    "**9",
    "if",
    "else",
    "for",
    "in",
    "f'",
    "\\",
    "\n",
    "#",
    "factorial",
    "Symbol",
    "__class__",
    ";",
    "j",
    "nan",
    "inf",
    "oo",
]

expression_text = st.one_of(st.lists(st.sampled_from(TOKENS), max_size=24).map("".join), st.text(max_size=40))


@settings(max_examples=250, deadline=3000, derandomize=True)
@given(expression_text)
def test_random_expression_strings_are_accepted_or_one_line(text):
    try:
        tr = Trajectory.from_strings("0", "0", "1", text)
    except ReferenceError_ as exc:
        msg = str(exc)
        assert msg.startswith("reference.yaw: ") and "\n" not in msg and "\r" not in msg
        return
    s = tr.sample(np.linspace(0.0, 1.0, 5))  # never raises; values may be non-finite (the horizon check)
    assert s.yaw.shape == (5, 3)


def _grammar():
    leaf = st.one_of(
        st.sampled_from(["t", "t", "pi", "E", "e"]),
        st.integers(0, 2000).map(str),
        st.sampled_from(["0.1", "2.7125", "1e-3", "4.905", "0.5", "3.0", "1e2"]),
    )

    def extend(inner):
        return st.one_of(
            st.tuples(inner, st.sampled_from(["+", "-", "*", "/"]), inner).map(lambda x: f"({x[0]} {x[1]} {x[2]})"),
            st.tuples(
                inner, st.sampled_from(["**", "^"]), st.sampled_from(["2", "3", "-1", "(1/2)", "(3/2)", "0.5", "t"])
            ).map(lambda x: f"{x[0]}{x[1]}{x[2]}"),
            st.tuples(st.sampled_from(sorted(E.FUNCTIONS)), inner).map(lambda x: f"{x[0]}({x[1]})"),
            inner.map(lambda x: f"-{x}"),
        )

    return st.recursive(leaf, extend, max_leaves=8)


@settings(max_examples=150, deadline=3000, derandomize=True)
@given(_grammar())
def test_valid_expressions_mean_what_parse_expr_made_of_them(text):
    try:
        new = E.parse(text, "reference.x")
    except ReferenceError_ as exc:  # a bound or a constant that is not finite (e.g. 1/0, log(0))
        assert str(exc).startswith("reference.x: ") and "\n" not in str(exc)
        return
    assert new == _old_parse(text), text


_VALUES = st.one_of(
    st.sampled_from(
        [
            math.nan,
            math.inf,
            -math.inf,
            0,
            -1,
            1e-12,
            1e300,
            -1e300,
            0.5,
            2,
            3.0,
            True,
            "",
            "abc",
            "nan",
            "CG1",
            "mujoco",
            [],
            [1],
            [1.0, 2.0],
            [1, 2, 3, 4],
            [math.nan, 0, 0],
            {},
            {"a": 1},
            "1/(t-0.005)",
            "9**9**9",
            "__import__('os')",
            "t",
            "sin(t)",
            [0.0, 1.5, 0.0],
            [1e9, 0.0, 0.0],
            "1e9*t",
            "exp(20*t)",
            "1/(t - 0.0105)",
        ]
    ),
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.integers(-(10**20), 10**20),
    st.text(max_size=12),
    st.lists(st.floats(-1e3, 1e3), max_size=5),
)


def _paths(d: dict, prefix=()):
    for k, v in d.items():
        yield prefix + (k,)
        if isinstance(v, dict):
            yield from _paths(v, prefix + (k,))


def _get(d, path):
    for k in path:
        d = d[k]
    return d


@st.composite
def _mutated(draw):
    d = json.loads(json.dumps(BASE))
    d["engine"] = draw(st.sampled_from(["analytic", "mujoco"]))
    for _ in range(draw(st.integers(1, 3))):
        paths = list(_paths(d))
        path = draw(st.sampled_from(paths))
        parent = _get(d, path[:-1])
        action = draw(st.sampled_from(["delete", "value", "value", "unknown", "length", "expression", "realism"]))
        if action == "delete":
            parent.pop(path[-1], None)
        elif action == "value":
            parent[path[-1]] = draw(_VALUES)
        elif action == "unknown":
            parent[draw(st.sampled_from(["bogus", "durationn", "x2", "seed"]))] = draw(_VALUES)
        elif action == "length" and isinstance(parent.get(path[-1]), list):
            v = parent[path[-1]]
            parent[path[-1]] = v[:-1] if draw(st.booleans()) else v + [0.0]
        elif action == "expression" and isinstance(d.get("reference"), dict):
            d["reference"][draw(st.sampled_from(AXES))] = draw(expression_text)
        elif action == "realism":
            d["realism"] = draw(
                st.sampled_from(
                    [
                        {"noise": {"position": 0.01}, "seed": 3},
                        {"rotor_limits": [-600.0, 600.0]},
                        {"rotor_lag": 0.01},
                        {"control_dt": 0.002},
                        {"wind": {"velocity": [1.0, 0.0, 0.0], "drag": 0.05}},
                        {"noise": {"position": math.nan}},
                        {"rotor_limits": [1.0]},
                        {"seed": -1},
                        {"control_dt": 0.0015},
                    ]
                )
            )
    text = _toml(d)
    if draw(st.integers(0, 5)) == 0:  # broken TOML
        i = draw(st.integers(0, len(text)))
        text = text[:i] + draw(st.sampled_from(["=", "[", "]", '"', "{", "\n[x", "= =", "'''", "\\u"])) + text[i:]
    return text


def _variant(**changes) -> str:
    d = json.loads(json.dumps(BASE))
    for path, value in changes.items():
        *parents, leaf = path.split("__")
        _get(d, parents)[leaf] = value
    return _toml(d)


@settings(max_examples=60, deadline=6000, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(_mutated())
@example(_variant(engine="mujoco", initial__position=[1e9, 0.0, 0.0]))  # diverges (MuJoCo's BADCTRL): exit 1
@example(_variant(initial__velocity=[1e8, 0.0, 0.0]))  # beyond the divergence limit at once: exit 1
@example(_variant(reference__y="1/(t-0.005)"))  # infinite at a sample time: exit 2
def test_mutated_scenario_files_exit_0_1_with_finite_logs_or_2_with_one_line(tmp_path_factory, text):
    folder = tmp_path_factory.mktemp("mut", numbered=True)
    path, out = folder / "s.toml", folder / "s.npz"
    path.write_text(text)
    rc, _, err = _run("run", str(path), "--quiet", "--out", str(out))
    assert "Traceback" not in err
    if rc == 2:
        _one_error_line(rc, err)
        assert not out.exists()
        return
    assert rc in (0, 1), (rc, err)
    log = load_log(out)
    if rc == 0:
        assert log.metadata["status"] == "completed"
        for name in LOG_ARRAYS:
            assert np.isfinite(log.arrays[name]).all(), name
    else:
        assert log.metadata["status"] != "completed" and "quadfl: run failed: " in err
