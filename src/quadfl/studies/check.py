"""``quadfl check SCENARIO``: can the rotors fly it? A verdict without simulating (issue 11).

Prints a short table (:meth:`quadfl.control.flatness.Feasibility.table`): peak and minimum rotor force,
maximum tilt and body rate, and where each occurs, along the reference (a vehicle started exactly on
it) and for the paper's closed loop from the scenario's initial state (eq. 15), against the rotor
limits; then the verdict. Exit 0 feasible, 1 infeasible, 2 bad input (also a vehicle or reference
whose numbers give a non-finite weight, hover command or prediction: one line naming the quantity,
never a verdict on NaN). A vehicle whose rotors cannot hold its weight is named as the cause in
words ("cannot hover: 4 x f_max = 1.2 N < m g = 11.8 N", :func:`quadfl.control.flatness.hover_shortfall`).

:func:`warn_if_infeasible` is the one-line form that ``quadfl run`` and ``quadfl sweep`` print before
simulating, when the vehicle has rotor limits and the scenario is infeasible.
"""

from __future__ import annotations

import argparse
import math
import sys

__all__ = ["add_check_command", "cmd_check", "warn_if_infeasible", "vehicle_line", "WARNING_SAMPLES"]

WARNING_SAMPLES = 4001
"""The warning of ``run``/``sweep`` thins the sample grid to this many samples (about 30 ms)."""


def _limits(text: str) -> tuple[float, float]:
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
    from quadfl.cli import _positive_float

    p = sub.add_parser(
        "check",
        help="feasibility verdict without simulating: rotor forces, tilt and body rate "
        "along the reference and over the transient from the initial error",
    )
    p.add_argument("scenario", help="built-in scenario name (see 'quadfl scenarios') or a TOML file")
    p.add_argument("--dt", type=_positive_float, help="override the step [s] (the sample grid)")
    p.add_argument("--duration", type=_positive_float, help="override the horizon [s]")
    p.add_argument(
        "--rotor-limits",
        type=_limits,
        metavar="LO,HI",
        help="rotor force limits [N] for every rotor, overriding the scenario's and the vehicle's",
    )
    p.set_defaults(func=cmd_check)


def cmd_check(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from quadfl.control.flatness import check_feasibility
    from quadfl.sim.scenarios import load_scenario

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
    return 0 if result.feasible else 1


def vehicle_line(scenario) -> str:
    """'vehicle crazyflie (m g = 0.2747 N, hover 0.06867 N per rotor)': the weight and what each
    rotor holds at hover, B^-1 (m g, 0, 0, 0), with significant digits."""
    from quadfl.control.flatness import scenario_params

    params = scenario_params(scenario)
    name = getattr(getattr(scenario, "vehicle", None), "name", None) or params.name
    f_h = [float(v) for v in params.hover_forces]
    hover = (
        f"hover {f_h[0]:.4g} N per rotor"
        if max(f_h) - min(f_h) <= 1e-12 * max(abs(v) for v in f_h)
        else ("hover [" + ", ".join(f"{v:.4g}" for v in f_h) + "] N")
    )
    return f"vehicle {name} (m g = {params.mass * params.g:.4g} N, {hover})"


def warn_if_infeasible(scenario, controller=None, *, what: str = "") -> str | None:
    """Print ``quadfl: warning: ...`` (one line, stderr) when ``scenario`` is infeasible for its rotor
    limits; returns the line (None when feasible or when the vehicle has no rotor limits).

    ``controller``: the controller that will fly (None: the paper's law). The closed-loop transient is
    predicted for the paper's exact law only; for another controller the reference alone decides.
    """
    from quadfl.control.flatness import check_feasibility, rotor_limits
    from quadfl.control.paper import FeedbackLinearizationController
    from quadfl.errors import QuadflError

    if rotor_limits(scenario)[0] is None:
        return None
    paper = controller is None or (
        isinstance(controller, FeedbackLinearizationController)
        and getattr(controller, "thrust_model", "exact") == "exact"
    )
    try:
        result = check_feasibility(scenario, transient=paper, max_samples=WARNING_SAMPLES)
    except QuadflError as exc:  # a non-finite vehicle or prediction: said, and the run decides
        text = str(exc).removeprefix(f"{scenario.name}: ")
        line = f"quadfl: warning: {what or scenario.name}: feasibility not checked: {text}"
    except Exception as exc:  # a warning must never stop a run
        line = f"quadfl: warning: feasibility check skipped ({type(exc).__name__}: {exc})"
    else:
        if result.feasible:
            return None
        line = f"quadfl: warning: {what or scenario.name}: {result.verdict()}"
    print(line, file=sys.stderr, flush=True)
    return line
