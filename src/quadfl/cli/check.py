"""``quadfl check SCENARIO``: can the rotors fly it? A verdict without simulating.

Prints a short table (:meth:`quadfl.control.flatness.Feasibility.table`): peak and minimum rotor force,
maximum tilt and body rate, and where each occurs, along the reference (a vehicle started exactly on
it) and for the paper's closed loop from the scenario's initial state (eq. 15), against the rotor
limits; then the verdict. Exit 0 feasible, 1 infeasible, 2 bad input (also a vehicle or reference
whose numbers give a non-finite weight, hover command or prediction: one line naming the quantity,
never a verdict on NaN). A vehicle whose rotors cannot hold its weight is named as the cause in
words ("cannot hover: 4 x f_max = 1.2 N < m g = 11.8 N", :func:`quadfl.control.flatness.hover_shortfall`).
"""

from __future__ import annotations

import argparse
import math

from quadfl.cli.common import EXIT_FAILED_RUN, EXIT_OK, add_scenario_argument, positive_float

__all__ = ["add_check_command", "cmd_check", "rotor_limits_option"]


def rotor_limits_option(text: str) -> tuple[float, float]:
    """argparse type of ``--rotor-limits LO,HI``: finite newtons, LO < HI."""
    parts = text.replace(" ", "").split(",")
    try:
        lo, hi = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LO,HI in newtons such as 0,20, got {text!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise argparse.ArgumentTypeError(f"need finite LO < HI, got {text!r}")
    return lo, hi


def add_check_command(sub) -> None:
    """Register ``check`` on the CLI's subparsers."""
    p = sub.add_parser(
        "check",
        help="feasibility verdict without simulating: rotor forces, tilt and body rate "
        "along the reference and over the transient from the initial error",
    )
    add_scenario_argument(p)
    p.add_argument("--dt", type=positive_float, help="override the step [s] (the sample grid)")
    p.add_argument("--duration", type=positive_float, help="override the horizon [s]")
    p.add_argument(
        "--rotor-limits",
        type=rotor_limits_option,
        metavar="LO,HI",
        help="rotor force limits [N] for every rotor, overriding the scenario's and the vehicle's",
    )
    p.set_defaults(func=cmd_check)


def cmd_check(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from quadfl.control.flatness import check_feasibility
    from quadfl.scenario.format import load_scenario
    from quadfl.studies.check import vehicle_line

    scenario = load_scenario(args.scenario).with_overrides(dt=args.dt, duration=args.duration)
    if args.rotor_limits is not None:  # the option's limits, no longer the vehicle's own
        scenario = replace(
            scenario, realism=replace(scenario.realism, rotor_limits=args.rotor_limits), vehicle_limits=False
        )
    result = check_feasibility(scenario)  # a non-finite vehicle or prediction: ScenarioError, exit 2
    gains = f"gains {scenario.gains.name}" if scenario.gains_given else f"controller {scenario.controller} (no gains)"
    print(
        f"quadfl check {scenario.name}: {vehicle_line(scenario)}, {gains}, "
        f"0 .. {scenario.duration:g} s, {len(result.reference.t)} samples"
    )
    print(result.table())
    from quadfl.sim.run.effects import uses_effects

    if uses_effects(scenario):
        print(
            "note: the check is the rigid-body model's (eqs. 3-4, flatness); the plant's effects (rotor speeds, "
            "aerodynamics, ground effect, latency, estimator) are not in it: quadfl run flies them"
        )
    return EXIT_OK if result.feasible else EXIT_FAILED_RUN
