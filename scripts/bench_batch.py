"""Benchmark of the batched closed loop: cost per simulation-step against bare ``Batch.step``.

For each N and thread count it measures, in the same run and interleaved (best of ``--repeat``, so
that load from other processes hurts every side alike):

* bare: ``mujoco.batch.Batch(model, N, nthread).step()`` of the same model with hover forces held
  (the vehicles at rest): the baseline;
* replay: the same bare loop flying the closed loop's own applied forces (recorded once beforehand,
  copied into ``ctrl`` each step): what MuJoCo alone costs for the same motion. A vehicle that turns
  costs MuJoCo about 5 % more per step than one at rest, so closed / replay is quadfl's own overhead;
* closed: :func:`quadfl.sim.run.batch.simulate_batch` on Sim 1 (read-out, law, realism, metrics; in lanes,
  one Batch per thread, unless ``--one-batch``), timed between its first and last progress report so
  that set-up is excluded;

and prints closed / bare and closed / replay. Targets: <= 1.1 at N = 1024 and <= 1.3 at N = 64 (2
threads), against bare. ``--monte-carlo N`` also runs an N-run Monte Carlo sweep of Sim 1 (20 s at
dt = 1 ms; ``examples/sweep-sim1.toml`` without its rotor-limit sweep, i.e. +-20 % mass and inertia,
sensor noise, rotor limits [-600, 600] N) and compares its wall time with N x 20 000 bare
``Batch.step`` sim-steps at the sweep's chunk size, run in full before and after it (target
<= 1.15; ``--mc-baseline probe`` for short probes instead).

    python scripts/bench_batch.py --sizes 64,1024 --threads 2        # ratios (about a minute)
    python scripts/bench_batch.py --sizes 1024 --threads 2 --monte-carlo 1000   # plus the Monte Carlo
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _overrides(n: int) -> dict:
    return {"initial.position.x": np.linspace(-0.1, 0.1, n)}


def _closed_loop_seconds_per_step(
    scenario, n: int, threads: int, group: bool | None = None, controller: str = "paper"
) -> tuple[float, float]:
    """(wall, CPU) seconds per step of the closed loop, between its first and last progress report."""
    from quadfl.sim.run.batch import simulate_batch

    marks: list[tuple[int, float, float]] = []
    simulate_batch(
        scenario,
        n,
        _overrides(n),
        nthread=threads,
        record="metrics",
        group=group,
        controller=controller,
        progress=lambda k: marks.append((k, time.perf_counter(), time.process_time())),
    )
    (k0, t0, c0), (k1, t1, c1) = marks[0], marks[-1]
    return (t1 - t0) / (k1 - k0), (c1 - c0) / (k1 - k0)


def _commands(scenario, n: int, threads: int, controller: str) -> np.ndarray:
    """(steps + 1, N, 4) applied forces of the closed loop, for the replay baseline."""
    from quadfl.sim.run.batch import simulate_batch

    res = simulate_batch(scenario, n, _overrides(n), nthread=threads, record="full", controller=controller)
    return np.ascontiguousarray(res.arrays["applied_forces"].transpose(1, 0, 2))


def measure(
    sizes=(64, 1024),
    threads=(2,),
    repeat: int = 3,
    work: float = 3e5,
    controller: str = "paper",
    group: bool | None = None,
) -> list[dict]:
    """Rows of {N, threads, bare_us, replay_us, closed_us, ratio, replay_ratio, cpu_ratio} (us per
    simulation-step, wall clock). ``cpu_ratio`` compares process CPU time (all threads) with bare's:
    the work ratio, which load from other processes distorts far less than the wall-clock ratio."""
    from quadfl.scenario.format import load_scenario
    from quadfl.sim.run.batch import bare_step_batch

    base = load_scenario("sim1")
    rows = []
    for n in sizes:
        steps = int(max(300, min(3000, work / n)))
        sc = base.with_overrides(duration=steps * base.dt)
        for th in threads:
            commands = _commands(sc, n, th, controller)
            bare, replay, closed = [], [], []
            for _ in range(repeat):
                w, cpu = bare_step_batch(sc, n, th, steps)
                bare.append((w / steps, cpu / steps))
                w, _cpu = bare_step_batch(sc, n, th, steps, _overrides(n), commands)
                replay.append(w / steps)
                closed.append(_closed_loop_seconds_per_step(sc, n, th, group=group, controller=controller))
            b, c, r = min(x[0] for x in bare) / n * 1e6, min(x[0] for x in closed) / n * 1e6, min(replay) / n * 1e6
            bc, cc = min(x[1] for x in bare), min(x[1] for x in closed)
            rows.append(
                {
                    "N": n,
                    "threads": th,
                    "steps": steps,
                    "bare_us": b,
                    "replay_us": r,
                    "closed_us": c,
                    "ratio": c / b,
                    "replay_ratio": c / r,
                    "cpu_ratio": cc / bc,
                }
            )
    return rows


def _sweep_spec(n: int):
    """examples/sweep-sim1.toml with n runs, without its rotor-limit sweep, and its three independent
    +-20 % principal moments as one +-20 % inertia scale (independent draws can break I1 + I2 >= I3,
    which the sweep refuses; the physics per step is the same)."""
    from quadfl.studies.sweep import parse_spec
    from quadfl.tomlfile import read_toml

    path = ROOT / "examples" / "sweep-sim1.toml"
    raw = read_toml(path, what="spec")
    skip = ("realism.rotor_limits.max", "plant.Ixx", "plant.Iyy", "plant.Izz")
    vary = {k: v for k, v in raw["vary"].items() if k not in skip}
    vary["plant.inertia_scale"] = {"uniform": [0.8, 1.2]}
    return parse_spec(dict(raw, n=n, vary=vary), path.parent)


def monte_carlo(n: int, threads: int | None, baseline: str = "full", repeat: int = 3) -> dict:
    """An n-run Monte Carlo of Sim 1 (20 s, dt 1 ms): wall time [s], its summary, and the same-run
    baseline of n x steps bare ``Batch.step`` sim-steps at the sweep's chunk size and thread count.

    ``baseline`` "full": that bare work itself, chunk by chunk, once before and once after the sweep
    (each as long as the sweep's physics: on a machine whose speed drifts over minutes a short probe
    is not comparable with a 90 s run); the ratio uses their mean. "probe": best of ``repeat`` bare
    runs of 2000 steps before and after (quick, optimistic: the best moment of the baseline).
    """
    import os

    from quadfl.sim.run.batch import bare_step_batch
    from quadfl.studies.sweep import format_summary, run_sweep

    spec = _sweep_spec(n)
    th = threads if threads is not None else (os.cpu_count() or 1)
    chunk = min(spec.chunk, n)
    sizes = [min(chunk, n - a) for a in range(0, n, chunk)]
    sc = spec.scenario

    def bare_s() -> float:
        if baseline == "full":
            return sum(bare_step_batch(sc, m, th, sc.n_steps)[0] for m in sizes)
        probe = sc.with_overrides(duration=2.0)
        best = min(bare_step_batch(probe, chunk, th, probe.n_steps)[0] for _ in range(repeat))
        return best / probe.n_steps / chunk * n * sc.n_steps

    before = bare_s()
    t0 = time.perf_counter()
    res = run_sweep(spec, threads=threads, progress=sys.stderr.isatty())
    wall = time.perf_counter() - t0
    after = bare_s()
    budget = 0.5 * (before + after) if baseline == "full" else min(before, after)
    return {
        "wall": wall,
        "summary": format_summary(res),
        "bare_before": before,
        "bare_after": after,
        "bare_s": budget,
        "ratio": wall / budget,
        "chunk": chunk,
        "threads": th,
        "steps": sc.n_steps,
        "baseline": baseline,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="64,1024", help="comma-separated N (default 64,1024)")
    ap.add_argument("--threads", default="2", help="comma-separated thread counts (default 2)")
    ap.add_argument("--repeat", type=int, default=5, help="best of this many (default 5)")
    ap.add_argument(
        "--one-batch",
        action="store_true",
        help="closed loop on one Batch stepped on its threads (the law on one thread) instead of lanes",
    )
    ap.add_argument("--monte-carlo", type=int, default=0, metavar="N", help="also run an N-run Monte Carlo of Sim 1")
    ap.add_argument(
        "--mc-baseline",
        choices=("full", "probe"),
        default="full",
        help="Monte Carlo baseline: the same bare work before and after (full, default) or short probes",
    )
    ap.add_argument(
        "--controller",
        default="paper",
        help="paper, small-angle, se3, pid or FILE.py:CLASS, e.g. a batched controller: "
        "scripts/example_controller.py:ExamplePDBatched (default paper)",
    )
    args = ap.parse_args(argv)
    import os

    print(
        f"quadfl batched closed loop ({args.controller}) vs bare Batch.step, Sim 1 model, dt 1 ms, {os.cpu_count()} CPUs"
    )
    print(
        f"{'N':>6} {'threads':>7} {'bare us':>8} {'replay us':>10} {'closed us':>10} {'/bare':>6} {'/replay':>8} "
        f"{'CPU /bare':>10}   (us per sim-step)"
    )
    rows = measure(
        tuple(int(x) for x in args.sizes.split(",")),
        tuple(int(x) for x in args.threads.split(",")),
        args.repeat,
        controller=args.controller,
        group=False if args.one_batch else None,
    )
    for r in rows:
        print(
            f"{r['N']:>6} {r['threads']:>7} {r['bare_us']:>8.2f} {r['replay_us']:>10.2f} {r['closed_us']:>10.2f} "
            f"{r['ratio']:>6.3f} {r['replay_ratio']:>8.3f} {r['cpu_ratio']:>10.3f}"
        )
    if args.monte_carlo:
        mc = monte_carlo(args.monte_carlo, None, args.mc_baseline)
        print(
            f"\nMonte Carlo: {args.monte_carlo} runs of Sim 1 ({mc['steps']} steps at dt 1 ms), chunks of {mc['chunk']} "
            f"on {mc['threads']} threads: {mc['wall']:.1f} s wall"
        )
        print(
            f"  same-run baseline ({mc['baseline']}): {args.monte_carlo} x {mc['steps']} bare Batch.step sim-steps at "
            f"N = {mc['chunk']}: {mc['bare_before']:.1f} s before, {mc['bare_after']:.1f} s after; "
            f"ratio {mc['ratio']:.3f} (target <= 1.15)"
        )
        print(mc["summary"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
