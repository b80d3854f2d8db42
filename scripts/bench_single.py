"""Benchmark the compiled single run against bare MuJoCo, every baseline measured in this run (ratios).

* **plain**: ``simulate(sim1, "mujoco")`` (the paper's law, dt = 1 ms, RK4, the log recorded) against
  a Python loop of bare ``mujoco.mj_step`` on the paper's model with the same number of steps, and
  against ``mj_step(model, data, nstep)`` (MuJoCo's own loop, no Python between steps);
* **every effect**: the hummingbird with rotor speeds, aerodynamics, ground effect and wind with
  gusts (``scripts/bench_effects.py``'s closed-loop scenario), then with latency added, then with the
  EKF added, against ``mj_step(model, data, nstep)`` of the plain model (no effects, no callback),
  the strict baseline (the exit status says whether the run is within 1.2x of it), and against a
  Python loop of ``mj_step`` on that model;
  and the floors of that plant: ``mj_step(nstep)`` of the effects model with its compiled callback
  near hover, and the run's own plant replayed on its trajectory (its rotor-speed commands written to
  ``ctrl`` and ``mj_step`` called from a compiled loop: MuJoCo and the callback alone, no stages).

Where the time goes: "loop" is the compiled loop alone (:func:`quadfl.sim.run.drivers._chunks`,
timed inside the same ``simulate`` call); the rest of a ``simulate`` call is the Python around it
(building the plant, the tables, the log's arrays, quaternions and body rates).

Each figure is the best of ``--repeat`` interleaved timings (load from other processes hurts every
side alike) of this thread's CPU time (``--clock wall``: wall time); the median of the paired ratios
and the load average are printed too.

    python scripts/bench_single.py [--steps 20000] [--repeat 5] [--clock cpu|wall]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import mujoco
import numpy as np

from quadfl.scenario import load_scenario, parse_scenario
from quadfl.sim.run import drivers
from quadfl.sim.run.simulate import simulate


def _effects_scenario(duration: float, latency: bool = False, estimator: bool = False):
    """The hummingbird with every effect (rotor speeds, aerodynamics, ground effect, wind with gusts),
    the paper's law flying a circle from 0.3 m, dt = 1 ms; optionally 2 ms of latency and the EKF."""
    realism: dict = {"wind": {"velocity": [3.0, 1.0, 0.0], "gust_std": 0.5}, "ground_effect": {}}
    if latency:
        realism["latency"] = 0.002
    if estimator:
        realism.update({"imu": {}, "fix": {}, "estimator": {}})
    return parse_scenario(
        {
            "name": "bench-effects",
            "duration": duration,
            "dt": 0.001,
            "gains": "CG1",
            "engine": "mujoco",
            "initial": {"position": [1.0, 0.0, 0.3]},
            "reference": {"x": "cos(t)", "y": "sin(t)", "z": "0.3", "yaw": "0"},
            "vehicle": {"preset": "hummingbird", "aero": {}},
            "realism": realism,
        }
    )


def _models():
    """(paper's model, hummingbird plain, hummingbird with every effect), RK4 at 1 ms."""
    from quadfl.model.rotor import HUMMINGBIRD_AERO, HUMMINGBIRD_PARAMS, HUMMINGBIRD_ROTOR, GroundEffect
    from quadfl.model.template import load_model
    from quadfl.model.vehicle import Vehicle
    from quadfl.sim.plant import mujoco_effects as fx

    out = [load_model(0.001)]
    for effects in (False, True):
        spec = Vehicle(params=HUMMINGBIRD_PARAMS, kind="parameters", name="hummingbird").spec()
        if effects:
            ground = GroundEffect(rotor_radius=0.1, floor_height=0.0)
            fx.add_effects(spec, HUMMINGBIRD_PARAMS, HUMMINGBIRD_ROTOR, HUMMINGBIRD_AERO, ground, "quad")
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
        model = spec.compile()
        if effects:
            fx.finish_effects(model)
        out.append(model)
    return out


