"""Benchmark: quadfl's robustness monitor against RTAMT, and its cost beside a batch's simulation.

Measures ``always[0:n]`` over two predicates (``abs(e_z) <= 0.1 and tilt <= 0.5``) on traces of n
samples: RTAMT's offline discrete-time monitor (``rtamt.StlDiscreteTimeOfflineSpecification``) at
n = 500, 1000, 2000 (it is quadratic in n), quadfl up to n = 20,000 (one 20 s run at 1 ms), the same
with a window that does not reach the end (the sliding-window filter) and with ``until``, and a batch
of N = 1024 runs at n = 20,000. Then, if the batched engine imports, the cost of monitoring a
``simulate_batch`` run of the paper's Simulation 1 against that run's simulation time.

Usage: ``.venv/bin/python scripts/bench_monitor.py [--quick]`` (``--quick``: smaller batch, no
simulation). Times are the best of several repeats, wall clock, one thread.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from quadfl.verify.monitor import robustness
from quadfl.verify.stl import parse_formula, signals_of


def best(fn: Callable[[], object], repeat: int) -> float:
    """Best wall time [s] of ``repeat`` calls."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def traces(n_sim: int, n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Random-walk e_z [m] and tilt [rad] of shape (n_sim, n)."""
    rng = np.random.default_rng(seed)
    return {
        "e_z": 0.05 * np.cumsum(rng.normal(0.0, 0.01, (n_sim, n)), axis=1),
        "tilt": 0.3 + 0.1 * np.sin(np.linspace(0.0, 20.0, n))[None, :] * np.ones((n_sim, 1)),
    }


def rtamt_time(n: int) -> tuple[float, float]:
    """(seconds, robustness) of RTAMT's offline always[0:n] on n samples (parse excluded)."""
    import rtamt

    sig = traces(1, n)
    spec = rtamt.StlDiscreteTimeOfflineSpecification()
    spec.declare_var("e_z", "float")
    spec.declare_var("tilt", "float")
    spec.spec = f"always[0:{n}]((abs(e_z) <= 0.1) and (tilt <= 0.5))"
    spec.parse()
    data = {"time": list(range(n)), "e_z": sig["e_z"][0].tolist(), "tilt": sig["tilt"][0].tolist()}
    value: list[float] = []
    seconds = best(lambda: value.append(spec.evaluate(data)[0][1]), 3 if n <= 1000 else 1)
    return seconds, value[-1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="a smaller batch, no simulation")
    args = parser.parse_args()

    f_end = parse_formula("always[0, end](abs(e_z) <= 0.1 and tilt <= 0.5)", "bench")
    print("always[0:n](abs(e_z) <= 0.1 and tilt <= 0.5), one trace, dt = 1 s:")
    print(f"{'n':>7} {'RTAMT [s]':>11} {'quadfl [s]':>11} {'speed-up':>10} {'quadfl/sample':>14}")
    for n in (500, 1000, 2000):
        rt, rt_value = rtamt_time(n)
        sig = traces(1, n)
        ours = best(lambda sig=sig: robustness(f_end, sig, 1.0), 50)
        value = float(robustness(f_end, sig, 1.0)[0])
        assert abs(value - rt_value) <= 1e-12, (value, rt_value)
        print(f"{n:>7} {rt:>11.4g} {ours:>11.3g} {rt / ours:>9.0f}x {ours / n * 1e9:>11.1f} ns")
    for n in (5000, 10000, 20000):
        sig = traces(1, n)
        ours = best(lambda sig=sig: robustness(f_end, sig, 1.0), 20)
        print(f"{n:>7} {'-':>11} {ours:>11.3g} {'-':>10} {ours / n * 1e9:>11.1f} ns")

    print("\nquadfl, other operators, one trace (ns per sample: flat = linear in n):")
    f_win = parse_formula("always[0, 500](abs(e_z) <= 0.1 and tilt <= 0.5)", "bench")
    f_until = parse_formula("tilt <= 0.5 until[10, 5000] abs(e_z) <= 0.01", "bench")
    for n in (2000, 20000):
        sig = traces(1, n)
        t_win = best(lambda sig=sig: robustness(f_win, sig, 1.0), 20)
        t_until = best(lambda sig=sig: robustness(f_until, sig, 1.0), 5)
        print(
            f"  n = {n:>6}: always[0, 500] {t_win:.3g} s ({t_win / n * 1e9:.0f} ns/sample), "
            f"until[10, 5000] {t_until:.3g} s ({t_until / n * 1e9:.0f} ns/sample)"
        )

    n_sim = 64 if args.quick else 1024
    n = 20000
    bsig = traces(n_sim, n)
    t_batch = best(lambda: robustness(f_end, bsig, 1.0), 2)
    t_bwin = best(lambda: robustness(f_win, bsig, 1.0), 2)
    t_buntil = best(lambda: robustness(f_until, bsig, 1.0), 1)
    per = n_sim * n
    print(f"\nbatch N = {n_sim}, n = {n} ({per / 1e6:.1f} M samples per signal):")
    print(f"  always[0, end]  {t_batch:.3g} s ({t_batch / per * 1e9:.2f} ns per sample)")
    print(f"  always[0, 500]  {t_bwin:.3g} s ({t_bwin / per * 1e9:.2f} ns per sample)")
    print(f"  until[10, 5000] {t_buntil:.3g} s ({t_buntil / per * 1e9:.2f} ns per sample)")

    if not args.quick:
        simulation_cost()


def simulation_cost(n_sim: int = 8) -> None:
    """Monitoring against simulating: ``simulate_batch`` of Simulation 1 (20 s at 1 ms), N = n_sim."""
    try:
        from quadfl.scenario.format import load_scenario
        from quadfl.sim.run.batch import simulate_batch
    except Exception as exc:  # the batch module may be mid-refactor
        print(f"\nsimulation cost: skipped (import failed: {exc})")
        return
    from quadfl.verify.signals import compute_signals

    scenario = load_scenario("sim1")
    t0 = time.perf_counter()
    res = simulate_batch(scenario, n_sim, record="full")
    t_sim = time.perf_counter() - t0
    reqs = [
        parse_formula("always[2, end](e_p <= 5 cm)", "track"),
        parse_formula("always(tilt <= 35 deg)", "tilt"),
        parse_formula("always(sat_time <= 0.2 s)", "saturation"),
        parse_formula("eventually[0, 5](always[0, 1](e_p <= 2 cm))", "settle"),
    ]
    names = sorted({s for f in reqs for s in signals_of(f)})

    def monitor() -> None:
        sig = compute_signals(res.arrays, scenario.dt, names)
        for f in reqs:
            robustness(f, sig, scenario.dt, lengths=res.rows)

    t_mon = best(monitor, 3)
    n = res.arrays["t"].shape[1]
    print(f"\nsimulate_batch(sim1, N = {n_sim}, record='full'), {n} samples each: {t_sim:.3g} s")
    print(f"  signals + 4 requirements: {t_mon:.3g} s = {100 * t_mon / t_sim:.2f} % of the simulation")


if __name__ == "__main__":
    main()
