#!/usr/bin/env python3
"""Paper Simulation 1: time-varying reference with gains CG1 (Figs. 4-6).

Runs the built-in scenario ``sim1`` headless and checks the paper's claims about it: every rotor
thrust exceeds 100 N near t = 0, the steady-state thrusts stay below 50 N, and position and yaw
converge to the reference. Exits 1 when a claim fails, 2 on bad input.

    python scripts/sim1.py [--engine mujoco|analytic] [--dt 0.001] [--out sim1.npz]
"""

from __future__ import annotations

import argparse
import sys

from quadfl.errors import QuadflError
from quadfl.scenario.format import load_scenario
from quadfl.sim.metrics import format_summary
from quadfl.sim.run.simulate import simulate
from quadfl.studies.claims import sim1_claims


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--engine", choices=("mujoco", "analytic"), default="mujoco")
    parser.add_argument("--dt", type=float, default=None, help="step [s] (default: the scenario's 0.001)")
    parser.add_argument("--out", default=None, help="save the log (.npz)")
    args = parser.parse_args(argv)
    try:
        scenario = load_scenario("sim1").with_overrides(engine=args.engine, dt=args.dt)
        log = simulate(scenario)
        if args.out:
            log.save(args.out)
    except QuadflError as exc:
        print(f"sim1: error: {exc}", file=sys.stderr)
        return 2
    print(format_summary(log))
    claims = sim1_claims(log)
    for c in claims:
        print(f"{'PASS' if c.holds else 'FAIL'}  {c.paper}: {c.measured}")
    return 0 if all(c.holds for c in claims) else 1


if __name__ == "__main__":
    sys.exit(main())
