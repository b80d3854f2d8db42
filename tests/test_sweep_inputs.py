"""Sweep specs a user can get wrong: every one is refused where the spec is read, before
any run, with one line naming the key; and a property test over mutated specs (parse only)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from quadfl import cli
from quadfl.errors import QuadflError, ScenarioError
from quadfl.scenario.format import parse_scenario
from quadfl.sim.run.batch import PARAMETERS
from quadfl.studies.sweep import (
    MAX_RUNS,
    MAX_SWEEP_BYTES,
    SCHEDULER_TIMEOUT_S,
    connect,
    load_spec,
    parse_spec,
    run_sweep,
    sample,
    sweep_memory,
)

# A generated vehicle whose rotors are given as positions (frame "custom"): no arm length to vary.
CUSTOM_SCENARIO = """
name = "custom-rotors"
duration = 0.05
dt = 0.01
gains = "CG1"
[vehicle]
mass = 2.0
inertia = [1.2416, 1.2416, 2.4832]
rotor_positions = [[0.2, 0.0, 0.0], [0.0, -0.2, 0.0], [-0.2, 0.0, 0.0], [0.0, 0.2, 0.0]]
[initial]
position = [0.0, 0.0, 0.0]
[reference]
x = "0"
y = "0"
z = "0"
yaw = "0"
"""

MJCF_SCENARIO = (
    CUSTOM_SCENARIO.split("[vehicle]")[0]
    + """[vehicle]
mjcf = "VEHICLE"
[initial]
position = [0.0, 0.0, 0.0]
[reference]
x = "0"
y = "0"
z = "0"
yaw = "0"
"""
)

# One rigid body in two MJCF bodies: a welded child body (no joint) carries 0.3 kg of the 1.5 kg.
TWO_BODIES = """<mujoco model="twobody">
  <option gravity="0 0 -9.81"/>
  <worldbody>
    <body name="frame" pos="0 0 1">
      <freejoint/>
      <inertial pos="0 0 0" mass="1.2" diaginertia="0.02 0.02 0.035"/>
      <site name="r1" pos="0.2 0 0"/>
      <site name="r2" pos="0 -0.2 0"/>
      <site name="r3" pos="-0.2 0 0"/>
      <site name="r4" pos="0 0.2 0"/>
      <body name="battery" pos="0 0 -0.03">
        <inertial pos="0 0 0" mass="0.3" diaginertia="0.001 0.001 0.001"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <general site="r1" gear="0 0 1 0 0 -0.01"/>
    <general site="r2" gear="0 0 1 0 0 0.01"/>
    <general site="r3" gear="0 0 1 0 0 -0.01"/>
    <general site="r4" gear="0 0 1 0 0 0.01"/>
  </actuator>
