"""Benchmark the stepped simulator against bare MuJoCo, both measured in this run (ratios).

* ``Simulator.step`` called from Python, the paper's vehicle (sim1), one call per step, against a
  Python loop of bare ``mujoco.mj_step`` on the same model with the same number of calls;
* ``BatchSimulator.step`` of N vehicles on ``nthread`` threads against bare ``Batch.step`` of the
  same model and N (:func:`quadfl.sim.run.batch.bare_step_batch`);
* ``simulate_batch`` of sim1 with the EKF (``[realism.imu]``, ``[realism.fix]``, ``[realism.estimator]``
  at their defaults: IMU 500 Hz, fix 100 Hz) and the paper's law, N = ``--ekf-n`` on ``nthread``
  threads, against bare ``Batch.step`` (and the same batch without the estimator, for reference).

Hover forces are commanded (a vehicle at rest: the same physics work in every row). Each figure is
the best of ``--repeat`` interleaved timings; the batch's are ``--repeat`` x ``--blocks`` pairs of
BatchSimulator and bare steps timed back to back on two batches built beforehand, with the ratio of
the best of each side and the per-pair ratios' min, median and max (wall clock, then CPU time).

    python scripts/bench_simulator.py [--steps 20000] [--n 1024] [--nthread 2] [--batch-steps 200] [--ekf-n 256]
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

from quadfl.scenario.format import load_scenario
from quadfl.sim.run.batch import bare_step_batch
from quadfl.sim.run.simulator import BatchSimulator, Simulator


def single(steps: int) -> tuple[float, float]:
    sc = load_scenario("sim1").with_overrides(duration=steps * 0.001)
    sim = Simulator(sc, "mujoco")
    f = sc.vehicle.params.hover_forces.copy()
    sim.reset()
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.step(f)
    t_sim = time.perf_counter() - t0
    m, d = sim._m, sim._d  # the same model, bare
    mujoco.mj_resetData(m, d)
    d.ctrl[:] = f
    step = mujoco.mj_step
    t0 = time.perf_counter()
    for _ in range(steps):
        step(m, d)
    return t_sim, time.perf_counter() - t0


def batch(n: int, nthread: int, steps: int, blocks: int = 1) -> list[tuple[float, float, float, float]]:
    """(BatchSimulator.step, bare Batch.step) wall seconds, then their CPU seconds (all threads of the
    process), of ``steps`` steps each, in ``blocks`` interleaved pairs on two batches built beforehand
    (the same model and N; the bare one as :func:`quadfl.sim.run.batch.bare_step_batch` builds it), so
    that both sides of a pair see the same load."""
    from quadfl.sim.run.batch import build_batch, per_simulation_inputs

    sc = load_scenario("sim1").with_overrides(duration=(steps * blocks + 1) * 0.001)
    bs = BatchSimulator(sc, n, nthread=nthread)
    hover = sc.plant_vehicle.params.hover_forces
    f = np.tile(sc.vehicle.params.hover_forces, (n, 1))
    bare = build_batch(sc, per_simulation_inputs(sc, {}, n, sc.plant_vehicle.params), n, nthread, hover)
    bare.ctrl[:] = hover
    out = []
    clock, cpu = time.perf_counter, time.process_time
    for _ in range(blocks):
        t0, c0 = clock(), cpu()
        for _ in range(steps):
            bs.step(f)
        t1, c1 = clock(), cpu()
        for _ in range(steps):
            bare.step()
        out.append((t1 - t0, clock() - t1, c1 - c0, cpu() - c1))
    bs.close()
    return out


def ekf_batch(n: int, nthread: int, steps: int) -> tuple[float, float, float]:
    """(EKF batch, the same batch without the estimator, bare Batch.step) wall seconds over ``steps``."""
    from dataclasses import replace

    from quadfl.scenario.format import parse_realism
    from quadfl.sim.run.batch import simulate_batch

    sc = load_scenario("sim1").with_overrides(duration=steps * 0.001)
    ekf = replace(sc, realism=parse_realism({"imu": {}, "fix": {}, "estimator": {}}, sc.dt))
    t0 = time.perf_counter()
    simulate_batch(ekf, n, nthread=nthread, record="metrics")
    t_ekf = time.perf_counter() - t0
    t0 = time.perf_counter()
    simulate_batch(sc, n, nthread=nthread, record="metrics")
    t_plain = time.perf_counter() - t0
    wall, _ = bare_step_batch(sc, n, nthread, steps)
    return t_ekf, t_plain, wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--n", type=int, default=1024)
    ap.add_argument("--nthread", type=int, default=2)
    ap.add_argument("--batch-steps", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--blocks", type=int, default=5, help="interleaved pairs of batch timings per repeat")
    ap.add_argument("--ekf-n", type=int, default=256)
    ap.add_argument("--ekf-steps", type=int, default=1000)
    ap.add_argument("--only", choices=["single", "batch", "ekf"], default=None)
    a = ap.parse_args()
    single(200), batch(8, a.nthread, 5), ekf_batch(4, a.nthread, 10)  # warm up: kernels loaded, models built once
    if a.only in (None, "ekf"):
        e = [ekf_batch(a.ekf_n, a.nthread, a.ekf_steps) for _ in range(a.repeat)]
        te, tp, tb = (min(x[j] for x in e) for j in range(3))
        per = a.ekf_n * a.ekf_steps
        print(
            f"batch with the EKF, N = {a.ekf_n}, {a.nthread} threads, {a.ekf_steps} steps: {te / per * 1e6:.3f} us/sim-step; "
            f"without the estimator {tp / per * 1e6:.3f}; bare Batch.step {tb / per * 1e6:.3f} us/sim-step; "
            f"ratio {te / tb:.3f} (target <= 1.5; without the estimator {tp / tb:.3f})"
        )
    if a.only in (None, "single"):
        s = [single(a.steps) for _ in range(a.repeat)]
        ts, tb = min(x[0] for x in s), min(x[1] for x in s)
        print(
            f"Simulator.step, paper's vehicle, {a.steps} steps: {ts / a.steps * 1e6:.2f} us/step; "
            f"bare mj_step loop {tb / a.steps * 1e6:.2f} us/step; ratio {ts / tb:.3f} (target <= 1.5)"
        )
    if a.only in (None, "batch"):
        pairs = [p for _ in range(a.repeat) for p in batch(a.n, a.nthread, a.batch_steps, a.blocks)]
        bs_, bb = min(x[0] for x in pairs), min(x[1] for x in pairs)
        ratios = sorted(x[0] / x[1] for x in pairs)
        cpu_ratios = sorted(x[2] / x[3] for x in pairs)
        per = a.n * a.batch_steps
        mid = len(ratios) // 2
        print(
            f"BatchSimulator.step, N = {a.n}, {a.nthread} threads, {len(pairs)} interleaved pairs of "
            f"{a.batch_steps} steps: {bs_ / per * 1e6:.3f} us/sim-step; bare Batch.step {bb / per * 1e6:.3f} "
            f"us/sim-step; ratio of the best {bs_ / bb:.3f}, per pair min {ratios[0]:.3f} median "
            f"{ratios[mid]:.3f} max {ratios[-1]:.3f}; CPU per pair min {cpu_ratios[0]:.3f} median "
            f"{cpu_ratios[mid]:.3f} (target <= 1.15)"
        )


if __name__ == "__main__":
    main()
