#!/usr/bin/env python3
"""Paper Simulation 2: constant reference (5, 10, 15 m; yaw 1 rad) with gains CG1 and CG2 (Figs. 7-8).

Runs the built-in scenarios ``sim2-cg1`` and ``sim2-cg2`` headless and checks the paper's claims:
both converge; CG2 needs smaller rotor thrusts but settles more slowly. Exits 1 when a claim fails,
2 on bad input.

    python scripts/sim2.py [--engine mujoco|analytic] [--dt 0.001]
"""

from __future__ import annotations

import argparse
import sys

from quadfl.errors import QuadflError
from quadfl.scenario.format import load_scenario
from quadfl.sim.metrics import format_summary
from quadfl.sim.run.simulate import simulate
from quadfl.studies.claims import sim2_claims


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--engine", choices=("mujoco", "analytic"), default="mujoco")
    parser.add_argument("--dt", type=float, default=None, help="step [s] (default: the scenario's 0.001)")
    args = parser.parse_args(argv)
    try:
        logs = [
            simulate(load_scenario(name).with_overrides(engine=args.engine, dt=args.dt))
            for name in ("sim2-cg1", "sim2-cg2")
        ]
    except QuadflError as exc:
        print(f"sim2: error: {exc}", file=sys.stderr)
        return 2
    for log in logs:
        print(format_summary(log))
    claims = sim2_claims(*logs)
    for c in claims:
        print(f"{'PASS' if c.holds else 'FAIL'}  {c.paper}: {c.measured}")
    return 0 if all(c.holds for c in claims) else 1


if __name__ == "__main__":
    sys.exit(main())
