"""``quadfl compare``: several controllers on a trajectory suite; a table, error plots and videos."""

from __future__ import annotations

import argparse
import sys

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
        metavar="PRESET|FILE.xml",
        help="fly every trajectory on this vehicle (default: each one's [vehicle])",
    )
    cmp.add_argument("--video", action="store_true", help="also render one MP4 per trajectory with all vehicles")
    cmp.add_argument("--quiet", action="store_true", help="no per-run lines")
    cmp.set_defaults(func=cmd_compare)


def _split(items, default) -> list[str]:
    """Space- or comma-separated names."""
    return [name for item in (items or default) for name in item.split(",") if name]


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
