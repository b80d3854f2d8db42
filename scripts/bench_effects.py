"""Benchmark of the rotor-speed and aerodynamic plant on MuJoCo: the passive callback's cost.

Measured in the same run, interleaved, best of ``--repeat`` (so that load from other processes hurts
every side alike), on RotorPy's hummingbird with every effect on (rotor speeds as actuator filters,
aerodynamics, ground effect, wind) near hover:

* single: ``mujoco.mj_step(model, data, nstep)`` with the compiled callback against bare ``mj_step``
  of the plain model (no effects, no callback; hover forces held); also the effects model without
  the callback (the filter states alone) and with the Python callback;
* batch: ``mujoco.batch.Batch(model, N, nthread).step(nstep=...)`` with the compiled callback against
  bare ``Batch.step`` of the plain model.

Targets: compiled single <= 1.5x bare ``mj_step``, batch <= 1.3x bare ``Batch.step``, judged
on the best-of times; the median of the paired (same repetition) ratios is printed too, as a check on
a loaded machine. Exits with 1 when a target is missed.

    python scripts/bench_effects.py                      # about 20 s
    python scripts/bench_effects.py --nsim 1024 --threads 2 --repeat 7
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
from mujoco import batch

from quadfl.model.rotor import HUMMINGBIRD_AERO, HUMMINGBIRD_PARAMS, HUMMINGBIRD_ROTOR, GroundEffect
from quadfl.model.vehicle import Vehicle
from quadfl.sim.plant import mujoco_effects as fx

SINGLE_TARGET = 1.5
BATCH_TARGET = 1.3


def _models() -> tuple[mujoco.MjModel, mujoco.MjModel]:
    """(plain, effects): the hummingbird without and with every effect, RK4 at 1 ms."""
    out = []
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
    return out[0], out[1]


def _start(model: mujoco.MjModel, data: mujoco.MjData) -> None:
    """Hover (the 'hover' keyframe) 0.3 m above the floor, drifting and turning slowly, in a 3 m/s wind."""
    mujoco.mj_resetDataKeyframe(model, data, model.key("hover").id)
    data.qpos[2] = 0.3
    data.qvel[:] = [0.5, -0.3, 0.1, 0.2, -0.1, 0.3]
    if model.nuserdata:
        fx.set_wind(data, [3.0, 1.0, 0.0])


def _single(model: mujoco.MjModel, nstep: int) -> float:
    """Seconds per mj_step."""
    data = mujoco.MjData(model)
    _start(model, data)
    t = time.perf_counter()
    mujoco.mj_step(model, data, nstep)
    return (time.perf_counter() - t) / nstep


def _batch(model: mujoco.MjModel, nsim: int, threads: int, nstep: int, chunk: int) -> float:
    """Seconds per simulation-step of Batch.step(nstep=chunk)."""
    b = batch.Batch(model, nsim, nthread=threads)
    data = mujoco.MjData(model)
    _start(model, data)
    b.reset()
    b.qpos[:], b.qvel[:], b.ctrl[:] = data.qpos, data.qvel, data.ctrl
    if model.na:
        b.act[:] = data.act
        b.userdata[:] = data.userdata
    b.step(nstep=chunk)  # warm the threads
    t = time.perf_counter()
    for _ in range(nstep // chunk):
        b.step(nstep=chunk)
    return (time.perf_counter() - t) / (nsim * (nstep // chunk) * chunk)


def _closed_loop_scenario(duration: float):
    """The hummingbird with every effect on (rotor speeds, aerodynamics, ground effect, wind with
    gusts), the paper's law flying a circle from 0.3 m, dt = 1 ms: what ``quadfl run`` runs compiled
    (``scripts/bench_single.py``'s scenario, its one home)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_single import _effects_scenario

    return _effects_scenario(duration)


def closed_loop(repeat: int, steps: int, nsim: int, threads: int) -> tuple[float, float]:
    """(single, batch): the compiled closed loop with every effect against bare stepping of the plain
    model, measured interleaved in this run (best of ``repeat``): ``simulate`` against ``mj_step``
    (same number of steps), ``simulate_batch`` (metrics only, timed between its first and last
    progress report, as scripts/bench_batch.py does) against bare ``Batch.step``."""
    from quadfl.sim.run.batch import simulate_batch
    from quadfl.sim.run.simulate import simulate

    plain, _ = _models()
    sc = _closed_loop_scenario(steps * 0.001)
    batch_sc = _closed_loop_scenario(1000 * 0.001)
    simulate(sc)  # load (or build) the kernels and the callback
    simulate_batch(batch_sc, 8, record="metrics", nthread=threads)
    best = {"bare": math.inf, "loop": math.inf, "batch bare": math.inf, "batch loop": math.inf}
    for _ in range(repeat):
        best["bare"] = min(best["bare"], _single(plain, steps))
        t = time.perf_counter()
        log = simulate(sc)
        best["loop"] = min(best["loop"], (time.perf_counter() - t) / steps)
        assert log.metadata["status"] == "completed", log.metadata["message"]
        best["batch bare"] = min(best["batch bare"], _batch(plain, nsim, threads, 1000, 1))
        marks: list[tuple[float, int]] = []  # timed between the first and last progress report: no set-up
        res = simulate_batch(
            batch_sc,
            nsim,
            record="metrics",
            nthread=threads,
            progress=lambda k, marks=marks: marks.append((time.perf_counter(), k)),
        )
        (t0, k0), (t1, k1) = marks[0], marks[-1]
        best["batch loop"] = min(best["batch loop"], (t1 - t0) / (nsim * (k1 - k0)))
        assert res.metadata["controller_mode"] == "compiled"
    print(f"closed loop with every effect (compiled engine), best of {repeat}:")
    print(f"  bare mj_step (plain model)        {best['bare'] * 1e6:8.2f} us/step")
    print(
        f"  quadfl simulate, {steps} steps     {best['loop'] * 1e6:8.2f} us/step   "
        f"{best['loop'] / best['bare']:6.2f}x bare (target <= {SINGLE_TARGET})"
    )
    print(f"  bare Batch.step (plain, N={nsim})  {best['batch bare'] * 1e6:8.2f} us/sim-step")
    print(
        f"  simulate_batch, N={nsim}, 1000 steps {best['batch loop'] * 1e6:8.2f} us/sim-step "
        f"{best['batch loop'] / best['batch bare']:6.2f}x bare (target <= {BATCH_TARGET}; set-up excluded)"
    )
    return best["loop"] / best["bare"], best["batch loop"] / best["batch bare"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--nstep", type=int, default=20_000, help="mj_step steps per single measurement")
    parser.add_argument("--nsim", type=int, default=256, help="simulations of the batch")
    parser.add_argument("--threads", type=int, default=2, help="threads of the batch")
    parser.add_argument("--batch-steps", type=int, default=200, help="steps per batch measurement")
    parser.add_argument("--repeat", type=int, default=5, help="interleaved repetitions (best of)")
    args = parser.parse_args(argv)

    plain, effects = _models()
    if fx.OFFSETS is None:
        print(f"no compiled callback: {fx.OFFSETS_ERROR}")
        return 1
    with fx.effects_callback():  # compile or load the callback before timing
        _single(effects, 10)
    times: dict[str, list[float]] = {
        k: [] for k in ("bare", "filter", "compiled", "python", "batch bare", "batch compiled")
    }
    py_steps = max(args.nstep // 50, 100)
    for _ in range(args.repeat):
        times["bare"].append(_single(plain, args.nstep))
        times["filter"].append(_single(effects, args.nstep))
        with fx.effects_callback(compiled=True):
            times["compiled"].append(_single(effects, args.nstep))
        with fx.effects_callback(compiled=False):
            times["python"].append(_single(effects, py_steps))
        times["batch bare"].append(_batch(plain, args.nsim, args.threads, args.batch_steps, 10))
        with fx.effects_callback(compiled=True):
            times["batch compiled"].append(_batch(effects, args.nsim, args.threads, args.batch_steps, 10))
    best = {k: min(v) for k, v in times.items()}
    print(f"mujoco {mujoco.__version__}; best of {args.repeat}; RK4, dt = {effects.opt.timestep * 1e3:g} ms")
    print(f"single mj_step (nstep={args.nstep}):")
    for k in ("bare", "filter", "compiled", "python"):
        print(f"  {k:9s} {best[k] * 1e6:8.2f} us/step   {best[k] / best['bare']:6.2f}x bare")
    print(f"Batch.step (nsim={args.nsim}, nthread={args.threads}, nstep=10 per call):")
    for k in ("batch bare", "batch compiled"):
        print(f"  {k[6:]:9s} {best[k] * 1e6:8.2f} us/sim-step {best[k] / best['batch bare']:6.2f}x bare")
    paired = {
        k: float(np.median(np.divide(times[k], times[base])))
        for k, base in (("compiled", "bare"), ("batch compiled", "batch bare"))
    }
    print(
        f"median of the {args.repeat} paired ratios: single {paired['compiled']:.2f}x, "
        f"batch {paired['batch compiled']:.2f}x"
    )
    single = best["compiled"] / best["bare"]
    multi = best["batch compiled"] / best["batch bare"]
    ok = single <= SINGLE_TARGET and multi <= BATCH_TARGET and math.isfinite(single * multi)
    print(
        f"targets: single {single:.2f}x <= {SINGLE_TARGET} {'ok' if single <= SINGLE_TARGET else 'MISSED'}; "
        f"batch {multi:.2f}x <= {BATCH_TARGET} {'ok' if multi <= BATCH_TARGET else 'MISSED'}"
    )
    loop_single, loop_batch = closed_loop(args.repeat, 20_000, args.nsim, args.threads)
    ok = ok and loop_single <= SINGLE_TARGET and loop_batch <= BATCH_TARGET
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
