"""the plant beyond the controller's model -- tables, both plants, latency, sweeps.

The MuJoCo plant with rotor speeds and aerodynamics (quadfl.sim.plant.mujoco_effects' compiled passive
callback) and the analytic one (quadfl.sim.plant.AnalyticPlant with effects) are cross-validated here;
RotorPy's Multirotor is the external oracle in tests/test_rotorpy_oracle.py.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from quadfl.errors import ScenarioError
from quadfl.model.kinematics import wrap_angle
from quadfl.model.rotor import HUMMINGBIRD_AERO, HUMMINGBIRD_ROTOR, GroundEffect
from quadfl.model.state import QuadState
from quadfl.model.vehicle import parse_vehicle
from quadfl.scenario.format import parse_scenario
from quadfl.sim.plant import AnalyticPlant, PlantEffects, make_mujoco_plant
from quadfl.sim.run.simulate import simulate


def _at(position) -> QuadState:
    z = np.zeros(3)
    return QuadState(np.asarray(position, float), z, z, z)


def _scenario(vehicle=None, realism=None, **top):
    data = {
        "name": "effects",
        "duration": 1.0,
        "dt": 0.002,
        "gains": "CG1",
        "engine": "analytic",
        "initial": {"position": [0.0, 0.0, 1.0]},
        "reference": {"x": "0.5*sin(t)", "y": "0.5 - 0.5*cos(t)", "z": "1 + 0.2*t", "yaw": "0.3*t"},
        "vehicle": vehicle if vehicle is not None else {"preset": "hummingbird", "aero": {}},
        "realism": realism or {},
    }
    data.update(top)
    return parse_scenario(data)


# ---- tables ---------------------------------------------------------------------------------------


def test_an_empty_table_takes_the_presets_constants():
    v = parse_vehicle({"preset": "hummingbird", "aero": {}})
    assert v.rotor == HUMMINGBIRD_ROTOR and v.aero == HUMMINGBIRD_AERO
    # c = k_m / k_eta has one home: the vehicle's yaw coefficient is the rotor's
    assert v.params.c == HUMMINGBIRD_ROTOR.k_m / HUMMINGBIRD_ROTOR.k_eta
    cf = parse_vehicle({"preset": "crazyflie", "rotor": {"tau_m": 0.03}})
    assert cf.rotor is not None and cf.rotor.tau_m == 0.03 and cf.aero is None
    # the preset's rotor limits are its rotors' thrust range k_eta (omega_min, omega_max)^2
    for name in ("crazyflie", "iris", "hummingbird"):
        v = parse_vehicle({"preset": name, "rotor": {}})
        assert v.rotor is not None
        lo, hi = v.rotor.thrust_limits
        assert np.allclose(np.asarray(v.params.rotor_limits, float).reshape(-1, 2)[0], [lo, hi], rtol=1e-12)
    # the plain preset is untouched (no effects: the earlier path, bit for bit)
    assert parse_vehicle({"preset": "hummingbird"}).rotor is None


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"preset": "paper", "rotor": {}}, r"vehicle\.rotor\.k_eta: missing key \(the paper gives no rotor model"),
        ({"preset": "paper", "aero": {}}, r"vehicle\.aero: the aerodynamics need rotor speeds"),
        (
            {"preset": "hummingbird", "rotor": {"k_et": 1e-6}},
            r"vehicle\.rotor\.k_et: unknown key; did you mean 'k_eta'",
        ),
        ({"preset": "hummingbird", "rotor": {"tau_m": 0}}, r"vehicle\.rotor\.tau_m: must be positive"),
        ({"preset": "hummingbird", "aero": {"k_d": -1}}, r"vehicle\.aero\.k_d: must be >= 0"),
        ({"preset": "hummingbird", "aero": {"k_d": "x"}}, r"vehicle\.aero\.k_d: expected a finite number"),
        ({"preset": "hummingbird", "c": 0.1, "rotor": {}}, r"vehicle\.rotor\.k_m: k_m / k_eta = 0\.0244"),
        (
            {"preset": "hummingbird", "rotor": {"rotor_speed_min": 2000.0}},
            r"vehicle\.rotor\.rotor_speed_max: must exceed rotor_speed_min",
        ),
    ],
)
def test_bad_tables_are_one_line_naming_the_key(table, message):
    with pytest.raises(ScenarioError, match=message) as err:
        parse_vehicle(table)
    assert "\n" not in str(err.value)


def test_realism_tables_are_checked():
    with pytest.raises(ScenarioError, match=r"realism\.latency: 0\.003 s is not a whole number of steps"):
        _scenario(realism={"latency": 0.003})
    with pytest.raises(ScenarioError, match=r"realism\.ground_effect: the ground effect scales"):
        _scenario(vehicle={"preset": "iris"}, realism={"ground_effect": {}})
    with pytest.raises(ScenarioError, match=r"realism\.ground_effect\.rotor_radius: missing key"):
        _scenario(vehicle={"preset": "paper", "rotor": dict(vars(HUMMINGBIRD_ROTOR))}, realism={"ground_effect": {}})
    with pytest.raises(ScenarioError, match=r"realism\.latency_periods: give latency \[s\] or latency_periods"):
        _scenario(realism={"latency": 0.004, "latency_periods": 2})
    # found by scripts/fuzz_cli.py --family effects: a rate whose period underflows was a ZeroDivisionError
    with pytest.raises(ScenarioError, match=r"realism\.imu\.rate: 4\.94066e-324 Hz samples less than once"):
        _scenario(realism={"imu": {"rate": 5e-324}, "fix": {}, "estimator": {"kind": "ekf"}})
    # and a 1e308 bias walk became inf, then a math domain error inside the filter
    with pytest.raises(ScenarioError, match=r"realism\.imu\.gyro_bias_walk: 1\.79769e\+308 is beyond the 1e\+06"):
        _scenario(realism={"imu": {"gyro_bias_walk": 1.7976931348623157e308}, "fix": {}, "estimator": {}})
    sc = _scenario(realism={"latency_periods": 3, "control_dt": 0.004, "ground_effect": {"floor_height": 0.5}})
    assert sc.realism.latency == pytest.approx(0.012) and sc.realism.latency_steps(sc.dt) == 6
    assert sc.realism.ground_effect == GroundEffect(rotor_radius=0.1016, floor_height=0.5)
    # wind reaches an aerodynamic vehicle through the air velocity: no lumped drag needed
    assert _scenario(realism={"wind": {"velocity": [2.0, 0.0, 0.0]}}).realism.drag == 0.0
    with pytest.raises(ScenarioError, match=r"realism\.wind\.drag: wind acts through drag"):
        _scenario(vehicle={"preset": "hummingbird"}, realism={"wind": {"velocity": [2.0, 0.0, 0.0]}})


# ---- the analytic plant --------------------------------------------------------------------------


def test_rotor_speeds_follow_the_first_order_motor_inside_rk4():
    # Held omega_cmd from omega_0: the motor ODE is linear, so RK4 multiplies omega - omega_cmd by exactly
    # R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24 per step, z = -h / tau_m (the motor integrated in the same RK4
    # as the body; a motor held over the step would give 1 + z). R(z)^n matches to rounding, and
    # differs from the exact exp(-t / tau_m) by n z^5 / 120 relative (5.4e-5 rad/s here).
    params = parse_vehicle({"preset": "hummingbird"}).params
    plant = AnalyticPlant(0.001, params, effects=PlantEffects(HUMMINGBIRD_ROTOR))
    w0 = np.array([400.0, 420.0, 440.0, 460.0])
    plant.reset(_at([0.0, 0.0, 5.0]), w0)
    w_cmd = np.array([500.0, 480.0, 460.0, 440.0])
    for _ in range(25):
        plant.step(HUMMINGBIRD_ROTOR.k_eta * w_cmd**2)
    z = -0.001 / HUMMINGBIRD_ROTOR.tau_m
    rk4 = w_cmd + (w0 - w_cmd) * (1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24) ** 25
    assert np.abs(plant.rotor_speeds - rk4).max() < 1e-12 * 500
    exact = w_cmd + (w0 - w_cmd) * math.exp(-0.025 / HUMMINGBIRD_ROTOR.tau_m)
    assert np.abs(plant.rotor_speeds - exact).max() < 100 * 25 * abs(z) ** 5 / 120 * 1.1


def test_ground_effect_lifts_a_rotor_held_at_hover_speed_near_the_floor():
    # At the hover speeds out of ground effect, the gain 1 / (1 - (R / 4z)^2) > 1 accelerates it upwards
    # by g (gain - 1) at t = 0: checked against one RK4 step's velocity change (error O(h^2) here).
    vehicle = parse_vehicle({"preset": "hummingbird", "rotor": {}})
    p = vehicle.params
    ground = GroundEffect(rotor_radius=0.1016)
    plant = AnalyticPlant(1e-4, p, effects=PlantEffects(vehicle.rotor, None, ground))
    w = np.sqrt(p.hover_forces / vehicle.rotor.k_eta)
    z = 0.1
    plant.reset(_at([0.0, 0.0, z]), w)
    plant.step(vehicle.rotor.k_eta * w**2)
    gain = 1.0 / (1.0 - (0.1016 / (4 * z)) ** 2)
    assert plant.x[5] / 1e-4 == pytest.approx(p.g * (gain - 1.0), rel=1e-3)


# ---- latency ---------------------------------------------------------------------------------------


class _Recording:
    """The paper's law, recording the state it is given."""

    def __init__(self, sc):
        from quadfl.control.paper import FeedbackLinearizationController

        self.inner = FeedbackLinearizationController(sc.gains, sc.vehicle.params)
        self.params = sc.vehicle.params
        self.seen: list[np.ndarray] = []

    def reset(self):
        self.inner.reset()
        self.seen = []

    def step(self, t, state, ref, dt):
        self.seen.append(state.as_vector().copy())
        return self.inner.step(t, state, ref, dt)


