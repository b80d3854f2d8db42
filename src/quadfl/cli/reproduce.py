"""``quadfl reproduce``: the paper's simulations, each claim checked; figures, videos and report.html."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from quadfl.cli.common import EXIT_FAILED_RUN, EXIT_OK
from quadfl.cli.outputs import DEFAULT_SIZE_TEXT
from quadfl.viz.defaults import DEFAULT_FPS

__all__ = ["add_reproduce_command", "cmd_reproduce"]


def add_reproduce_command(sub) -> None:
    """Register ``reproduce`` on the CLI's subparsers."""
    rep = sub.add_parser("reproduce", help="run the paper's simulations and check each claim")
    rep.add_argument("--engine", choices=("mujoco", "analytic"), default="mujoco")
    rep.add_argument("--no-cross-check", action="store_true", help="skip the second-engine comparison")
    rep.add_argument(
        "--out", metavar="DIR", default="videos", help="folder for the MP4s, figures/ and report.html (default videos/)"
    )
    rep.add_argument("--no-video", action="store_true", help="skip rendering (figures and report only)")
    rep.add_argument(
        "--compare",
        action="store_true",
        help="also run quadfl compare (every controller on the suite, no videos) into OUT/compare and link it",
    )
    rep.add_argument("--fps", type=float, default=DEFAULT_FPS, help=f"video frame rate (default {DEFAULT_FPS:g})")
    rep.add_argument("--size", default=DEFAULT_SIZE_TEXT, help="video WIDTHxHEIGHT, even")
    rep.set_defaults(func=cmd_reproduce)


def _prepare(args: argparse.Namespace) -> None:
    """Before the simulations: the output folder is writable, the video options valid, GL starts."""
    from quadfl.paths import check_output_dir
    from quadfl.viz.render import check_fps, check_gl, parse_size

    check_output_dir(args.out)
    args.video_size = parse_size(args.size)
    check_fps(args.fps)
    if not args.no_video:
        check_gl(args.video_size)


def _write(rep, args: argparse.Namespace, figures) -> None:
    """Write the artefacts (``figures``: the :func:`~quadfl.studies.report.start_figures` fed the runs)
    and print where they are."""
    from quadfl.studies.report import write_reproduction

    t0 = time.perf_counter()
    art = write_reproduction(
        rep,
        args.out,
        video=not args.no_video,
        fps=args.fps,
        size=args.video_size,
        progress=sys.stderr.isatty(),
        figures=figures,
    )
    total = time.perf_counter() - t0
    parts = []
    if "videos" in art.seconds:
        parts.append(f"videos {art.seconds['videos']:.1f} s")
    figures_s = art.seconds.get("figures", 0.0)  # drawn in workers while the videos render: the wait after them
    parts.append(f"figures {'beyond the videos ' if 'videos' in art.seconds else ''}{figures_s:.1f} s")
    what = "report with videos and figures" if art.videos else "report with figures"
    print(
        f"report {art.report} ({len(art.figures)} figures in {art.out_dir / 'figures'}, "
        f"{len(art.videos)} videos in {art.out_dir})"
    )
    print(f"{what}: {total:.1f} s in all ({', '.join(parts)})")


def _compare(args: argparse.Namespace) -> None:
    """``--compare``: every controller on the suite, no videos, into OUT/compare."""
    from quadfl.studies.compare import run_comparison, write_report

    comp = run_comparison(engine=args.engine)
    paths = write_report(comp, Path(args.out) / "compare", video=False)
    print(
        f"comparison of {len(comp.controllers)} controllers on {len(comp.trajectories)} trajectories: {paths['csv'].parent}"
    )


def cmd_reproduce(args: argparse.Namespace) -> int:
    from quadfl import __version__
    from quadfl.studies.report import start_figures
    from quadfl.studies.reproduce import format_claims, reproduce

    _prepare(args)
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
        print(f"simulations ({len(rep.seconds)} runs) and claims: {time.perf_counter() - t0:.1f} s")
        if args.compare:
            _compare(args)
        _write(rep, args, figures)
    return EXIT_OK if rep.all_hold else EXIT_FAILED_RUN
