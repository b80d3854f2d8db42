"""``quadfl run SCENARIO``: one scenario closed loop, a summary, and the log, video and figures asked for.

The renderer, the figures and the feasibility check's linear algebra are imported only when the
options or the scenario need them.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from contextlib import contextmanager

from quadfl.cli.common import EXIT_FAILED_RUN, EXIT_OK, add_scenario_argument, positive_float
from quadfl.cli.outputs import add_video_options

__all__ = ["add_run_command", "cmd_run", "print_vehicle_notices"]


def add_run_command(sub) -> None:
    """Register ``run`` on the CLI's subparsers."""
    run = sub.add_parser("run", help="run one scenario closed loop and print a summary")
    add_scenario_argument(run)
    run.add_argument("--engine", choices=("mujoco", "analytic"), help="override the scenario's engine")
    run.add_argument("--out", metavar="FILE.npz", help="save the log as .npz")
    run.add_argument("--csv", metavar="FILE.csv", help="also save the log as CSV")
    run.add_argument("--dt", type=positive_float, help="override the step [s]")
    run.add_argument("--duration", type=positive_float, help="override the horizon [s]")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument(
        "--verbose",
        action="store_true",
        help="warnings in full: an infeasibility warning gives the forces, rotors and limits (as quadfl check)",
    )
    run.add_argument(
        "--vehicle",
        metavar="PRESET|FILE.xml|FILE.toml",
        help="fly this vehicle instead of the scenario's [vehicle] (paper, crazyflie, iris, an MJCF, or a TOML file "
        "with a [vehicle] table, as quadfl identify writes)",
    )
    run.add_argument(
        "--controller",
        metavar="NAME|FILE.py:CLASS",
        help="controller: paper (default), small-angle, se3, pid, or a user class built as CLASS(params=, gains=)",
    )
    run.add_argument(
        "--controller-option",
        action="append",
        metavar="KEY=VALUE",
        help="keyword argument of the controller's constructor (repeatable; VALUE is a TOML value: "
        '3, 1e-6, [1, 2, 3], true, "text"); updates the scenario\'s [controller] options',
    )
    add_video_options(run)
    run.set_defaults(func=cmd_run, renders=lambda args: bool(args.video))  # without --video: no OpenGL


def print_vehicle_notices(scenario) -> None:
    """One line per notice of an imported vehicle (fluid forces or contacts turned off)."""
    for vehicle in {id(v): v for v in (scenario.vehicle, scenario.plant) if v is not None}.values():
        for notice in vehicle.notices:
            print(f"quadfl: notice: {notice}", file=sys.stderr)
        if not vehicle.cross_validated:
            print(
                f"quadfl: notice: {vehicle.name} keeps its fluid forces/contacts: this run is not cross-validated "
                "against the analytic model",
                file=sys.stderr,
            )


def _prepare(args: argparse.Namespace):
    """The scenario with the options applied and its controller, every output checked: before simulating."""
    from quadfl.cli.outputs import prepare_outputs
    from quadfl.control import scenario_controller
    from quadfl.paths import check_output_file
    from quadfl.scenario.format import load_scenario, parse_controller_options
    from quadfl.studies.check import warn_if_infeasible

    # whether the file may leave gains out is decided for the controller flown (--controller), not the file's
    scenario = load_scenario(args.scenario, controller=args.controller).with_overrides(
        engine=args.engine, dt=args.dt, duration=args.duration
    )
    if args.vehicle:
        from quadfl.model.vehicle import vehicle_from_option

        scenario = scenario.with_vehicle(vehicle_from_option(args.vehicle))
    print_vehicle_notices(scenario)
    check_output_file(args.out, "--out")
    check_output_file(args.csv, "--csv")
    prepare_outputs(args, duration=scenario.duration)  # video size and length checked before simulating
    cli_options = parse_controller_options(args.controller_option) if args.controller_option else {}
    with naming_file(args.scenario):  # the file's [controller] options, the gains a class requires
        controller = scenario_controller(scenario, args.controller, cli_options)
    # one warning line when the rotors cannot fly it (the numbers with --verbose)
    warn_if_infeasible(scenario, controller, verbose=args.verbose, hint="--verbose gives the numbers")
    return scenario, controller