@pytest.mark.parametrize("engine", ["analytic", "mujoco"])
def test_latency_is_a_transport_delay_of_the_state_the_controller_reads(engine):
    sc = _scenario(vehicle={"preset": "paper"}, realism={"latency": 0.01, "control_dt": 0.004}, engine=engine)
    ctrl = _Recording(sc)
    log = simulate(sc, controller=ctrl)
    assert log.metadata["status"] == "completed"
    x = np.concatenate([log.arrays[k] for k in ("position", "velocity", "attitude", "attitude_rate")], axis=1)
    seen = np.array(ctrl.seen)
    d, every = 5, 2  # 10 ms and 4 ms in steps of 2 ms
    for j, row in enumerate(seen):
        k = j * every
        assert np.array_equal(row, x[max(k - d, 0)]), k


@pytest.mark.parametrize("vehicle", [{"preset": "paper"}, {"preset": "hummingbird", "aero": {}}])
def test_compiled_latency_equals_the_python_delay_line(vehicle, monkeypatch):
    # The kernels' ring buffer (engine.stages.delay_slot) against run_held's deque: MuJoCo bit for bit
    # (the same physics and law code); the analytic plant to rounding (the Python loop's RK4 is
    # numpy's, the kernel's scalar: a few ulp a stage, ~1e-13 over the run). Latency 5 steps with
    # control every 2: the delayed state is not a control-step multiple, and noise is on.
    import quadfl.sim.run.effects as EF

    realism = {"latency": 0.01, "control_dt": 0.004, "noise": {"position": 0.001}}
    if "aero" in vehicle:
        realism["wind"] = {"velocity": [1.0, 0.5, 0.0], "gust_std": 0.3}
    for engine in ("mujoco", "analytic"):
        sc = _scenario(vehicle=vehicle, realism=realism, engine=engine)
        compiled = simulate(sc)
        with monkeypatch.context() as m:
            m.setattr(EF, "compiled_effects", lambda s, e: False)
            python = simulate(sc)
        assert compiled.metadata["status"] == python.metadata["status"] == "completed"
        for name, arr in compiled.arrays.items():
            if engine == "mujoco":
                assert np.array_equal(arr, python.arrays[name]), name
            else:
                np.testing.assert_allclose(arr, python.arrays[name], rtol=0, atol=1e-9 * max(1.0, np.abs(arr).max()))


