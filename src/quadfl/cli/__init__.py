"""The ``quadfl`` command.

Errors a user can cause (bad scenario, bad option, unwritable path) print one line
``quadfl: error: ...`` and exit 2, with no traceback. A run that fails midway (singular, diverged,
lost track) still writes its partial log and exits 1.

Every command runs inside :func:`quadfl.diagnostics.captured`: warnings of numpy, scipy and MuJoCo
never precede quadfl's own lines. On an error they are folded into its one line; a failed run's
MuJoCo warnings go into its failure message; otherwise they follow the output as
``quadfl: warning: ...`` lines. MuJoCo writes no ``MUJOCO_LOG.TXT``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from quadfl import __version__
from quadfl.errors import QuadflError
from quadfl.paths import check_output_dir, check_output_file

__all__ = ["main", "build_parser"]

EXIT_OK, EXIT_FAILED_RUN, EXIT_USAGE = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2, like every other input error
        self.exit(EXIT_USAGE, f"quadfl: error: {message}\n")


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be positive and finite, got {text!r}")
    return value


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


def cmd_run(args: argparse.Namespace) -> int:
    from quadfl.sim.log import ExitStatus
    from quadfl.sim.metrics import LOST_TRACK_LIMIT, format_summary
    from quadfl.sim.scenarios import load_scenario
    from quadfl.sim.simulate import simulate

    scenario = load_scenario(args.scenario).with_overrides(engine=args.engine, dt=args.dt, duration=args.duration)
    if args.vehicle:
        from quadfl.model.vehicle import vehicle_from_option

        scenario = scenario.with_vehicle(vehicle_from_option(args.vehicle))
    print_vehicle_notices(scenario)
    check_output_file(args.out, "--out")
    check_output_file(args.csv, "--csv")
    from quadfl.studies.report import prepare_outputs, write_outputs  # --video / --plot (issue 3)

    prepare_outputs(args, duration=scenario.duration)  # video size and length checked before simulating
    from quadfl.control import scenario_controller  # [controller], --controller-option
    from quadfl.sim.scenarios import parse_controller_options

    controller = scenario_controller(scenario, args.controller, parse_controller_options(args.controller_option))
    from quadfl.studies.check import warn_if_infeasible  # issue 11: one warning line when the rotors cannot fly it

    warn_if_infeasible(scenario, controller)
    log = simulate(
        scenario,
        controller=controller,
        progress=not args.quiet and sys.stderr.isatty(),
        max_position_error=LOST_TRACK_LIMIT,
    )
    cap = getattr(args, "captured", None)
    if log.status is not ExitStatus.COMPLETED and cap is not None:
        # MuJoCo's warnings of a failed run (a bad acceleration, say) belong to its reason.
        mj = [m for m in cap.messages if m.startswith("MuJoCo:")]
        if mj:
            cap.messages[:] = [m for m in cap.messages if m not in mj]
            log.metadata["message"] = f"{log.message} ({'; '.join(mj[:2])}{'; ...' if len(mj) > 2 else ''})"
    saved = []
    if args.out:
        saved.append(log.save(args.out))
    if args.csv:
        saved.append(log.save_csv(args.csv))
    print(format_summary(log))
    if log.n:
        saved.extend(write_outputs(log, args))
    for path in saved:
        print(f"  wrote {path}")
    if log.status is not ExitStatus.COMPLETED:
        print(f"quadfl: run failed: {log.message}", file=sys.stderr)
        return EXIT_FAILED_RUN
    return EXIT_OK


def cmd_reproduce(args: argparse.Namespace) -> int:
    import time

    from quadfl.studies.report import (  # videos, figures, report.html (issue 3)
        prepare_reproduce,
        start_figures,
        write_reproduce,
    )
    from quadfl.studies.reproduce import format_claims, reproduce

    prepare_reproduce(args)
    t0 = time.perf_counter()
    with start_figures(args.out) as figures:  # worker processes draw each figure once its runs are done
        rep = reproduce(
            engine=args.engine,
            cross_check=None if args.no_cross_check else ("analytic" if args.engine == "mujoco" else "mujoco"),
            progress=sys.stderr.isatty(),
            on_log=figures.add,
        )
        print("quadfl reproduce: 'Trajectory Tracking Control of a Quadrotor Using Feedback Linearization'")
        print(f"engine {args.engine}, quadfl {__version__}")
        print()
        print(format_claims(rep))
        print(f"wall time {time.perf_counter() - t0:.1f} s")
        if args.compare:
            from quadfl.studies.compare import run_comparison, write_report

            comp = run_comparison(engine=args.engine)
            paths = write_report(comp, Path(args.out) / "compare", video=False)
            print(
                f"comparison of {len(comp.controllers)} controllers on {len(comp.trajectories)} trajectories: {paths['csv'].parent}"
            )
        write_reproduce(rep, args, figures)
    return EXIT_OK if rep.all_hold else EXIT_FAILED_RUN


def cmd_scenarios(args: argparse.Namespace) -> int:
    from quadfl.sim.scenarios import builtin_names, load_scenario

    for name in builtin_names():
        sc = load_scenario(name)
        gains = getattr(getattr(sc, "gains", None), "name", None)
        print(f"{name:<18} {sc.duration:g} s, dt {sc.dt:g} s{f', gains {gains}' if gains else ''}: {sc.description}")
    return EXIT_OK


def cmd_compare(args: argparse.Namespace) -> int:
    from quadfl.studies.compare import (
        DEFAULT_CONTROLLERS,
        DEFAULT_SUITE,
        run_comparison,
        start_plot_workers,
        write_report,
    )

    controllers = [c for item in (args.controllers or DEFAULT_CONTROLLERS) for c in item.split(",") if c]
    suite = [s for item in (args.suite or DEFAULT_SUITE) for s in item.split(",") if s]
    check_output_dir(args.out, "--out")
    if args.video:
        from quadfl.viz.render import DEFAULT_SIZE, check_gl

        check_gl(DEFAULT_SIZE)  # compare's videos are drawn at the default size: check it before any run

    def report(r, wall):
        if not args.quiet:
            what = r.brief()  # significant digits (quadfl.studies.compare.RunSummary.brief)
            print(f"  {r.trajectory:<18} {r.controller:<14} {r.status:<9} {what}  ({wall:.1f} s)", flush=True)

    vehicle = None
    if args.vehicle:
        from quadfl.model.vehicle import vehicle_from_option

        vehicle = vehicle_from_option(args.vehicle)
    comp = run_comparison(
        controllers, suite, engine=args.engine, duration=args.duration, on_run=report, vehicle=vehicle
    )
    # The plots are drawn in worker processes started now: during the runs both cores are busy with
    # the batches, and workers started earlier only compete with them (measured slower).
    workers = start_plot_workers()
    paths = write_report(
        comp, args.out, video=args.video, progress=not args.quiet and sys.stderr.isatty(), workers=workers
    )
    print(f"compared {len(comp.controllers)} controllers on {len(comp.trajectories)} trajectories")
    for path in paths.values():
        print(f"  wrote {path}")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="quadfl", description="Validate quadrotor trajectory-tracking controllers (feedback linearization)."
    )
    parser.add_argument("--version", action="version", version=f"quadfl {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    run = sub.add_parser("run", help="run one scenario closed loop and print a summary")
    run.add_argument("scenario", help="built-in scenario name (see 'quadfl scenarios') or a TOML file")
    run.add_argument("--engine", choices=("mujoco", "analytic"), help="override the scenario's engine")
    run.add_argument("--out", metavar="FILE.npz", help="save the log as .npz")
    run.add_argument("--csv", metavar="FILE.csv", help="also save the log as CSV")
    run.add_argument("--dt", type=_positive_float, help="override the step [s]")
    run.add_argument("--duration", type=_positive_float, help="override the horizon [s]")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument(
        "--vehicle",
        metavar="PRESET|FILE.xml",
        help="fly this vehicle instead of the scenario's [vehicle] (paper, crazyflie, iris, or an MJCF)",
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
    from quadfl.studies.report import add_reproduce_options, add_video_options, render_command  # issue 3

    add_video_options(run)
    run.set_defaults(func=cmd_run)

    ren = sub.add_parser("render", help="render saved logs (one vehicle each) to an MP4")
    ren.add_argument("logs", nargs="+", metavar="LOG.npz", help="log(s) saved with 'quadfl run --out'")
    add_video_options(ren, video_required=True)
    ren.set_defaults(func=render_command)

    rep = sub.add_parser("reproduce", help="run the paper's simulations and check each claim")
    rep.add_argument("--engine", choices=("mujoco", "analytic"), default="mujoco")
    rep.add_argument("--no-cross-check", action="store_true", help="skip the second-engine comparison")
    add_reproduce_options(rep)
    rep.set_defaults(func=cmd_reproduce)

    cmp = sub.add_parser("compare", help="run several controllers on a trajectory suite; table, plots, videos")
    cmp.add_argument(
        "--controllers",
        nargs="+",
        metavar="NAME|FILE.py:CLASS",
        help="controllers (space or comma separated; default: paper small-angle se3 pid)",
    )
    cmp.add_argument(
        "--suite",
        nargs="+",
        metavar="SCENARIO",
        help="trajectories: built-in names or TOML files (default: sim1 sim2-cg1 and the suite-* built-ins)",
    )
    cmp.add_argument(
        "--out", required=True, metavar="DIR", help="folder for comparison.md, comparison.csv, plots/, videos/"
    )
    cmp.add_argument("--engine", choices=("mujoco", "analytic"), default="mujoco")
    cmp.add_argument("--duration", type=_positive_float, help="cap every trajectory's horizon [s]")
    cmp.add_argument(
        "--vehicle",
        metavar="PRESET|FILE.xml",
        help="fly every trajectory on this vehicle (default: each one's [vehicle])",
    )
    cmp.add_argument("--video", action="store_true", help="also render one MP4 per trajectory with all vehicles")
    cmp.add_argument("--quiet", action="store_true", help="no per-run lines")
    cmp.set_defaults(func=cmd_compare)

    lst = sub.add_parser("scenarios", help="list the built-in scenarios")
    lst.set_defaults(func=cmd_scenarios)

    from quadfl.cli.sweep import add_sweep_command  # issue 4: quadfl sweep

    add_sweep_command(sub)
    from quadfl.studies.check import add_check_command  # issue 11: quadfl check

    add_check_command(sub)
    return parser


_QUIET_WARNINGS = ("DeprecationWarning:", "PendingDeprecationWarning:", "ImportWarning:", "ResourceWarning:")
"""Warning categories Python hides from users by default: about libraries' code, not the user's input."""


def _user_warnings(cap) -> list[str]:
    """The captured messages that concern the user (not a library's deprecations)."""
    return [m for m in cap.messages if not m.startswith(_QUIET_WARNINGS)]


def _error_line(exc: QuadflError, cap) -> str:
    """The one error line, with the warnings caught on the way folded in (those the message does not
    already say), so that nothing precedes or follows it."""
    text = " ".join(str(exc).split())
    extra = [m for m in _user_warnings(cap) if m.split(": ", 1)[-1] not in text]
    if extra:
        more = len(extra) - 2
        text += f" ({'; '.join(extra[:2])}{f'; and {more} more' if more > 0 else ''})"
    return f"quadfl: error: {text}"


def _quiet_stdout() -> None:
    """Point stdout at /dev/null so the interpreter's final flush does not fail on a closed pipe."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


def main(argv: list[str] | None = None) -> int:
    from quadfl.diagnostics import captured

    parser = build_parser()
    args = parser.parse_args(argv)
    error = None
    with captured() as cap:  # Python warnings join cap.messages when it closes
        args.captured = cap
        try:
            code = args.func(args)
        except QuadflError as exc:
            error, code = exc, EXIT_USAGE
        except KeyboardInterrupt:
            print("quadfl: interrupted", file=sys.stderr)
            code = 130
        except BrokenPipeError:  # `quadfl check ... | head`: the reader left; nothing more to say
            _quiet_stdout()
            return 141
    if error is not None:  # one line, the warnings folded in
        print(_error_line(error, cap), file=sys.stderr)
        return code
    for message in _user_warnings(cap):  # after the command's own output
        print(f"quadfl: warning: {message}", file=sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())
