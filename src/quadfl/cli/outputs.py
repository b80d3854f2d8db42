"""The video and figure options of ``quadfl run`` and ``quadfl render``: --video, --camera, --fps,
--size, --plot.

The renderer (:mod:`quadfl.viz.render`, which opens OpenGL) and the figures (:mod:`quadfl.viz.plots`,
matplotlib) are imported only when an option asks for them; the defaults come from the light
:mod:`quadfl.viz.defaults`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from quadfl.viz.defaults import CAMERAS, DEFAULT_FPS, DEFAULT_SIZE

__all__ = ["add_video_options", "prepare_outputs", "write_outputs", "DEFAULT_SIZE_TEXT"]

DEFAULT_SIZE_TEXT = f"{DEFAULT_SIZE[0]}x{DEFAULT_SIZE[1]}"
"""--size's default as the option writes it."""


def add_video_options(parser: argparse.ArgumentParser, *, video_required: bool = False, plot: bool = True) -> None:
    """--video, --camera, --fps, --size (and --plot) on a ``quadfl`` sub-command."""
    parser.add_argument("--video", metavar="OUT.mp4", required=video_required, help="render an H.264 MP4 of the run")
    parser.add_argument(
        "--camera",
        choices=CAMERAS,
        default="chase",
        help="chase (follows the vehicle, default) or wide (fixed, whole path)",
    )
    parser.add_argument("--fps", type=float, default=DEFAULT_FPS, help=f"video frame rate (default {DEFAULT_FPS:g})")
    parser.add_argument(
        "--size", default=DEFAULT_SIZE_TEXT, help=f"video WIDTHxHEIGHT, even (default {DEFAULT_SIZE_TEXT})"
    )
    if plot:
        parser.add_argument("--plot", metavar="DIR", help="write the run's figures (PNG and SVG) into DIR")


def prepare_outputs(args: argparse.Namespace, duration: float | None = None) -> None:
    """Validate --video/--size/--fps/--plot and start a GL context, before any simulation.

    With --video: the path is writable, a renderer opens at the requested size on a model whose
    off-screen buffer is that size (as every video model gets, whatever the vehicle), and, given the
    run's ``duration`` [s], the video's frame count is within :data:`quadfl.viz.render.MAX_FRAMES`.
    Without --video, --size and --fps are checked only where they differ from their defaults (the
    renderer is not imported for a run that draws nothing). Stores the parsed size on
    ``args.video_size``. Raises a one-line :class:`~quadfl.errors.QuadflError`.
    """
    from quadfl.paths import check_output_dir

    args.video_size = DEFAULT_SIZE
    if getattr(args, "plot", None):
        check_output_dir(args.plot, "--plot")
    video = getattr(args, "video", None)
    if not video and args.size == DEFAULT_SIZE_TEXT and args.fps == DEFAULT_FPS:
        return
    from quadfl.viz.render import check_fps, check_frames, check_gl, check_video_path, parse_size

    args.video_size = parse_size(args.size)
    check_fps(args.fps)
    if video:
        check_video_path(video)
        if duration is not None:
            check_frames(duration, args.fps, "the run")
        check_gl(args.video_size)


def write_outputs(logs, args: argparse.Namespace, labels: Sequence[str] | None = None) -> list[Path]:
    """The video (one vehicle per log) and the figures (of the first log) that ``args`` asks for."""
    if not isinstance(logs, list | tuple):
        logs = [logs]
    written: list[Path] = []
    if getattr(args, "plot", None):
        written.extend(_write_figures(logs, args.plot))
    if getattr(args, "video", None):
        from quadfl.viz.render import render_video

        result = render_video(
            list(logs),
            args.video,
            camera=args.camera,
            fps=args.fps,
            size=args.video_size,
            labels=labels,
            progress=sys.stderr.isatty(),
        )
        written.append(result.path)
    return written


def _write_figures(logs: Sequence, folder: str) -> list[Path]:
    """Each log's run figures (by what differs, when several) and the figures comparing them."""
    from quadfl.viz.plots import run_figures, run_labels, several_run_figures

    written: list[Path] = []
    plot_labels = run_labels(logs) if len(logs) > 1 else [None]
    for i, log in enumerate(logs):
        stem = str(log.metadata.get("scenario", "run")) + (f"-{i + 1}" if len(logs) > 1 else "")
        for paths in run_figures(log, folder, stem, label=plot_labels[i]).values():
            written.extend(paths)
    if len(logs) > 1:
        for paths in several_run_figures(logs, folder).values():
            written.extend(paths)
    return written
