#!/usr/bin/env python3
"""The paper's central claim, measured: its design needs no small-angle approximation -- and where
its Euler angles stop.

Runs, on MuJoCo from the same initial states with CG1 (gains of the baselines matched to it):

* ``suite-fast-circle`` (required tilt 56 deg): the paper's law against its small-angle variant
  (R k ~ (theta, -phi, 1), H ~ H(0), as in Lee et al. 2009) and the SE(3) geometric controller.
  Finding 1: the exact law tracks (2nd-half RMS error < 5 cm) and the small-angle variant does
  not (its 2nd-half RMS error is over 10 times larger).
* ``suite-loop`` (the thrust axis must pass theta = 90 deg): the paper's law against SE(3).
  Finding 2: the paper's law stops singular (cos(theta) -> 0, the Euler-angle singularity of J and
  N) while SE(3), which has no such singularity, completes the loop within 1 m.

Prints the figures and PASS/FAIL per finding; exits 1 when a finding does not hold, 2 on bad
input. Headless, about 10 s.

    python scripts/small_angle_claim.py [--engine mujoco|analytic]
"""

from __future__ import annotations

import argparse
import sys

from quadfl.errors import QuadflError
from quadfl.studies.compare import run_comparison


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--engine", choices=("mujoco", "analytic"), default="mujoco")
    args = parser.parse_args(argv)
    try:
        circle = run_comparison(["paper", "small-angle", "se3"], ["suite-fast-circle"], engine=args.engine)
        loop = run_comparison(["paper", "se3"], ["suite-loop"], engine=args.engine)
    except QuadflError as exc:
        print(f"small_angle_claim: error: {exc}", file=sys.stderr)
        return 2
    for comp in (circle, loop):
        for r in comp.rows:
            what = f"RMS 2nd half {r.late_rms_error:.3g} m, max tilt {r.max_tilt:.0f} deg" if r.completed else r.failure
            print(f"{r.trajectory:<18} {r.controller:<12} {r.status:<9} {what}")
    paper, small = circle.row("suite-fast-circle", "paper"), circle.row("suite-fast-circle", "small-angle")
    f1 = (
        paper.completed
        and paper.late_rms_error < 0.05
        and paper.max_tilt > 45
        and (not small.completed or small.late_rms_error > 10 * paper.late_rms_error)
    )
    lp, ls = loop.row("suite-loop", "paper"), loop.row("suite-loop", "se3")
    f2 = (
        lp.status == "singular"
        and "cos(theta)" in lp.failure
        and ls.completed
        and ls.max_error < 1.0
        and ls.max_tilt > 90
    )
    print(
        f"{'PASS' if f1 else 'FAIL'}  no small-angle approximation needed: at 56 deg tilt the exact law tracks "
        f"({paper.late_rms_error:.2g} m), the small-angle variant does not ({small.late_rms_error:.2g} m)"
    )
    print(
        f"{'PASS' if f2 else 'FAIL'}  Euler-angle limit: the paper's law is singular at cos(theta) = 0 "
        f"({lp.failure or lp.status}); SE(3) flies the loop (max error {ls.max_error:.2g} m)"
    )
    return 0 if f1 and f2 else 1


if __name__ == "__main__":
    sys.exit(main())
