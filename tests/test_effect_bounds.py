"""Hostile numbers in the plant-effect tables and in draws of them: every one is refused in one line
naming the key, as the same number in a scenario file is (never an OverflowError, never a vehicle
that flies with no force); hostile logs are refused before they are read when drawing them would not
fit in memory, and a log with infinite positions is plotted without its infinite part."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from quadfl import cli
from quadfl.errors import LogError, ScenarioError, VehicleError
from quadfl.log import LOG_WORK_FACTOR, SimLog, load_log
from quadfl.model.params import MAX_MAGNITUDE, MIN_VALUE
from quadfl.model.rotor import AeroModel, RotorModel, check_constant
from quadfl.model.vehicle import AERO_KEYS, PRESET_ROTORS, ROTOR_KEYS
from quadfl.scenario.format import loads_toml, parse_scenario
from quadfl.sim.run.batch.overrides import MAX_LATENCY_STEPS, check_overrides, parameter_bounds
from quadfl.studies.sweep import parse_spec

HUGE_INT = "1" + "0" * 400  # 10**400: tomllib reads it as a Python int beyond float64

BASE = """
name = "bounds"
duration = 0.02
dt = 0.001
gains = "CG1"
[initial]
position = [0.0, 0.0, 1.0]
[reference]
x = "0"
y = "0"
z = "1"
yaw = "0"
[vehicle]
preset = "hummingbird"
"""


def _scenario(extra: str):
    return parse_scenario(loads_toml(BASE + extra, "<test>", "scenario"), "<test>")


def _refused(extra: str) -> str:
    with pytest.raises(ScenarioError) as info:
        _scenario(extra)
    msg = str(info.value)
    assert "\n" not in msg
    return msg


# ---- [vehicle.rotor], [vehicle.aero], [plant.rotor], [plant.aero]: one shared check --------------------


@pytest.mark.parametrize("holder", ["vehicle", "plant"])
@pytest.mark.parametrize("table, key", [("rotor", k) for k in ROTOR_KEYS] + [("aero", k) for k in AERO_KEYS])
@pytest.mark.parametrize("value", [HUGE_INT, "1e308", "-1e308", "1e-320", "nan", "inf", '"x"', "true"])
def test_every_effect_constant_is_bounded(holder, table, key, value):
    """Every numeric key of the four tables refuses a 10**400 integer (which float() overflows on),
    a number beyond MAX_MAGNITUDE, a subnormal, a non-finite or a non-number, naming holder.table.key."""
    plant = '[plant]\npreset = "hummingbird"\n' if holder == "plant" else ""
    msg = _refused(f"{plant}[{holder}.{table}]\n{key} = {value}\n")
    assert msg.startswith(f"{holder}.{table}.{key}: "), msg


def test_the_check_is_the_models_own():
    """RotorModel and AeroModel apply check_constant themselves (a Python caller gets the same bounds)."""
    base = PRESET_ROTORS["iris"]
    for kw in ({"tau_m": 10**400}, {"k_eta": 1e-320}, {"rotor_speed_max": 2e7}):
        with pytest.raises(VehicleError):
            RotorModel(**{**vars(base), **kw})
    with pytest.raises(VehicleError, match="k_flap"):
        AeroModel(k_flap=10**400)
    assert check_constant("k_d", 0) == 0.0 and check_constant("k_d", MIN_VALUE) == MIN_VALUE
    assert check_constant("k_d", -MAX_MAGNITUDE) == -MAX_MAGNITUDE


def test_a_subnormal_thrust_coefficient_is_refused():
    """k_eta = 1e-320 made rotors of 2e-314 N and k_m / k_eta overflow past the c check: refused now."""
    msg = _refused("[vehicle.rotor]\nk_eta = 1e-320\n")
    assert msg.startswith("vehicle.rotor.k_eta: 1e-320 is below MuJoCo's mjMINVAL"), msg


def test_derived_numbers_are_checked():
    """k_m / k_eta within the c bound, and a rotor that can make more than mjMINVAL of thrust."""
    msg = _refused("[vehicle.rotor]\nk_eta = 1e-15\nk_m = 1e7\n")
    assert msg.startswith("vehicle.rotor.k_m: k_m / k_eta = 1e+22 m"), msg
    msg = _refused("[vehicle.rotor]\nk_eta = 1e-14\nrotor_speed_max = 0.1\n")
    assert msg.startswith("vehicle.rotor.k_eta: the rotors make at most k_eta omega_max^2 = 1e-16 N"), msg


@pytest.mark.parametrize("latency", ["1.7976931348623157e308", "1e306", "1e4"])
def test_a_huge_latency_is_one_line(latency):
    """latency / dt overflowed to inf before round() (an OverflowError); now the 1e6-step bound first."""
    msg = _refused(f"[realism]\nlatency = {latency}\n")
    assert msg.startswith("realism.latency: ") and "more than 1e6 steps" in msg, msg


def test_plausible_constants_still_fly():
    """The bounds leave every preset's constants (the smallest: the Crazyflie's k_m = 7.6e-11) alone."""
    for name in PRESET_ROTORS:
        sc = parse_scenario(
            loads_toml(BASE.replace("hummingbird", name) + "[vehicle.aero]\n", "<t>", "scenario"), "<t>"
        )
        assert sc.vehicle.rotor == PRESET_ROTORS[name]
        assert sc.vehicle.params.c == pytest.approx(PRESET_ROTORS[name].yaw_factor, rel=1e-12)


# ---- sweeps and campaign envelopes: draws held to the scenario file's bounds ----------------------


def _spec(scenario: str, vary: str = "", realism: str = "", n: int = 4) -> dict:
    text = f'scenario = "{scenario}"\nn = {n}\nduration = 0.02\n{realism}\n[vary]\n{vary}\n'
    return loads_toml(text, "<spec>", "spec")


def _spec_refused(*args, **kw) -> str:
    with pytest.raises(ScenarioError) as info:
        parse_spec(_spec(*args, **kw))
    msg = str(info.value)
    assert "\n" not in msg
    return msg


def test_a_huge_rotor_speed_draw_is_refused_by_its_support():
    """uniform = [1e200, 1e300] overflowed k_eta omega_max^2; its support is checked when the spec is read."""
    msg = _spec_refused("crazyflie-motors", '"plant.rotor.rotor_speed_max" = { uniform = [1e200, 1e300] }')
    assert msg.startswith("vary.plant.rotor.rotor_speed_max: uniform = [1e+200, 1e+300] reaches 1e+300"), msg
    assert f"[{-MAX_MAGNITUDE:g}, {MAX_MAGNITUDE:g}]" in msg


def test_a_normal_draw_is_checked_per_sample():
    """A normal distribution has no support to check: its samples are, by the rotor model's sign check."""
    msg = _spec_refused("crazyflie-motors", '"plant.rotor.rotor_speed_max" = { normal = [1e6, 1e7] }')
    assert msg.startswith("vary.plant.rotor.rotor_speed_max: sample "), msg
    assert "plant.rotor.rotor_speed_max: must be positive" in msg


