"""Benchmark the stepped simulator against bare MuJoCo, both measured in this run (ratios).

* ``Simulator.step`` called from Python, the paper's vehicle (sim1), one call per step, against a
  Python loop of bare ``mujoco.mj_step`` on the same model with the same number of calls;
* ``BatchSimulator.step`` of N vehicles on ``nthread`` threads against bare ``Batch.step`` of the
  same model and N (:func:`quadfl.sim.run.batch.bare_step_batch`);
* ``simulate_batch`` of sim1 with the EKF (``[realism.imu]``, ``[realism.fix]``, ``[realism.estimator]``
  at their defaults: IMU 500 Hz, fix 100 Hz) and the paper's law, N = ``--ekf-n`` on ``nthread``
  threads, against bare ``Batch.step`` (and the same batch without the estimator, for reference).

Hover forces are commanded (a vehicle at rest: the same physics work in every row). Each figure is
the best of ``--repeat`` interleaved timings.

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


def batch(n: int, nthread: int, steps: int) -> tuple[float, float]:
    sc = load_scenario("sim1").with_overrides(duration=(steps + 1) * 0.001)
    bs = BatchSimulator(sc, n, nthread=nthread)
    f = np.tile(sc.vehicle.params.hover_forces, (n, 1))
    t0 = time.perf_counter()
    for _ in range(steps):
        bs.step(f)
    t_sim = time.perf_counter() - t0
    bs.close()
    wall, _ = bare_step_batch(sc, n, nthread, steps)
    return t_sim, wall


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
        b = [batch(a.n, a.nthread, a.batch_steps) for _ in range(a.repeat)]
        bs_, bb = min(x[0] for x in b), min(x[1] for x in b)
        per = a.n * a.batch_steps
        print(
            f"BatchSimulator.step, N = {a.n}, {a.nthread} threads, {a.batch_steps} steps: "
            f"{bs_ / per * 1e6:.3f} us/sim-step; bare Batch.step {bb / per * 1e6:.3f} us/sim-step; "
            f"ratio {bs_ / bb:.3f} (target <= 1.15)"
        )


if __name__ == "__main__":
    main()