_FILE_KEYS = ("gains", "controller.", "requirement")
"""Starts of the messages of errors found after the file was parsed that concern its keys."""


@contextmanager
def naming_file(scenario: str) -> Iterator[None]:
    """Errors about the scenario file's keys found after it was parsed (its ``[controller]`` options, a
    class that requires its ``gains``, a ``[[requirement]]`` formula) name the file, as the parser's do
    (:func:`quadfl.scenario.format.name_source`); a built-in's are left as they are."""
    from quadfl.errors import QuadflError
    from quadfl.scenario.format import builtin_names, name_source

    try:
        yield
    except QuadflError as exc:
        text = exc.args[0] if exc.args and isinstance(exc.args[0], str) else None
        if text is None or not text.startswith(_FILE_KEYS) or scenario in builtin_names():
            raise
        text = text.replace(" in the scenario", f" in {scenario}", 1)
        exc.args = (name_source(text, scenario), *exc.args[1:])
        raise


def _fold_mujoco_warnings(log, cap) -> None:
    """MuJoCo's warnings of a failed run (a bad acceleration, say) belong to its reason, not to later lines."""
    mj = [m for m in cap.messages if m.startswith("MuJoCo:")]
    if mj:
        cap.messages[:] = [m for m in cap.messages if m not in mj]
        log.metadata["message"] = f"{log.message} ({'; '.join(mj[:2])}{'; ...' if len(mj) > 2 else ''})"


def cmd_run(args: argparse.Namespace) -> int:
    from quadfl.cli.outputs import write_outputs
    from quadfl.log import ExitStatus
    from quadfl.sim.metrics import LOST_TRACK_LIMIT, format_summary
    from quadfl.sim.run.simulate import simulate

    scenario, controller = _prepare(args)
    requirements = []
    if scenario.requirements:  # [[requirement]]: parsed (one-line errors) before simulating
        from quadfl.verify.stl import parse_requirement

        with naming_file(args.scenario):
            requirements = [parse_requirement(name, formula) for name, formula in scenario.requirements]
        from quadfl.verify.verdict import check_requirements

        check_requirements(requirements, scenario.dt)  # a window that holds no sample: one line now
    log = simulate(
        scenario,
        controller=controller,
        progress=not args.quiet and sys.stderr.isatty(),
        max_position_error=LOST_TRACK_LIMIT,
    )
    cap = getattr(args, "captured", None)
    if log.status is not ExitStatus.COMPLETED and cap is not None:
        _fold_mujoco_warnings(log, cap)
    saved = []
    if args.out:
        saved.append(log.save(args.out))
    if args.csv:
        saved.append(log.save_csv(args.csv))
    print(format_summary(log))
    if requirements and log.n:  # each requirement's robustness on this run, exactly (repr)
        from quadfl.verify.verdict import evaluate_log, requirement_line

        evaluated = evaluate_log(requirements, log)
        for req, rho, witness in evaluated:
            print(requirement_line(req, rho, witness))
        if getattr(args, "video", None):  # the video shows each requirement and what decides it
            from quadfl.cli.render import requirement_marks
            from quadfl.viz.defaults import REQUIREMENT_MARKS_KEY

            log.metadata[REQUIREMENT_MARKS_KEY] = requirement_marks(evaluated, log)
    if log.n:
        saved.extend(write_outputs(log, args))
    for path in saved:
        print(f"  wrote {path}")
    if log.status is not ExitStatus.COMPLETED:
        print(f"quadfl: run failed: {log.message}", file=sys.stderr)
        return EXIT_FAILED_RUN
    return EXIT_OK
