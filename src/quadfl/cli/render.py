"""``quadfl render LOG.npz [LOG2.npz ...] --video OUT.mp4``: replay saved logs (either engine), one
vehicle per log."""

from __future__ import annotations

import argparse

from quadfl.cli.common import EXIT_OK
from quadfl.cli.outputs import add_video_options

__all__ = ["add_render_command", "cmd_render"]


def add_render_command(sub) -> None:
    """Register ``render`` on the CLI's subparsers."""
    ren = sub.add_parser("render", help="render saved logs (one vehicle each) to an MP4")
    ren.add_argument("logs", nargs="+", metavar="LOG.npz", help="log(s) saved with 'quadfl run --out'")
    add_video_options(ren, video_required=True)
    ren.set_defaults(func=cmd_render)


def cmd_render(args: argparse.Namespace) -> int:
    from quadfl.cli.outputs import prepare_outputs, write_outputs
    from quadfl.sim.log import load_log

    prepare_outputs(args)
    logs = [load_log(p) for p in args.logs]
    for path in write_outputs(logs, args):
        print(f"  wrote {path}")
    return EXIT_OK
