"""``quadfl sweep SPEC.toml --out DIR [--threads K] [--scheduler tcp://HOST:PORT]``: a Monte Carlo
sweep of batched runs (:mod:`quadfl.studies.sweep`). Nothing heavy is imported until the command runs.
"""

from __future__ import annotations

import argparse
import sys

from quadfl.cli.common import EXIT_OK, thread_count

__all__ = ["add_sweep_command", "cmd_sweep"]


def add_sweep_command(sub) -> None:
    """Register the ``sweep`` subcommand on the CLI's subparsers."""
    p = sub.add_parser("sweep", help="Monte Carlo sweep: N batched runs with sampled parameters, table and plots")
    p.add_argument("spec", metavar="SPEC.toml", help="sweep spec (see quadfl.studies.sweep)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder: runs.csv, summary.txt, plots")
    p.add_argument(
        "--threads", type=thread_count, help="mujoco.batch threads per task (default: all CPUs in-process, 1 on Dask)"
    )
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run the chunks as tasks on this Dask scheduler")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_sweep)


def cmd_sweep(args: argparse.Namespace) -> int:
    from quadfl.paths import check_output_dir
    from quadfl.studies.sweep import format_summary, load_spec, run_sweep, write_outputs

    spec = load_spec(args.spec)
    from quadfl.sim.run.batch import batch_mode
    from quadfl.studies.check import warn_if_infeasible  # the nominal scenario's feasibility, one line
    from quadfl.studies.sweep import make_sweep_controller

    controller = make_sweep_controller(spec.controller_ref, spec.scenario)
    warn_if_infeasible(spec.scenario, controller, what=f"nominal {spec.scenario.name}")
    if batch_mode(controller) == "per-simulation":
        print(
            f"quadfl: notice: controller {spec.controller} has no batched step (batched = True): the sweep runs its "
            f"{spec.n} simulations one after another, slower than a batch",
            file=sys.stderr,
        )
    out = check_output_dir(args.out, "--out")
    if args.threads == 0:
        args.threads = None if args.scheduler is None else 0
    res = run_sweep(
        spec, threads=args.threads, scheduler=args.scheduler, progress=not args.quiet and sys.stderr.isatty()
    )
    paths = write_outputs(res, out, plots=not args.no_plots)
    print(format_summary(res))
    for path in paths:
        print(f"  wrote {path}")
    return EXIT_OK
