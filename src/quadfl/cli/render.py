"""``quadfl render LOG.npz [LOG2.npz ...] --video OUT.mp4``: replay saved logs (either engine), one
vehicle per log; and what a video shows of a run's requirements (:func:`requirement_marks`)."""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence

from quadfl.cli.common import EXIT_OK
from quadfl.cli.outputs import add_video_options

__all__ = ["add_render_command", "cmd_render", "requirement_marks"]

TRACE_POINTS = 2000
"""Samples of a deciding signal handed to the video's time strip (evenly chosen, and the deciding one)."""


def add_render_command(sub) -> None:
    """Register ``render`` on the CLI's subparsers."""
    ren = sub.add_parser("render", help="render saved logs (one vehicle each) to an MP4")
    ren.add_argument("logs", nargs="+", metavar="LOG.npz", help="log(s) saved with 'quadfl run --out'")
    add_video_options(ren, video_required=True)
    ren.set_defaults(func=cmd_render)


def cmd_render(args: argparse.Namespace) -> int:
    from quadfl.cli.outputs import prepare_outputs, write_outputs
    from quadfl.log import load_log

    prepare_outputs(args)
    logs = [load_log(p) for p in args.logs]
    for path in write_outputs(logs, args):
        print(f"  wrote {path}")
    return EXIT_OK


def requirement_marks(evaluated: Sequence, log) -> list[dict]:
    """What the video shows of each requirement evaluated on ``log``
    (:func:`quadfl.verify.verdict.evaluate_log`'s (requirement, robustness, witness) triples), as the
    log metadata entry :data:`quadfl.viz.render.REQUIREMENT_MARKS_KEY` reads (plain numbers, lists, text).

    Per requirement: name and formula as written, the verdict, the robustness to 4 significant digits
    in the unit the formula wrote in its deciding predicate (``-140.1 cm`` for ``e_p <= 50 cm``; the
    SI unit where it wrote none: :func:`quadfl.verify.verdict.robustness_text`), the log time of the
    deciding sample, the deciding predicate as written, and the
    trace the time strip plots: the predicate's signal side over the run with its constant as the
    threshold (``e_p`` against 50 cm), or the predicate's margin against 0 where both sides are signals.
    """
    import numpy as np

    from quadfl.verify.monitor import robustness_trace
    from quadfl.verify.signals import log_signals
    from quadfl.verify.stl import Const, signals_of, to_text
    from quadfl.verify.verdict import display_unit, format_robustness, predicate_text, robustness_text

    t = np.asarray(log.t, dtype=float)
    dt = float(log.metadata.get("dt") or (t[1] - t[0] if len(t) > 1 else 1.0))
    out = []
    for req, rho, witness in evaluated:
        pred = witness.predicate
        mark: dict = {"name": req.name, "formula": req.formula, "passed": bool(rho >= 0)}
        if pred is None:
            mark["robustness"] = format_robustness(float(rho), None)
            out.append(mark)
            continue
        shown, factor = display_unit(pred)
        unit = shown if shown and shown != "-" else ""
        mark["robustness"] = robustness_text(float(rho), pred)
        k = int(witness.index)
        mark["time"] = float(t[k]) if 0 <= k < len(t) else float(witness.time)
        margin = robustness_trace(pred, log_signals(log, signals_of(pred)), dt)[0]
        below = pred.op in ("<", "<=")  # margin = right - left; else left - right
        if isinstance(pred.right, Const) and not isinstance(pred.left, Const):
            side, c = pred.left, float(pred.right.value)
            trace = c - margin if below else c + margin
        elif isinstance(pred.left, Const) and not isinstance(pred.right, Const):
            side, c = pred.right, float(pred.left.value)
            trace = c + margin if below else c - margin
        else:
            side, c, trace = None, 0.0, margin
        n = len(trace)
        chosen = np.linspace(0, n - 1, min(n, TRACE_POINTS)).astype(int)
        keep = np.unique(np.append(chosen, k) if 0 <= k < n else chosen)
        keep = keep[keep < len(t)]
        values = trace[keep] / factor
        mark.update(
            predicate=predicate_text(pred),
            signal=to_text(side) if side is not None else f"margin of ({to_text(pred)})",
            unit=unit,
            trace_t=[float(x) for x in t[keep]],
            trace=[float(x) if math.isfinite(float(x)) else float("nan") for x in values],
            threshold=c / factor,
        )
        out.append(mark)
    return out
