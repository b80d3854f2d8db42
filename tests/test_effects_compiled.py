"""The plant effects on the compiled analytic plant: rotor speeds, RotorPy's aerodynamics and ground effect in
the engine's RK4 loop (quadfl.sim.engine.plant.effects_derivative), against the Python loop
(quadfl.sim.plant.AnalyticPlant with effects in quadfl.sim.run.loop.run_held) and against the compiled MuJoCo plant.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import quadfl.sim.run.effects
import quadfl.sim.run.loop
from conftest import run_without_jit
from quadfl.scenario.format import parse_scenario
from quadfl.sim.run.effects import compiled_effects
from quadfl.sim.run.simulate import simulate

# Every effect: RotorPy's hummingbird aerodynamics with flapping on, a minimum rotor speed that the
# command reaches (saturation of the speed range); the second vehicle adds a COM offset and
# products of inertia (the hubs from the COM, the full-tensor Euler equation).
HUMMINGBIRD = {"preset": "hummingbird", "aero": {"k_flap": 2e-6}, "rotor": {"rotor_speed_min": 420.0}}
OFFSET = {
    "preset": "hummingbird",
    "aero": {"k_flap": 2e-6},
    "com": [0.004, -0.003, 0.01],
    "inertia": [[3.65e-3, 1e-4, -5e-5], [1e-4, 3.68e-3, 2e-5], [-5e-5, 2e-5, 7.03e-3]],
}


def _data(vehicle: dict, engine: str = "analytic", dt: float = 0.002, **realism) -> dict:
    """1 s from 0.15 m above the floor (ground effect), moving, tilted and turning, in wind with gusts
    and the lumped drag, measurement noise and rotor limits that bind (hover is 1.23 N a rotor)."""
    r = {
        "wind": {"velocity": [1.5, -0.5, 0.2], "gust_std": 0.5, "gust_time": 0.3, "drag": 0.02},
        "ground_effect": {},
        "noise": {"position": 0.001, "attitude_rate": 0.01},
        "rotor_limits": [0.0, 1.3],
        "seed": 4,
    }
    r.update(realism)
    data = {
        "name": "effects-compiled",
        "duration": 1.0,
        "dt": dt,
        "gains": "CG1",
        "engine": engine,
        "initial": {"position": [0.0, 0.0, 0.15], "velocity": [0.3, -0.2, 0.1], "attitude": [0.05, -0.04, 0.1]},
        "reference": {"x": "0.5*sin(t)", "y": "0.5 - 0.5*cos(t)", "z": "0.2 + 0.2*t", "yaw": "0.3*t"},
        "vehicle": vehicle,
        "realism": r,
    }
    return data


def _scenario(vehicle: dict, engine: str = "analytic", dt: float = 0.002, **realism):
    return parse_scenario(_data(vehicle, engine, dt, **realism))


def _no_python_loop(*args, **kwargs):
    raise AssertionError("run_held (the Python loop) ran where the compiled engine should")


@pytest.mark.parametrize("vehicle", [HUMMINGBIRD, OFFSET], ids=["hummingbird", "com-offset-full-inertia"])
def test_the_compiled_analytic_effects_equal_the_python_loop_to_rounding(vehicle, monkeypatch):
    sc = _scenario(vehicle)
    assert compiled_effects(sc, "analytic")
    with monkeypatch.context() as m:
        m.setattr(quadfl.sim.run.loop, "run_held", _no_python_loop)
        fast = simulate(sc)
    monkeypatch.setattr(quadfl.sim.run.effects, "compiled_effects", lambda sc, engine: False)
    slow = simulate(sc)
    assert fast.metadata["status"] == slow.metadata["status"] == "completed"
    assert sorted(fast.arrays) == sorted(slow.arrays)
    assert "rotor_speeds" in fast.arrays
    sat = fast.arrays["saturated"]
    assert np.array_equal(sat, slow.arrays["saturated"]) and 10 < sat.sum() < len(sat)  # the limits bind
    # Both evaluate the same formulas in the same order, but numpy's sin/cos, matmul and cross in
    # effects_wrench may round differently from the kernel's scalar libm arithmetic (SIMD or FMA
    # builds): a few ulp per stage. The loop is stable, so such errors add up at most linearly:
    # 500 steps x 4 stages x ~1e-16 of each quantity's scale, ~1e-13 (measured here: <= 2e-16 m,
    # 5 of 16 arrays bit-identical, all 16 for a start at rest). 1e-9 of the scale leaves room for
    # other platforms, while a modelling slip shows far above it (tau_m off by 0.1 %: 3e-6 m;
    # k_h by 1 %: 9e-5 m; hubs from the body origin instead of the COM: 0.3 m).
    for name, a in slow.arrays.items():
        b = fast.arrays[name]
        if a.dtype == bool:
            continue
        scale = max(1.0, float(np.abs(a).max()))
        np.testing.assert_allclose(b, a, rtol=0.0, atol=1e-9 * scale, err_msg=name)


def test_the_compiled_analytic_and_mujoco_plants_agree_to_rk4_order_with_every_effect():
    # Both plants are RK4 of the same held inputs with the wrench in every stage (MuJoCo on the free
    # joint, the analytic one on Euler angles): their gap is truncation, C dt^4, which falls ~16x per
    # halving of dt (measured: 1.8e-9 m at 4 ms, 9.7e-11 m at 2 ms). Rounding (~1e-13) is far below.
    gaps = {}
    for dt in (0.004, 0.002):
        logs = {engine: simulate(_scenario(OFFSET, engine, dt)) for engine in ("analytic", "mujoco")}
        for log in logs.values():
            assert log.metadata["status"] == "completed"
        an, mj = logs["analytic"].arrays, logs["mujoco"].arrays
        gaps[dt] = float(np.abs(an["position"] - mj["position"]).max())
        # omega ~ 500 rad/s, tau_m = 5 ms: the speeds' gap is the position gap's, over tau_m and a length
        assert np.abs(an["rotor_speeds"] - mj["rotor_speeds"]).max() < 1e3 * gaps[dt] + 1e-9
    assert gaps[0.004] < 1e-8 and gaps[0.002] < 1e-9, gaps
    assert gaps[0.004] / gaps[0.002] > 10.0, gaps  # fourth order: 16; second order would give 4


def test_latency_and_an_estimator_run_compiled_and_no_effects_keep_the_config():
    from quadfl.control.gains import CG1
    from quadfl.model.params import PAPER_PARAMS
    from quadfl.sim import engine as E

    # latency runs compiled (the kernels' ring buffer), and so does an estimator (its kernels)
    assert compiled_effects(_scenario(HUMMINGBIRD, latency=0.004), "analytic")
    assert compiled_effects(_scenario(HUMMINGBIRD, latency=0.004), "mujoco")
    sensors = {"imu": {}, "fix": {}, "estimator": {"kind": "ekf"}}
    assert compiled_effects(_scenario(HUMMINGBIRD, **sensors), "analytic")
    assert compiled_effects(_scenario(HUMMINGBIRD, **sensors), "mujoco")
    # a run without effects has a zero effects block (the kernels then never read it)
    cfg = E.make_config(
        dt=0.001,
        every=1,
        law=E.K.LAW_PAPER,
        params=PAPER_PARAMS,
        gains=CG1,
        plant_vehicle=E.vehicle_vector(PAPER_PARAMS),
    )
    assert cfg[E.K.C_SPEED] == 0.0 and not cfg[E.K.C_SPEED : E.K.CFG_SIZE].any()


NO_JIT = r"""
import json, sys
import numpy as np
from quadfl.scenario.format import parse_scenario
from quadfl.sim.run.simulate import simulate
log = simulate(parse_scenario(json.loads(sys.argv[2])))
np.savez(sys.argv[1], **log.arrays)
"""


def test_the_effects_kernels_run_as_plain_python_give_the_same_run(tmp_path):
    """NUMBA_DISABLE_JIT=1: the new kernels are the Python they are written in, to the last bit."""
    data = _data(OFFSET)
    data["duration"] = 0.1
    out = tmp_path / "nojit.npz"
    run_without_jit(NO_JIT, str(out), json.dumps(data))
    log = simulate(parse_scenario(data))
    assert "rotor_speeds" in log.arrays
    with np.load(out) as npz:
        assert sorted(npz.files) == sorted(log.arrays)
        for name, arr in log.arrays.items():
            np.testing.assert_array_equal(arr, npz[name], err_msg=name)


@pytest.mark.parametrize("engine", ["analytic", "mujoco"])
@pytest.mark.parametrize("kind", ["ekf", "complementary"])
def test_an_estimator_flies_compiled_as_the_python_loop_flies_it(engine, kind, monkeypatch):
    # Every effect and the estimator on its IMU (biases, walks) and fixes: the compiled loop
    # (quadfl.sim.engine.estimator) against run_held's StateEstimator. Their filters differ by a few
    # ulp a step (tests/test_estimation.py), and the closed loop carries that through the law and the
    # plant over the run: measured 7e-16 m over 1 s on both engines; 1e-12 leaves that growth a factor
    # 1000, far below a misplaced sample or a wrong step (1e-5 and more).
    sensors = {
        "imu": {"rate": 250.0, "gyro_noise": 0.003, "accel_noise": 0.05, "gyro_bias_walk": 1e-3,
                "accel_bias_walk": 1e-2, "gyro_bias_std": 0.01, "accel_bias_std": 0.05},
        "fix": {"rate": 100.0, "position_noise": 0.005, "attitude_noise": 0.01},
        "estimator": {"kind": kind},
    }  # fmt: skip
    sc = _scenario(HUMMINGBIRD, engine, **sensors)
    with monkeypatch.context() as m:
        m.setattr(quadfl.sim.run.loop, "run_held", _no_python_loop)
        compiled = simulate(sc).arrays
    m = monkeypatch
    m.setattr(quadfl.sim.run.effects, "compiled_effects", lambda *a: False)
    python = simulate(sc).arrays
    assert sorted(compiled) == sorted(python)
    for name in ("position", "velocity", "attitude", "rotor_speeds", "estimate_position", "estimate_velocity",
                 "estimate_attitude", "estimate_attitude_rate"):  # fmt: skip
        scale = max(1.0, float(np.max(np.abs(python[name]))))
        assert np.max(np.abs(compiled[name] - python[name])) < 1e-12 * scale, name