def _replay(sc):
    """A function that steps the plant of ``sc``'s compiled run on that run's trajectory: its
    rotor-speed commands sqrt(f / k_eta) (f the applied forces of the log) written to ``ctrl`` and
    MuJoCo's ``mj_step`` called from a compiled loop (the wind held at its mean): the plant's own cost."""
    from numba import njit

    from quadfl.model.rotor import commanded_rotor_speeds
    from quadfl.sim.engine.steps import compiled_plant_step
    from quadfl.sim.plant import build_plant, plant_effects
    from quadfl.sim.plant import mujoco_effects as fx

    log = simulate(sc, "mujoco")
    effects = plant_effects(sc)
    cmds = np.ascontiguousarray(np.sqrt(log.arrays["applied_forces"] / effects.rotor.k_eta))
    plant = build_plant(sc, "mujoco", sc.plant_vehicle.params, True, 0.0, effects)
    step = compiled_plant_step()

    @njit
    def loop(fn, m, d, ctrl, cmds):
        for k in range(cmds.shape[0] - 1):
            for i in range(4):
                ctrl[i] = cmds[k, i]
            step(fn, m, d)

    def go():
        hover = commanded_rotor_speeds(effects.rotor, sc.plant_vehicle.params.hover_forces)
        plant.reset(sc.initial, hover)
        fx.set_wind(plant.data, sc.realism.wind_velocity)
        loop(drivers.mj_step_address(), plant.model._address, plant.data._address, plant.data.ctrl, cmds)

    return go


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument(
        "--clock",
        choices=("cpu", "wall"),
        default="cpu",
        help="cpu: this thread's CPU time (robust on a loaded machine, every figure runs on this thread); wall",
    )
    args = parser.parse_args(argv)
    clock = time.thread_time if args.clock == "cpu" else time.perf_counter
    steps = args.steps
    paper, plain, effects = _models()
    from quadfl.sim.plant import mujoco_effects as fx

    sim1 = load_scenario("sim1").with_overrides(duration=steps * 0.001)
    fx_sc = _effects_scenario(steps * 0.001)
    lat_sc = _effects_scenario(steps * 0.001, latency=True)
    ekf_sc = _effects_scenario(steps * 0.001, latency=True, estimator=True)

    def c_loop(model, start):
        def run():
            data = mujoco.MjData(model)
            start(model, data)
            mujoco.mj_step(model, data, steps)

        return run

    def hover_paper(model, data):
        mujoco.mj_resetDataKeyframe(model, data, 0)
        data.ctrl[:] = sim1.vehicle.params.hover_thrust / 4

    def hover_bird(model, data):
        mujoco.mj_resetDataKeyframe(model, data, model.key("hover").id)
        data.qpos[2] = 0.3
        data.qvel[:] = [0.5, -0.3, 0.1, 0.2, -0.1, 0.3]
        if model.nuserdata:
            fx.set_wind(data, [3.0, 1.0, 0.0])

    def py_loop(model=paper, start=hover_paper):
        data = mujoco.MjData(model)
        start(model, data)
        step = mujoco.mj_step
        for _ in range(steps):
            step(model, data)

    loops: dict[str, list[float]] = {}

    def run(sc):
        def go():
            log = simulate(sc, "mujoco")
            assert log.metadata["status"] == "completed", log.metadata["message"]

        return go

    chunks = drivers._chunks
    spent = [0.0]

    def timed_chunks(*a, **kw):  # the compiled loop's share of a simulate call
        t0 = clock()
        try:
            return chunks(*a, **kw)
        finally:
            spent[0] += clock() - t0

    drivers._chunks = timed_chunks
    replay = _replay(fx_sc)

    runs = {
        "bare py": py_loop,
        "bare C": c_loop(paper, hover_paper),
        "plain": run(sim1),
        "bird bare py": lambda: py_loop(plain, hover_bird),
        "bird bare C": c_loop(plain, hover_bird),
        "bird callback": c_loop(effects, hover_bird),
        "bird replay": replay,
        "effects": run(fx_sc),
        "effects+latency": run(lat_sc),
        "effects+latency+ekf": run(ekf_sc),
    }
    for fn in runs.values():  # load (or build) the kernels and the callback first
        fn()
    times: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(args.repeat):
        for k, fn in runs.items():
            spent[0] = 0.0
            t0 = clock()
            fn()
            times[k].append((clock() - t0) / steps)
            if spent[0]:
                loops.setdefault(k + " loop", []).append(spent[0] / steps)
    times.update(loops)
    best = {k: min(v) for k, v in times.items()}

    def line(key: str, base: str, label: str, target: float | None = None) -> None:
        paired = float(np.median(np.divide(times[key], times[base])))
        aim = "" if target is None else f" (target <= {target})"
        print(
            f"  {label:<44} {best[key] * 1e6:7.2f} us/step  {best[key] / best[base]:5.2f}x {base}"
            f"  [median paired {paired:4.2f}x]{aim}"
        )

    print(f"mujoco {mujoco.__version__}, numpy {np.__version__}, python {sys.version.split()[0]}")
    print(
        f"best of {args.repeat} ({args.clock} time), {steps} steps, dt = 1 ms, RK4; "
        f"load average before/after: {LOAD0} / {_load()}"
    )
    print("paper's vehicle (sim1):")
    line("bare py", "bare py", "bare mj_step, Python loop")
    line("bare C", "bare py", "bare mj_step(nstep), MuJoCo's loop")
    line("plain", "bare py", "simulate(sim1) compiled, plain", 1.13)
    line("plain", "bare C", "simulate(sim1) compiled, plain")
    line("plain loop", "bare C", "  its compiled loop alone")
    print("hummingbird, every effect (rotor speeds, aero, ground effect, wind + gusts):")
    line("bird bare C", "bird bare C", "bare mj_step(nstep) of the plain model")
    line("bird bare py", "bird bare C", "bare mj_step of the plain model, Python loop")
    line("bird callback", "bird bare C", "mj_step(nstep), effects model + callback")
    line("bird replay", "bird bare C", "the run's plant replayed on its trajectory")
    line("effects", "bird bare C", "simulate compiled, every effect", 1.2)
    line("effects loop", "bird bare C", "  its compiled loop alone")
    line("effects", "bird bare py", "simulate compiled, every effect")
    around = [(a - b) * steps * 1e3 for a, b in zip(times["effects"], times["effects loop"])]
    print(f"  {'  the Python around its loop':<44} {min(around):7.2f} ms a run (best; median {np.median(around):.2f})")
    line("effects+latency", "bird bare C", "simulate, every effect + 2 ms latency", 1.2)
    line("effects+latency+ekf", "bird bare C", "simulate, every effect + latency + EKF")
    ok = best["effects"] / best["bird bare C"] <= 1.2 and math.isfinite(best["plain"])
    return 0 if ok else 1


def _load() -> str:
    with open("/proc/loadavg") as f:
        return " ".join(f.read().split()[:3])


LOAD0 = _load() if os.path.exists("/proc/loadavg") else "?"

if __name__ == "__main__":
    sys.exit(main())