def test_an_envelope_draw_is_refused_as_a_sweep_draw():
    from quadfl.verify.campaign import parse_campaign

    base = Path(__file__).resolve().parents[1] / "src" / "quadfl" / "verify" / "campaigns"
    data = loads_toml(
        'scenarios = ["scenarios/hummingbird-aero-hover.toml"]\n'
        '[envelope]\n"plant.rotor.rotor_speed_max" = { uniform = [1e200, 1e300] }\n'
        '[[requirement]]\nname = "hold"\nformula = "always (e_p <= 50 cm)"\n'
        '[search]\nmethod = "random"\nbudget = 4\n',
        "<campaign>",
        "campaign",
    )
    with pytest.raises(ScenarioError) as info:
        parse_campaign(data, base)
    assert str(info.value).startswith("envelope.plant.rotor.rotor_speed_max: uniform = [1e+200, 1e+300] reaches")


def test_latency_draws_have_the_scenario_files_bound():
    """[realism] latency refuses more than 1e6 steps; a draw of 1e6 s ran: refused now, by support and per sample."""
    msg = _spec_refused("sim1", '"realism.latency" = { list = [0.0, 1e6] }')
    assert msg.startswith("vary.realism.latency: list = [0.0, 1000000.0] reaches 1000000.0"), msg
    msg = _spec_refused("sim1", '"realism.latency" = { normal = [2000.0, 1.0] }')
    assert msg.startswith("vary.realism.latency: value 2000."), msg
    lo, hi, _ = parameter_bounds("realism.latency", 0.001)
    assert (lo, hi) == (0.0, MAX_LATENCY_STEPS * 0.001)
    assert parse_spec(_spec("sim1", '"realism.latency" = { uniform = [0.0, 0.01] }')).n == 4
    with pytest.raises(ScenarioError, match=r"^realism.latency: value 2000.0 \(simulation 1\)"):
        check_overrides({"realism.latency": [0.0, 2000.0]}, 2, dt=0.001)


def test_plant_c_on_a_rotor_vehicle_is_refused():
    """c is k_m / k_eta on a rotor vehicle: a [plant] c that disagrees is refused, and so is a draw of it."""
    msg = _spec_refused("crazyflie-motors", '"plant.c" = { uniform = [0.01, 0.02] }')
    assert msg.startswith("vary.plant.c: the plant vehicle 'crazyflie' has a rotor model"), msg
    assert "plant.rotor.k_m" in msg
    assert "k_m / k_eta" in _refused('[plant]\npreset = "hummingbird"\nc = 0.5\n[plant.rotor]\n')