def test_delay_margin_of_the_linearised_loop_brackets_the_measured_one():
    # Predicted by python-control (scripts/delay_margin.py): CG1's translational loop of (15),
    # L(s) = (K4 s^3 + K3 s^2 + K2 s + K1) / s^4, has PM = 62.85 deg at 8.70 rad/s: 126 ms.
    # Measured (that script, dt = 1 ms): 128.5 ms. 15 % either side must be stable / unstable.
    import control

    from quadfl.control.gains import CG1

    K = np.asarray(CG1.K, float)
    _, pm, _, wc = control.margin(control.tf(K[::-1, 0].tolist(), [1, 0, 0, 0, 0]))
    margin = math.radians(pm) / wc
    assert margin == pytest.approx(0.126, abs=5e-4)

    def late_over_early(latency):
        sc = parse_scenario(
            {
                "name": "hover",
                "duration": 8.0,
                "dt": 0.002,
                "gains": "CG1",
                "engine": "analytic",
                "initial": {"position": [0.1, -0.05, 1.05]},
                "reference": {"x": "0", "y": "0", "z": "1", "yaw": "0"},
                "realism": {"latency": latency},
            }
        )
        log = simulate(sc, max_position_error=50.0)
        if log.metadata["status"] != "completed":
            return math.inf
        e = np.linalg.norm(log.arrays["position"] - log.arrays["ref_position"], axis=1)
        q = len(e) // 4
        return e[-q:].max() / e[q : 2 * q].max()

    assert late_over_early(round(0.85 * margin / 0.002) * 0.002) < 1.0
    assert late_over_early(round(1.15 * margin / 0.002) * 0.002) > 1.0


