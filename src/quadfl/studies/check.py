"""Feasibility in words: the vehicle line of ``quadfl check`` (:mod:`quadfl.cli.check`) and
:func:`warn_if_infeasible`, the one-line form that ``quadfl run`` and ``quadfl sweep`` print before
simulating, when the vehicle has rotor limits and the scenario is infeasible.

The verdict itself is :func:`quadfl.control.flatness.check_feasibility`, computed only when the vehicle
has rotor limits (a vehicle without them is never warned about, and costs no linear algebra).
"""

from __future__ import annotations

import sys

__all__ = ["warn_if_infeasible", "brief_verdict", "vehicle_line", "WARNING_SAMPLES"]

WARNING_SAMPLES = 4001
"""The warning of ``run``/``sweep`` thins the sample grid to this many samples (about 30 ms)."""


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


def brief_verdict(result) -> str:
    """An infeasible :class:`~quadfl.control.flatness.Feasibility` in a few words: what leaves the
    rotor limits, when, and the cause; the forces, rotors and limits are in its full
    :meth:`~quadfl.control.flatness.Feasibility.verdict`. 'infeasible: the commands leave the rotor
    limits for t in [0.238, 0.500] s, from the initial error'."""
    violations = result.closed_loop_violations if result.closed_loop is not None else result.reference_violations
    what = []
    forces = [v for v in violations if v.kind != "singular"]
    if forces:
        a, b = min(v.first for v in forces), max(v.last for v in forces)
        when = f"t = {a:.3f} s" if a == b else f"t in [{a:.3f}, {b:.3f}] s"
        what.append(f"the commands leave the rotor limits for {when}")
    what += [f"the law is singular at t = {v.time:.3f} s" for v in violations if v.kind == "singular"]
    causes = []
    if result.hover:
        causes.append(f"the vehicle {result.hover}")
    if "initial transient" in result.causes:
        causes.append("from the initial error")
    if "reference" in result.causes or result.closed_loop is None:
        causes.append("along the reference itself")
    return (
        "infeasible: "
        + (" and ".join(what) or "beyond the rotor limits")
        + (f", {' and '.join(causes)}" if causes else "")
    )


def warn_if_infeasible(
    scenario, controller=None, *, what: str = "", verbose: bool = False, hint: str = ""
) -> str | None:
    """Print ``quadfl: warning: ...`` (one line, stderr) when ``scenario`` is infeasible for its rotor
    limits; returns the line (None when feasible or when the vehicle has no rotor limits).

    ``controller``: the controller that will fly (None: the paper's law). The closed-loop transient is
    predicted for the paper's exact law only; for another controller the reference alone decides.
    The line says what and when (:func:`brief_verdict`) and ``hint`` where the numbers are (default:
    ``quadfl check``); with ``verbose`` it is the full verdict, with the forces, rotors and limits.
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
        if verbose:
            line = f"quadfl: warning: {what or scenario.name}: {result.verdict()}"
        else:
            line = (
                f"quadfl: warning: {what or scenario.name}: {brief_verdict(result)} "
                f"({hint or 'quadfl check gives the numbers'})"
            )
    print(line, file=sys.stderr, flush=True)
    return line