def test_a_specs_wind_and_ground_effect_are_checked_with_the_vehicle():
    """The same tables that run in a scenario file run in a spec: wind without drag on an aero vehicle,
    a ground effect with the preset's rotor radius; and the vehicle's rotor limits stay the default."""
    wind = "[realism.wind]\nvelocity = [2.0, 0.0, 0.0]\n"
    spec = parse_spec(_spec("hummingbird-aero-circle", realism=wind))
    assert spec.scenario.realism.wind_velocity == (2.0, 0.0, 0.0) and spec.scenario.realism.drag == 0.0
    assert spec.scenario.realism.rotor_limits == spec.scenario.plant_vehicle.params.rotor_limits
    ground = "[realism.ground_effect]\nfloor_height = 0.0\n"
    spec = parse_spec(_spec("iris-ground-effect", realism=ground))
    assert spec.scenario.realism.ground_effect.rotor_radius == 0.127  # the iris preset's
    # and what a scenario file refuses, a spec refuses with the same line
    assert _spec_refused("sim1", realism=ground).startswith("realism.ground_effect.rotor_radius: missing key")
    assert _spec_refused("crazyflie-motors", realism="[realism]\nrotor_lag = 0.02\n").startswith(
        "realism.rotor_lag: the vehicle has a rotor model"
    )


# ---- logs: memory for drawing them, infinite positions -------------------------------------------------


def _log(n: int = 50) -> SimLog:
    t = np.arange(n) * 0.01
    arrays = {
        "t": t,
        "position": np.column_stack([np.cos(t), np.sin(t), 1.0 + 0 * t]),
        "velocity": np.zeros((n, 3)),
        "attitude": np.zeros((n, 3)),
        "attitude_rate": np.zeros((n, 3)),
        "thrust": np.full(n, 19.62),
        "thrust_rate": np.zeros(n),
        "torque": np.zeros((n, 3)),
        "rotor_forces": np.full((n, 4), 4.905),
        "ref_position": np.column_stack([np.cos(t), np.sin(t), 1.0 + 0 * t]),
        "ref_yaw": np.zeros(n),
    }
    return SimLog(arrays=arrays, metadata={"scenario": "hand-made", "dt": 0.01, "duration": float(t[-1])})


def test_a_log_too_large_to_draw_is_refused_before_it_is_read(tmp_path, monkeypatch, capsys):
    """The estimate is the headers' rows x columns x 8 B x LOG_WORK_FACTOR, against half the memory
    available: with 'available' just under twice that, the log is refused; just over, it is read."""
    import quadfl.log as log_module

    path = _log(1000).save(tmp_path / "log.npz")
    columns = 1 + 3 * 4 + 1 + 1 + 3 + 4 + 3 + 1 + 4 + 3  # LOG_ARRAYS and the attitude arrays
    need = 1000 * columns * 8 * LOG_WORK_FACTOR
    monkeypatch.setattr(log_module, "available_memory", lambda: int(2 * need * 0.98))
    with pytest.raises(LogError, match="too large for the memory here") as info:
        load_log(path)
    assert "\n" not in str(info.value)
    rc = cli.main(["render", str(path), "--video", str(tmp_path / "v.mp4")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("quadfl: error: "), err
    assert not (tmp_path / "v.mp4").exists()
    monkeypatch.setattr(log_module, "available_memory", lambda: int(2 * need * 1.1))
    assert load_log(path).n == 1000


def test_a_log_with_infinite_positions_is_plotted_without_them(tmp_path):
    """matplotlib refused an axis limit of inf (the linear prediction's log axis, whose error norm is
    inf): the finite part is drawn now, and each figure with a gap says so."""
    from quadfl.scenario.format import load_scenario
    from quadfl.sim.run.simulate import simulate
    from quadfl.viz.plots import GAP_NOTE, run_figures

    log = simulate(load_scenario("sim1").with_overrides(duration=0.05))
    log.arrays["position"][10, 1] = np.inf
    log.arrays["position"][20, 0] = 1e308
    written = run_figures(log, tmp_path, "inf")
    assert sorted(written) == ["linear", "path3d", "thrusts", "tracking"]
    for name in ("path3d", "tracking", "linear-prediction"):
        assert GAP_NOTE.split(":")[0] in (tmp_path / f"inf-{name}.svg").read_text(), name
    assert GAP_NOTE.split(":")[0] not in (tmp_path / "inf-thrusts.svg").read_text()  # its forces are finite