</mujoco>
"""

ROOT = Path(__file__).resolve().parents[1]


def _base(tmp_path: Path, which: str) -> str:
    """A scenario file name (relative to tmp_path) for ``which`` plant vehicle."""
    if which == "sim1":
        return "sim1"
    if which == "custom":
        text = CUSTOM_SCENARIO
    elif which == "xframe":
        text = MJCF_SCENARIO.replace("VEHICLE", str(ROOT / "examples" / "vehicles" / "xframe.xml"))
    else:
        (tmp_path / "twobody.xml").write_text(TWO_BODIES)
        text = MJCF_SCENARIO.replace("VEHICLE", "twobody.xml")
    (tmp_path / f"{which}.toml").write_text(text)
    return f"{which}.toml"


def _data(scenario: str, vary: dict, **top) -> dict:
    return {"scenario": scenario, "n": 4, "seed": 3, "duration": 0.05, "vary": vary, **top}


def _one_line(exc: BaseException) -> str:
    text = str(exc)
    assert "\n" not in text and text, text
    return text


# ---- plant parameters the vehicle cannot vary ------------------------------------------------------


@pytest.mark.parametrize(
    "which, name, needle",
    [
        (
            "custom",
            "plant.arm_length",
            "vary.plant.arm_length: the plant vehicle 'custom' has explicit rotor positions",
        ),
        (
            "xframe",
            "plant.c",
            "vary.plant.c: the plant vehicle 'xframe' is an imported MJCF whose rotor sites and gears are its own",
        ),
        ("xframe", "plant.arm_length", "vary.plant.arm_length: the plant vehicle 'xframe' is an imported MJCF"),
        (
            "twobody",
            "plant.mass",
            "vary.plant.mass: the plant vehicle 'twobody' is an imported MJCF of several bodies (1.5 kg in all, 1.2 kg",
        ),
        ("twobody", "plant.Izz", "vary.plant.Izz: the plant vehicle 'twobody' is an imported MJCF of several bodies"),
    ],
)
def test_plant_parameters_the_vehicle_cannot_vary_are_refused_where_the_spec_is_read(tmp_path, which, name, needle):
    data = _data(_base(tmp_path, which), {name: {"uniform": [0.01, 0.02] if name == "plant.c" else [0.9, 1.1]}})
    with pytest.raises(ScenarioError) as exc:
        parse_spec(data, tmp_path)
    assert needle in _one_line(exc.value)


def test_the_cli_refuses_them_in_one_line_before_any_run(tmp_path, capsys, monkeypatch):
    import quadfl.studies.sweep as S

    def no_run(*args, **kwargs):
        raise AssertionError("a run started")

    monkeypatch.setattr(S, "simulate_batch", no_run)
    spec = tmp_path / "spec.toml"
    spec.write_text(
        f'scenario = "{_base(tmp_path, "xframe")}"\nn = 3\n[vary]\n"plant.c" = {{ uniform = [0.01, 0.02] }}\n'
    )
    assert cli.main(["sweep", str(spec), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(
        "quadfl: error: vary.plant.c: the plant vehicle 'xframe' is an imported MJCF"
    ), err


def test_what_the_vehicle_can_vary_still_runs(tmp_path):
    """A single-body MJCF varies its mass and inertia; the paper's layout its arm length and c. The
    rule that refuses the others must not refuse these (rows equal their single runs elsewhere)."""
    ok = parse_spec(
        _data(
            _base(tmp_path, "xframe"),
            {"plant.mass": {"uniform": [1.1, 1.3]}, "plant.inertia_scale": {"uniform": [0.9, 1.1]}},
        ),
        tmp_path,
    )
    res = run_sweep(ok, threads=1)
    assert (res.columns["status"] == "completed").all()
    paper = parse_spec(
        _data("sim1", {"plant.arm_length": {"uniform": [0.18, 0.22]}, "plant.c": {"list": [0.01, 0.02]}})
    )
    assert (run_sweep(paper, threads=1).columns["status"] == "completed").all()


def test_a_batch_with_such_overrides_is_a_scenario_error_naming_the_parameter(tmp_path):
    """quadfl.sim.run.batch.simulate_batch applies the same rule to its values (it raised a ValueError)."""
    from quadfl.scenario.format import load_scenario
    from quadfl.sim.run.batch import simulate_batch

    sc = load_scenario(tmp_path / _base(tmp_path, "custom"))
    with pytest.raises(
        ScenarioError, match=r"^plant\.arm_length: the plant vehicle 'custom' has explicit rotor positions"
    ):
        simulate_batch(sc, overrides={"plant.arm_length": np.array([0.2, 0.25])})
    two = load_scenario(tmp_path / _base(tmp_path, "twobody"))
    with pytest.raises(
        ScenarioError, match=r"^plant\.mass: the plant vehicle 'twobody' is an imported MJCF of several"
    ):
        simulate_batch(two, overrides={"plant.mass": np.array([1.5, 1.6])})


# ---- sampled plants that are not rigid bodies -------------------------------------------------------


@pytest.mark.parametrize(
    "name, lo, hi, reason",
    [
        ("plant.Ixy", 5.0, 6.0, "positive definite"),  # |Ixy| > Ixx = Iyy = 1.2416: an eigenvalue < 0
        ("plant.Izz", 100.0, 200.0, "violate I1 + I2 >= I3"),  # Izz > Ixx + Iyy = 2.4832
    ],
)
def test_sampled_inertia_that_is_not_a_rigid_body_is_refused_as_the_plant_table_is(name, lo, hi, reason):
    data = _data("sim1", {name: {"uniform": [lo, hi]}})
    with pytest.raises(ScenarioError) as exc:
        parse_spec(data)
    first = sample(parse_spec(data, check=False))[name][0]  # every draw in [lo, hi] is bad: the first is sample 0
    assert _one_line(exc.value).startswith(f"vary.{name}: sample 0 ({name} = {first:.6g}) is refused")
    assert reason in str(exc.value)
    # The same number in a [plant] table: refused too, for the same reason.
    entries = {"Ixx": 1.2416, "Iyy": 1.2416, "Izz": 2.4832, "Ixy": 0.0}
    entries[name.split(".")[1]] = float(first)
    tensor = [[entries["Ixx"], entries["Ixy"], 0.0], [entries["Ixy"], entries["Iyy"], 0.0], [0.0, 0.0, entries["Izz"]]]
    table = {
        "name": "x",
        "duration": 1.0,
        "dt": 0.01,
        "gains": "CG1",
        "initial": {"position": [0, 0, 0]},
        "reference": {"x": "0", "y": "0", "z": "0", "yaw": "0"},
        "plant": {"mass": 2.0, "inertia": tensor},
    }
    with pytest.raises(ScenarioError, match=reason.replace("+", r"\+")):
        parse_scenario(table)


def test_the_first_bad_sample_is_named_with_its_index_and_value():
    """A list draw of Izz: 2.0 is a rigid body with Ixx = Iyy = 1.2416 (I1 + I2 = 2.4832 >= Izz), 3.0
    is not; the message names the first run that drew 3.0."""
    data = _data("sim1", {"plant.Izz": {"list": [2.0, 2.0, 2.0, 3.0]}}, n=50, seed=6)
    izz = sample(parse_spec(data, check=False))["plant.Izz"]
    first = int(np.argmax(izz == 3.0))
    assert first > 0 and (izz[:first] == 2.0).all()  # the seed puts good draws first: the index matters
    with pytest.raises(ScenarioError, match=rf"^vary\.plant\.Izz: sample {first} \(plant\.Izz = 3\) is refused"):
        parse_spec(data)


@pytest.mark.parametrize(
    "vary, needle",
    [
        ({"plant.mass": {"uniform": [1e-300, 1e-299]}}, "vary.plant.mass: sample 0"),  # below mjMINVAL
        ({"plant.mass": {"normal": [2.0, 3.0]}}, "(a normal draw can be; narrow it or use uniform)"),
        (
            {"plant.inertia_scale": {"uniform": [1e-20, 2e-20]}},
            "vary.plant.inertia_scale: sample 0",
        ),  # moments < mjMINVAL
        ({"plant.Ixx": {"uniform": [1.0, 1.2]}, "plant.Izz": {"uniform": [2.45, 2.5]}}, "vary.plant.Ixx: sample 0"),
        ({"plant.mass": {"uniform": [-1e308, 1e308]}}, "vary.plant.mass.uniform: the range"),  # hi - lo overflows
        ({"initial.position.x": {"normal": [0.0, 1e300]}}, "vary.initial.position.x: "),
        ({"plant.mass": {"list": [2.0, 10**400]}}, "vary.plant.mass.list: expected a finite number, got 1000000000"),
        ({"realism.seed": {"list": [1.0, 1e300]}}, "vary.realism.seed.list: seeds must be integers from 0 to 2^53"),
    ],
)
def test_other_bad_samples_are_refused_naming_the_parameter(vary, needle):
    with pytest.raises(ScenarioError) as exc:
        parse_spec(_data("sim1", vary, n=20))
    assert needle in _one_line(exc.value)


def test_wind_without_drag_is_refused_as_the_realism_table_refuses_it():
    with pytest.raises(ScenarioError, match=r"^vary\.realism\.wind\.velocity\.x: sample 0 .* with drag 0"):
        parse_spec(_data("sim1", {"realism.wind.velocity.x": {"uniform": [1.0, 2.0]}}))
    with pytest.raises(ScenarioError, match=r"^vary\.realism\.wind\.drag: sample \d+ has realism\.wind\.velocity\.x"):
        parse_spec(
            _data(
                "sim1",
                {"realism.wind.drag": {"list": [0.0, 0.1]}},
                n=10,
                realism={"wind": {"velocity": [1.0, 0.0, 0.0], "drag": 0.1}},
            )
        )


# ---- unknown keys suggest the nearest valid name ----------------------------------------------------


@pytest.mark.parametrize(
    "data, needle",
    [
        (
            _data("sim1", {"plant.mas": {"uniform": [1.0, 2.0]}}),
            "vary.plant.mas: unknown parameter; did you mean 'plant.mass'",
        ),
        (
            _data("sim1", {"plant.mass": {"unifrom": [1.0, 2.0]}}),
            "unknown distribution 'unifrom', did you mean 'uniform'?",
        ),
        ({**_data("sim1", {}), "sed": 4}, "sed: unknown key in <spec>; did you mean 'seed'?"),
    ],
)
def test_unknown_keys_suggest_the_nearest_valid_name(data, needle):
    with pytest.raises(ScenarioError) as exc:
        parse_spec(data)
    assert needle in _one_line(exc.value)
    assert "initial.attitude.phi" not in str(exc.value)  # not a list of unrelated names


# ---- duration past a waypoint course that is not at rest ---------------------------------------------

COURSE = """
name = "moving-end"
duration = 3.0
dt = 0.01
gains = "CG1"
[initial]
position = [0.0, 0.0, 1.0]
[reference]
waypoints = [[0.0, 0.0, 0.0, 1.0, 0.0], [1.5, 1.0, 0.5, 1.2, 0.0], [3.0, 2.0, 0.0, 1.0, 0.0]]
end = [[0.5, 0.0, 0.0, 0.0]]
"""


def test_a_sweep_duration_past_a_moving_course_end_is_refused(tmp_path):
    (tmp_path / "course.toml").write_text(COURSE)
    ok = parse_spec({"scenario": "course.toml", "n": 2, "duration": 2.0}, tmp_path)  # within the course
    assert ok.scenario.duration == 2.0
    with pytest.raises(ScenarioError) as exc:
        parse_spec({"scenario": "course.toml", "n": 2, "duration": 3.5}, tmp_path)
    assert _one_line(exc.value).startswith("duration: 3.5 s runs the waypoint course past its last waypoint (t = 3 s)")


def test_minus_zero_in_a_distribution_is_zero():
    """-0.0 passes std >= 0 and lo <= hi; numpy refused its sign bit (ValueError: scale < 0, high -
    low < 0). A std of 0 or an empty range is a constant."""
    spec = parse_spec(
        _data("sim1", {"initial.position.y": {"normal": [0.5, -0.0]}, "initial.position.x": {"uniform": [0.0, -0.0]}})
    )
    values = sample(spec)
    assert (values["initial.position.y"] == 0.5).all() and (values["initial.position.x"] == 0.0).all()


def test_spec_overrides_name_the_spec_keys_not_the_cli_options():
    with pytest.raises(ScenarioError, match=r"^dt: "):
        parse_spec({"scenario": "sim1", "n": 2, "dt": 0.0015, "duration": 0.01})
    with pytest.raises(ScenarioError, match=r"^duration: must be positive"):
        parse_spec({"scenario": "sim1", "n": 2, "duration": -1.0})


# ---- the scheduler, the TOML reader, the memory bound ------------------------------------------------


def test_an_unreachable_scheduler_fails_within_the_bounded_timeout(monkeypatch):
    distributed = pytest.importorskip("dask.distributed")
    seen = {}

    def fake_client(address, timeout=None, **kwargs):
        seen.update(address=address, timeout=timeout)
        raise OSError(f"Timed out trying to connect to {address} after {timeout} s")

    monkeypatch.setattr(distributed, "Client", fake_client)
    with pytest.raises(ScenarioError) as exc:
        connect("tcp://192.0.2.1:8786")
    # Dask's default is 30 s (and retries: 11.4 s seen); a few seconds is enough for a scheduler that is up.
    assert seen == {"address": "tcp://192.0.2.1:8786", "timeout": SCHEDULER_TIMEOUT_S} and SCHEDULER_TIMEOUT_S <= 5
    assert _one_line(exc.value).startswith("--scheduler: cannot connect to 'tcp://192.0.2.1:8786' within 3 s")


def test_a_real_closed_port_gives_the_line_naming_the_address():
    pytest.importorskip("dask.distributed")
    with pytest.raises(ScenarioError, match=r"^--scheduler: cannot connect to 'tcp://127\.0\.0\.1:1' within 0\.5 s"):
        connect("tcp://127.0.0.1:1", timeout=0.5)


def test_the_spec_file_is_read_with_bounded_size_and_nesting(tmp_path):
    deep = tmp_path / "deep.toml"
    deep.write_text("n = " + "[" * 200_000 + "]" * 200_000 + "\n")  # tomllib: a RecursionError unless guarded
    with pytest.raises(ScenarioError) as exc:
        load_spec(deep)
    assert _one_line(exc.value).startswith("spec: ") and "nest" in str(exc.value)
    with pytest.raises(ScenarioError, match=r"^spec: no such file"):
        load_spec(tmp_path / "none.toml")


def test_the_memory_of_the_results_is_bounded_before_any_run():
    steps = 20_000  # sim1: 20 s at dt = 1 ms
    assert sweep_memory(MAX_RUNS, 0, steps, 201) > MAX_SWEEP_BYTES  # 10^7 envelopes of 201 points: 45 GiB
    with pytest.raises(ScenarioError) as exc:
        parse_spec({"scenario": "sim1", "n": MAX_RUNS})
    assert _one_line(exc.value).startswith(f"n: {MAX_RUNS} runs of {steps} steps with envelope_points = 201")
    assert "GiB" in str(exc.value)
    # One run of 5e7 steps (the step limit): its chunk's reference alone is 296 B x 5e7 = 13.8 GiB;
    # refused before the horizon is checked (which samples the reference at every step).
    assert sweep_memory(1, 0, 50_000_000, 201) > MAX_SWEEP_BYTES
    with pytest.raises(ScenarioError, match=r"^n: 1 runs of 50000000 steps .* 13\.8 GiB"):
        parse_spec({"scenario": "sim1", "n": 1, "duration": 50_000.0})


def test_the_memory_estimate_counts_the_envelope_the_sweep_keeps():
    """sweep_memory's envelope samples per run are those simulate_batch keeps (50 steps, 7 points:
    every 8th step, rows 0, 8, ..., 48: 7 samples)."""
    spec = parse_spec({"scenario": "sim1", "n": 3, "duration": 0.05, "envelope_points": 7})
    res = run_sweep(spec, threads=1)
    m = res.envelope.shape[1]
    assert res.envelope.shape == (3, 7)
    n_cols = 12 + 0 + 8
    assert sweep_memory(3, 0, 50, 7) == 8 * 3 * n_cols + 3 * 8 * 3 * m + 296 * 51 + 1 * (1024 + 8 * m)
    # 10^7 chunks of one run: their bookkeeping alone is 10^7 x (1024 + 8 x 3) B = 9.8 GiB.
    assert sweep_memory(MAX_RUNS, 0, 5, 2, chunk=1) > MAX_SWEEP_BYTES > sweep_memory(MAX_RUNS, 0, 5, 2, chunk=1000)


def test_the_reference_term_is_what_a_chunk_holds_per_step():
    """REFERENCE_BYTES_PER_STEP against tracemalloc's peak of one chunk at two horizons: the
    difference of peaks over the difference of steps is the per-step memory (the fixed part cancels)."""
    import tracemalloc

    from quadfl.scenario.format import load_scenario
    from quadfl.sim.run.batch import simulate_batch
    from quadfl.studies.sweep import REFERENCE_BYTES_PER_STEP

    sc = load_scenario("sim1")
    simulate_batch(sc.with_overrides(duration=0.01), 2, record="metrics", envelope_points=2)  # one-off set-up
    peaks = []
    for steps in (5_000, 15_000):
        longer = sc.with_overrides(duration=steps * sc.dt)  # (its horizon check is not the chunk's memory)
        tracemalloc.start()
        simulate_batch(longer, 2, record="metrics", envelope_points=2)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    per_step = (peaks[1] - peaks[0]) / 10_000
    assert 0.9 * REFERENCE_BYTES_PER_STEP <= per_step <= 1.1 * REFERENCE_BYTES_PER_STEP, per_step


# ---- fuzz: mutated specs, parse only -----------------------------------------------------------------

HOSTILE = [
    math.inf,
    -math.inf,
    math.nan,
    1e308,
    -1e308,
    1.7976931348623157e308,
    5e-324,
    1e-300,
    0.0,
    -0.0,
    -1.0,
    1.0,
    2.0,
    0.5,
    1e10,
    1e11,
    2**53,
    2**63,
    10**400,
    True,
    "1.0",
    None,
    [],
    {},
    [1.0, 2.0],
]
numbers = st.one_of(
    st.sampled_from(HOSTILE),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2**70), max_value=2**70),
)
names = st.one_of(
    st.sampled_from(sorted(PARAMETERS)),
    st.sampled_from(sorted(PARAMETERS)).map(lambda s: s[:-1]),  # a typo
    st.text(min_size=0, max_size=20),
)
distribution = st.one_of(
    st.builds(
        lambda kind, args: {kind: args},
        st.sampled_from(["uniform", "normal", "list"]),
        st.lists(numbers, min_size=0, max_size=4),
    ),
    st.dictionaries(
        st.sampled_from(["uniform", "normal", "list", "beta", "unifrom"]),
        st.one_of(st.lists(numbers, min_size=0, max_size=5), numbers),
        min_size=0,
        max_size=2,
    ),
    numbers,
)
top_value = {
    "n": st.one_of(
        st.integers(min_value=-5, max_value=60), st.sampled_from([0, 10**7, 10**7 + 1, 2**63, 10**30]), numbers
    ),
    "seed": st.one_of(st.integers(min_value=-3, max_value=2**64), numbers),
    "chunk": st.one_of(st.integers(min_value=-2, max_value=10**9), numbers),
    "band": numbers,
    "envelope_points": st.one_of(st.integers(min_value=-2, max_value=10**12), numbers),
    "duration": st.one_of(st.sampled_from([0.01, 0.013, 0.05, 1e-300, 1e308, 0.0, 3.5, 50_000.0]), numbers),
    "dt": st.one_of(st.sampled_from([0.001, 0.0015, 0.01, 1.0, 0.0, -0.0, 1e-300, 5e-324]), numbers),
    "name": st.one_of(st.text(max_size=10), numbers),
    "scenario": st.one_of(st.sampled_from(["sim1", "nope", "", "course.toml", "x\x00.toml", "a" * 5000]), numbers),
    "controller": st.one_of(st.sampled_from(["paper", "se3", "pid", "nope", "missing.py:X", ":", "a:b"]), numbers),
    "realism": st.one_of(
        st.dictionaries(
            st.sampled_from(["rotor_limits", "rotor_lag", "seed", "noise", "lag"]),
            st.one_of(numbers, st.lists(numbers, max_size=3)),
            max_size=2,
        ),
        numbers,
    ),
    "zzz": numbers,
}


@st.composite
def mutated_specs(draw):
    data = {
        "scenario": "sim1",
        "n": 3,
        "duration": 0.05,
        "vary": {"plant.mass": {"uniform": [1.6, 2.4]}, "initial.position.x": {"normal": [0.0, 0.1]}},
    }
    for key in draw(st.lists(st.sampled_from(sorted(top_value)), max_size=3, unique=True)):
        data[key] = draw(top_value[key])
    vary = dict(data["vary"])
    for _ in range(draw(st.integers(0, 3))):
        vary[draw(names)] = draw(distribution)
    if draw(st.booleans()):
        vary.pop(draw(st.sampled_from(sorted(vary) or ["-"])), None)
    data["vary"] = vary if draw(st.integers(0, 9)) else draw(numbers)
    if draw(st.integers(0, 9)) == 0:
        data.pop(draw(st.sampled_from(["scenario", "n"])))
    return data


finite = st.one_of(
    st.sampled_from([1e308, -1e308, 1e-300, -1e-300, 5e-324, 0.0, -0.0, -1.0, 1.0, 2.0, 1e10, 1e11, 3.0, 0.1]),
    st.floats(min_value=-1e308, max_value=1e308, allow_nan=False, allow_infinity=False),
    st.floats(min_value=-5.0, max_value=5.0),
)


@st.composite
def hostile_distributions(draw, big_n: bool = False):
    """Well-formed specs whose distributions carry hostile finite numbers (negative ranges, 1e308,
    denormals, huge std), on four plant vehicles; reaches the draws and the per-sample plant check."""
    data = {
        "scenario": draw(st.sampled_from(["sim1", "custom.toml", "xframe.toml", "course.toml"])),
        "n": draw(st.integers(1, 200) | (st.sampled_from([10**5, 10**6, MAX_RUNS]) if big_n else st.just(7))),
        "seed": draw(st.integers(0, 2**32)),
        "duration": 0.05,
        "envelope_points": draw(st.sampled_from([2, 3, 201])),
    }
    vary = {}
    for name in draw(st.lists(st.sampled_from(sorted(PARAMETERS)), min_size=1, max_size=4, unique=True)):
        kind = draw(st.sampled_from(["uniform", "normal", "list"]))
        args = draw(
            st.lists(finite, min_size=1, max_size=4) if kind == "list" else st.lists(finite, min_size=2, max_size=2)
        )
        if kind == "uniform" and draw(st.booleans()):
            args = sorted(args)  # mostly lo <= hi, to reach the draws
        vary[name] = {kind: args}
    data["vary"] = vary
    return data


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz")
    (d / "course.toml").write_text(COURSE)
    (d / "custom.toml").write_text(CUSTOM_SCENARIO)
    (d / "xframe.toml").write_text(MJCF_SCENARIO.replace("VEHICLE", str(ROOT / "examples" / "vehicles" / "xframe.xml")))
    return d


def _parse_or_one_line(data, base_dir):
    try:
        spec = parse_spec(data, base_dir)
    except QuadflError as exc:
        text = str(exc)
        assert text and "\n" not in text and len(text) < 1000, text
        return None
    assert 1 <= spec.n <= MAX_RUNS
    values = sample(spec)  # parse_spec drew and checked them: drawing again cannot fail
    for name, v in values.items():
        assert v.shape == (spec.n,) and np.isfinite(v).all(), name
    return spec


@settings(
    max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
)
@given(data=hostile_distributions())
def test_fuzz_hostile_distributions_parse_or_are_one_quadfl_line(fuzz_dir, data):
    """Parse only: every accepted spec's sampled plants are ones QuadParams accepts (a [plant] table
    of those numbers would be accepted)."""
    from quadfl.sim.run.batch import plant_params

    spec = _parse_or_one_line(data, fuzz_dir)
    if spec is None:
        return
    values = sample(spec)
    names = [k for k in values if k.startswith("plant.")]
    for i in range(spec.n):
        plant_params(spec.scenario.plant_vehicle.params, {k: float(values[k][i]) for k in names})  # raises if not


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
)
@given(data=mutated_specs())
def test_fuzz_every_mutated_spec_parses_or_is_one_quadfl_line(fuzz_dir, data):
    """Parse only (no simulation): a SweepSpec whose draws a run can take, or one QuadflError line.
    Bounded memory and time: n is at most 60 but for a few huge values (10^7 and beyond), which the
    run limit, the memory bound or the distinct-plant bound refuse, or which draw in about a second."""
    _parse_or_one_line(data, fuzz_dir)


SPEC_TEXT = """scenario = "sim1"
n = 3
seed = 1
duration = 0.05
[realism]
rotor_limits = [-600.0, 600.0]
[vary]
"plant.mass" = { uniform = [1.6, 2.4] }
"initial.attitude.theta" = { list = [0.0, 0.1] }
"""


INSERTS = "[]{}=,.#\n 0123456789eE+-_abcxyz\x00\u00e9\"'\\"


@st.composite
def mutated_files(draw):
    """A spec file's text with a few edits: characters inserted or deleted, a number replaced by a
    hostile literal (inf, nan, 1e999, a 400-digit integer), deep brackets."""
    text = SPEC_TEXT
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["insert", "delete", "number", "nest"]))
        i = draw(st.integers(0, len(text)))
        if op == "insert":
            text = text[:i] + draw(st.text(alphabet=INSERTS, max_size=6)) + text[i:]
        elif op == "delete":
            text = text[:i] + text[i + draw(st.integers(1, 8)) :]
        elif op == "number":
            lit = draw(
                st.sampled_from(
                    ["inf", "-inf", "nan", "1e999", "1" + "0" * 400, "-0.0", "5e-324", "1.7976931348623157e308"]
                )
            )
            text = text.replace(draw(st.sampled_from(["1.6", "2.4", "600.0", "0.05", "3", "0.1"])), lit, 1)
        else:
            depth = draw(st.sampled_from([10, 70, 5000]))
            text = text.replace("[1.6, 2.4]", "[" * depth + "1.6" + "]" * depth, 1)
    return text


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
)
@given(text=mutated_files())
def test_fuzz_mutated_spec_files_load_or_are_one_quadfl_line(fuzz_dir, text):
    path = fuzz_dir / "mutated.toml"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        load_spec(path)
    except QuadflError as exc:
        assert str(exc) and "\n" not in str(exc) and len(str(exc)) < 1000, str(exc)


def test_a_sampled_rotor_bound_on_a_vehicle_with_per_rotor_limits_is_checked_against_each_rotor():
    """iris-step flies the Iris's own limits, one (0, 7.07) N pair per rotor: a sampled f_max is
    checked against every rotor's f_min (it once met a (4, 2) table as if it were one pair: a
    numpy broadcast traceback)."""
    spec = parse_spec(_data("iris-step", {"realism.rotor_limits.max": {"uniform": [5.0, 6.0]}}, n=4))
    assert np.asarray(spec.scenario.realism.rotor_limits).shape == (4, 2)
    with pytest.raises(ScenarioError, match=r"^vary\.realism\.rotor_limits: a sampled f_min is not below f_max"):
        parse_spec(_data("iris-step", {"realism.rotor_limits.min": {"uniform": [7.5, 8.0]}}, n=4))