# ---- both plants ----------------------------------------------------------------------------------


def _every_effect():
    aero = replace(HUMMINGBIRD_AERO, k_flap=2e-6)  # flapping on too (RotorPy's hummingbird has it off)
    return PlantEffects(HUMMINGBIRD_ROTOR, aero, GroundEffect(rotor_radius=0.1016, floor_height=0.0))


def _held_gap(dt: float, horizon: float = 0.6) -> float:
    """Max |p_MuJoCo - p_analytic| [m] under the same held speed commands, every effect on, in wind,
    starting 0.15 m above the floor (ground effect) tilted, moving and spinning."""
    from quadfl.sim.plant.mujoco_effects import effects_callback

    vehicle = parse_vehicle({"preset": "hummingbird", "aero": {}})
    effects = _every_effect()
    p = vehicle.params
    x0 = QuadState(
        np.array([0.1, -0.2, 0.15]), np.array([1.0, -0.5, 0.8]), np.array([0.1, -0.15, 0.3]), np.array([0.5, -0.4, 0.6])
    )
    rng = np.random.default_rng(5)
    w_hover = math.sqrt(p.mass * p.g / 4 / HUMMINGBIRD_ROTOR.k_eta)
    segments = w_hover * (1.0 + 0.01 * rng.normal(size=(6, 4)))
    wind = np.array([2.0, -1.0, 0.5])
    an = AnalyticPlant(dt, p, effects=effects)
    mj = make_mujoco_plant(dt, vehicle, p, effects=effects)
    w0 = np.full(4, w_hover)
    an.reset(x0, w0)
    mj.reset(x0, w0)
    an.set_wind(wind)
    mj.set_wind(wind)
    n = int(round(horizon / dt))
    gap = 0.0
    with effects_callback():
        for k in range(n):
            f = HUMMINGBIRD_ROTOR.k_eta * segments[k * len(segments) // n] ** 2
            an.step(f)
            mj.step(f)
            d = mj.measure().as_vector() - an.measure().as_vector()
            d[6:9] = wrap_angle(d[6:9])
            gap = max(gap, float(np.abs(d[:3]).max()), float(np.abs(mj.rotor_speeds - an.rotor_speeds).max()) * 1e-3)
    return gap


def test_mujoco_and_analytic_agree_to_integration_order_with_every_effect():
    # Both plants are RK4 with the wrench inside every stage: the gap is truncation, ~C dt^4, so it
    # falls ~16x per halving of dt. Holding the aerodynamics over a step would leave an O(dt) gap (2x).
    g1, g2 = _held_gap(0.004), _held_gap(0.002)
    assert g2 < 1e-7, (g1, g2)
    assert g1 / g2 > 10.0, (g1, g2)


def test_the_closed_loop_with_every_effect_converges_first_order_in_dt():
    # Held control (ZOH of the command over dt) converges O(dt) to the continuous closed loop: the
    # difference to a fine reference halves with dt; the engines agree far below that.
    realism = {"wind": {"velocity": [1.5, -0.5, 0.0]}, "ground_effect": {}}
    vehicle = {"preset": "hummingbird", "aero": {"k_flap": 2e-6}}
    runs = {}
    for engine in ("analytic", "mujoco"):
        for dt in (0.004, 0.002, 0.001):
            sc = _scenario(vehicle=vehicle, realism=realism, engine=engine, dt=dt, duration=0.8)
            sc = replace(sc, initial=replace(sc.initial, position=np.array([0.0, 0.0, 0.2])))
            log = simulate(sc)
            assert log.metadata["status"] == "completed"
            runs[engine, dt] = log.arrays["position"][:: int(round(0.004 / dt))]
    ref = runs["analytic", 0.001]
    e1 = np.abs(runs["analytic", 0.004] - ref).max()
    e2 = np.abs(runs["analytic", 0.002] - ref).max()
    # e(dt) - e(dt_ref) ~ C (dt - 1 ms): 3 ms vs 1 ms of error, a ratio of 3 for O(dt)
    assert 2.4 < e1 / e2 < 3.6, (e1, e2)
    for dt in (0.004, 0.002, 0.001):
        assert np.abs(runs["mujoco", dt] - runs["analytic", dt]).max() < 1e-3 * e2


# ---- sweeps ----------------------------------------------------------------------------------------


def test_a_batch_varying_effects_equals_its_single_runs():
    from quadfl.sim.run.batch import case, simulate_batch

    sc = _scenario(vehicle={"preset": "hummingbird", "aero": {}}, realism={"wind": {"velocity": [1.0, 0.0, 0.0]}})
    sc = replace(sc, duration=0.3)
    ov = {
        "plant.rotor.tau_m": np.array([0.005, 0.03]),
        "plant.aero.k_d": np.array([1e-4, 5e-4]),
        "realism.latency": np.array([0.0, 0.01]),
    }
    res = simulate_batch(sc, 2, ov, record="full")
    assert list(res.status) == ["completed", "completed"]
    for i in range(2):
        one, pp = case(sc, ov, i)
        assert one.plant_vehicle.rotor.tau_m == ov["plant.rotor.tau_m"][i]
        log = simulate(one, "mujoco", plant_params=pp)
        assert np.array_equal(res.arrays["position"][i], log.arrays["position"])
    # the two differ: the override reached the plant
    assert not np.array_equal(res.arrays["position"][0], res.arrays["position"][1])
    with pytest.raises(ScenarioError, match=r"realism\.latency: value -0\.01 \(simulation 1\) is negative"):
        simulate_batch(sc, 2, {"realism.latency": np.array([0.0, -0.01])})
    with pytest.raises(ScenarioError, match=r"plant\.rotor\.tau_m: the plant vehicle 'paper' has no rotor model"):
        from quadfl.sim.run.batch import check_plant_variation

        check_plant_variation(_scenario(vehicle={"preset": "paper"}).plant_vehicle, ["plant.rotor.tau_m"])


def test_unmodelled_drag_leaves_the_static_offset_eq_15_predicts():
    # The law feeds back the model's acceleration (eq. 10), which has no drag: at a steady speed V the
    # drag acceleration d makes the error dynamics (15) settle where K1 e = K3 e''_model = -K3 d, so the
    # vehicle trails by e = (K3 / K1) d. Rotor drag (H-force) at the 4 hover speeds omega_h plus frame
    # drag: d = (4 omega_h k_d V + c_Dx V^2) / m. The prediction ignores the tilt (d / g = 0.047 rad:
    # cos = 0.9989) and lift (k_h V^2 = 0.07 % of the weight): 0.5 % covers them; a wrong sign, a drag
    # held over the step or drag in the controller's model would miss it by far more.
    from quadfl.control.gains import CG1

    V = 1.0
    sc = parse_scenario(
        {
            "name": "line",
            "duration": 12.0,
            "dt": 0.005,
            "gains": "CG1",
            "engine": "mujoco",
            "initial": {"position": [0.0, 0.0, 1.0], "velocity": [V, 0.0, 0.0]},
            "reference": {"x": f"{V}*t", "y": "0", "z": "1", "yaw": "0"},
            "vehicle": {"preset": "hummingbird", "aero": {}},
        }
    )
    log = simulate(sc)
    p = sc.vehicle.params
    w_hover = math.sqrt(p.mass * p.g / 4 / HUMMINGBIRD_ROTOR.k_eta)
    d = (4 * w_hover * HUMMINGBIRD_AERO.k_d * V + HUMMINGBIRD_AERO.c_Dx * V * V) / p.mass
    K = np.asarray(CG1.K, float)
    predicted = -K[2, 0] / K[0, 0] * d
    measured = log.arrays["position"][-1, 0] - log.arrays["ref_position"][-1, 0]
    assert measured == pytest.approx(predicted, rel=5e-3), (measured, predicted)
    assert abs(predicted) > 0.4  # half a metre behind at 1 m/s: the effect is real, not rounding


def test_verify_searches_effect_parameters_and_its_counterexample_reproduces(tmp_path):
    # The built-in campaign hummingbird-aero varies wind, rotor drag (plant.aero.k_d) and motor lag
    # (plant.rotor.tau_m); its worst case is written as [plant.rotor] / [plant.aero] tables, and the
    # file, run as `quadfl run` runs it, gives the batch's robustness bit for bit.
    import json

    from quadfl.cli import main
    from quadfl.verify.stl import parse_requirement
    from quadfl.verify.verdict import reproduce

    rc = main(["verify", "hummingbird-aero", "--out", str(tmp_path), "--quiet"])
    assert rc == 1  # the hold fails: (K3 / K1) d beyond 50 cm in the windy corners
    verdict = json.loads((tmp_path / "verdict.json").read_text())
    found = [f for f in verdict["findings"] if f["controller"] == "paper"][0]
    assert set(found["worst_parameters"]) == {
        "plant.aero.k_d",
        "plant.rotor.tau_m",
        "realism.wind.velocity.x",
        "realism.wind.velocity.y",
    }
    path = tmp_path / found["counterexample"]
    text = path.read_text()
    assert "[plant.rotor]" in text and "[plant.aero]" in text
    rho, status = reproduce(path, parse_requirement(found["requirement"], found["formula"]))
    assert status == "completed"
    assert np.float64(rho).tobytes() == np.float64(found["robustness"]).tobytes()


def test_the_controller_reads_the_estimate_and_the_log_keeps_the_truth(tmp_path):
    # With [realism.estimator] the law flies on the EKF's estimate: the log's position is the truth,
    # estimate_position the filter's; they differ (sensor noise reaches the loop), but by about the
    # fix noise (5 mm) and far less than the 1 m course. Saved and loaded (.npz and CSV) they come back.
    from quadfl.log import load_log

    realism = {
        "imu": {"rate": 500.0, "gyro_noise": 0.003, "accel_noise": 0.05},
        "fix": {"rate": 100.0, "position_noise": 0.005, "attitude_noise": 0.01},
        "estimator": {"kind": "ekf"},
        "seed": 4,
    }
    sc = _scenario(vehicle={"preset": "hummingbird", "rotor": {}}, realism=realism, engine="mujoco", duration=2.0)
    log = simulate(sc)
    assert log.metadata["status"] == "completed"
    err = np.linalg.norm(log.arrays["estimate_position"] - log.arrays["position"], axis=1)
    assert 1e-4 < np.sqrt(np.mean(err**2)) < 0.01
    # the same run without the estimator tracks differently: the law read the estimate
    truth = simulate(_scenario(vehicle={"preset": "hummingbird", "rotor": {}}, engine="mujoco", duration=2.0))
    assert not np.array_equal(truth.arrays["position"], log.arrays["position"])
    path = log.save(tmp_path / "ekf.npz")
    back = load_log(path)
    for name in ("rotor_speeds", "estimate_position", "estimate_attitude_rate"):
        assert np.array_equal(back.arrays[name], log.arrays[name])
    header = log.save_csv(tmp_path / "ekf.csv").read_text().splitlines()[1]
    assert "estimate_position_x" in header and "rotor_speeds_4" in header


def test_rotor_speeds_without_the_compiled_callback_are_one_line(monkeypatch):
    # Where the struct offsets cannot be found (a MuJoCo whose layout changed), a MuJoCo plant with
    # rotor speeds is refused in one line, a single run as a batch (before any Batch is built):
    # no Python callback flies it 80-100x slower (and mujoco.batch accepts only C callbacks).
    from quadfl.sim.plant import mujoco_effects
    from quadfl.sim.run.batch import simulate_batch

    monkeypatch.setattr(mujoco_effects, "_compiled_callback", lambda: None)
    monkeypatch.setattr(mujoco_effects, "OFFSETS_ERROR", "offsets not found")
    sc = replace(_scenario(engine="mujoco"), duration=0.05)
    line = r"^vehicle\.rotor: rotor speeds need quadfl's compiled passive-force callback, .*\(offsets not found\)$"
    with pytest.raises(ScenarioError, match=line):
        simulate_batch(sc, 2)
    with pytest.raises(ScenarioError, match=line):
        simulate(sc)


def test_a_batch_whose_delay_lines_would_not_fit_is_refused_before_it_starts():
    # Each simulation keeps min(d, n) + 1 states of 34 floats for its latency: 4000 simulations of
    # 2e5 steps with a 150 s delay need 152 GiB, refused in one line before any Batch is built.
    from quadfl.scenario.format import load_scenario
    from quadfl.sim.run.batch import simulate_batch

    sc = replace(load_scenario("sim1"), duration=200.0)
    with pytest.raises(ScenarioError, match=r"realism\.latency: 150 s \(150000 steps\) .* 152 GiB of delay lines"):
        simulate_batch(sc, 4000, {"realism.latency": np.full(4000, 150.0)}, record="metrics")
