"""``quadfl compare``: several controllers on a trajectory suite; a table, error plots and videos."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from typing import Any

from quadfl.cli.common import EXIT_OK, positive_float

__all__ = ["add_compare_command", "cmd_compare"]


def add_compare_command(sub) -> None:
    """Register ``compare`` on the CLI's subparsers."""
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
    cmp.add_argument("--duration", type=positive_float, help="cap every trajectory's horizon [s]")
    cmp.add_argument(
        "--vehicle",
        metavar="PRESET|FILE.xml|FILE.toml",
        help="fly every trajectory on this vehicle (default: each one's [vehicle])",
    )
    cmp.add_argument(
        "--controller-option",
        action="append",
        metavar="CONTROLLER:KEY=VALUE",
        help="keyword argument of one controller's constructor (repeatable): CONTROLLER is a name or "
        "FILE.py:CLASS as given to --controllers (or its label, such as CLASS); VALUE is a TOML value: 3, 1e-6, "
        '[1, 2, 3], true, "text"; the other controllers are built without it',
    )
    cmp.add_argument("--video", action="store_true", help="also render one MP4 per trajectory with all vehicles")
    cmp.add_argument("--quiet", action="store_true", help="no per-run lines")
    cmp.set_defaults(func=cmd_compare)


def _split(items, default) -> list[str]:
    """Space- or comma-separated names."""
    return [name for item in (items or default) for name in item.split(",") if name]


def controller_options(items: Sequence[str] | None, controllers: Sequence[str]) -> dict[str, dict[str, Any]]:
    """``--controller-option CONTROLLER:KEY=VALUE`` items as keyword arguments per controller spec.

    CONTROLLER (what precedes the last ``:`` before the first ``=``: a ``FILE.py:CLASS`` keeps its own
    colon) is a spec of ``controllers`` or its label (:func:`quadfl.control.controller_label`, the
    class name of a FILE.py:CLASS); KEY=VALUE is parsed as ``quadfl run --controller-option`` parses
    it (:func:`quadfl.scenario.format.parse_controller_options`). A later KEY wins. Anything else is
    one line naming the item."""
    from quadfl.control import ControllerError, controller_label
    from quadfl.errors import did_you_mean
    from quadfl.scenario.format import parse_controller_options

    by_label: dict[str, list[str]] = {}
    for spec in controllers:
        by_label.setdefault(controller_label(spec), []).append(spec)
    out: dict[str, dict[str, Any]] = {}
    for item in items or ():
        head, eq, value = str(item).partition("=")
        who, colon, key = head.rpartition(":")
        who, key = who.strip(), key.strip()
        if not eq or not colon or not who or not key:
            raise ControllerError(f"--controller-option: expected CONTROLLER:KEY=VALUE, got {item!r}")
        if who in controllers:
            spec = who
        elif len(by_label.get(who, ())) == 1:
            spec = by_label[who][0]
        elif who in by_label:
            raise ControllerError(
                f"--controller-option {who}: names {len(by_label[who])} controllers "
                f"({', '.join(by_label[who])}); write the one meant as given to --controllers"
            )
        else:
            raise ControllerError(
                f"--controller-option {who}: not among the compared controllers; "
                f"{did_you_mean(who, sorted(set(controllers) | set(by_label)), 'controllers')}"
            )
        out.setdefault(spec, {}).update(parse_controller_options([f"{key}={value}"], f"--controller-option {who}"))
    return out


def cmd_compare(args: argparse.Namespace) -> int:
    from quadfl.paths import check_output_dir
    from quadfl.studies.compare import (
        DEFAULT_CONTROLLERS,
        DEFAULT_SUITE,
        run_comparison,
        start_plot_workers,
        write_report,
    )

    controllers = _split(args.controllers, DEFAULT_CONTROLLERS)
    suite = _split(args.suite, DEFAULT_SUITE)
    options = controller_options(args.controller_option, controllers)
    check_output_dir(args.out, "--out")
    if args.video:
        from quadfl.viz.render import DEFAULT_SIZE, check_gl

        check_gl(DEFAULT_SIZE)  # compare's videos are drawn at the default size: check it before any run

    # the per-run lines' columns as wide as the longest trajectory and controller label (a file's stem,
    # a class name; two that collide get a few characters more, which the margin takes)
    from pathlib import Path

    from quadfl.control import controller_label

    width = min(40, max(18, *(len(Path(name).stem) + 3 for name in suite)))
    cwidth = min(40, max(14, *(len(controller_label(spec)) + 3 for spec in controllers)))

    def report(r, wall):
        if not args.quiet:
            what = r.brief()  # significant digits (quadfl.studies.compare.RunSummary.brief)
            print(f"  {r.trajectory:<{width}} {r.controller:<{cwidth}} {r.status:<9} {what}", flush=True)

    vehicle = None
    if args.vehicle:
        from quadfl.model.vehicle import vehicle_from_option

        vehicle = vehicle_from_option(args.vehicle)
    t0 = time.perf_counter()
    comp = run_comparison(
        controllers,
        suite,
        engine=args.engine,
        duration=args.duration,
        on_run=report,
        vehicle=vehicle,
        options=options,
    )
    simulated = time.perf_counter() - t0
    # The plots are drawn in worker processes started now: during the runs both cores are busy with
    # the batches, and workers started earlier only compete with them (measured slower).
    workers = start_plot_workers()
    paths = write_report(
        comp, args.out, video=args.video, progress=not args.quiet and sys.stderr.isatty(), workers=workers
    )
    print(
        f"compared {len(comp.controllers)} controllers on {len(comp.trajectories)} trajectories: "
        f"simulations {simulated:.1f} s, report {time.perf_counter() - t0 - simulated:.1f} s (wall clock)"
    )
    for path in paths.values():
        print(f"  wrote {path}")
    return EXIT_OK
