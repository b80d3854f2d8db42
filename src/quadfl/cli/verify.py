"""``quadfl verify CAMPAIGN.toml [--out DIR] [--junit FILE] [--threads K] [--scheduler tcp://HOST:PORT]
[--quiet]``: a verdict per requirement x scenario x controller (:mod:`quadfl.verify`).

With ``--scheduler`` each batch (a chunk, a generation) runs as tasks on that Dask scheduler's workers,
with the same verdict as in-process; an address that does not answer is one line (exit 2).

Exit status 0 when every requirement passes, 1 when any fails, 2 for bad input (one line), 130 when
the search was interrupted before any requirement failed (the verdict is incomplete, not a pass). Ctrl-C stops the search cleanly: what was found so
far is judged and written, and the verdict says it was interrupted.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from quadfl.cli.common import EXIT_FAILED_RUN, EXIT_OK, thread_count

__all__ = ["add_verify_command", "cmd_verify"]

EXIT_FAIL = EXIT_FAILED_RUN
"""Exit status when a requirement fails (1)."""
EXIT_INTERRUPTED = 130
"""Exit status of a Ctrl-C'd search that found no failure (as :func:`quadfl.cli.main` for an interrupt)."""


def add_verify_command(sub) -> None:
    """Register the ``verify`` subcommand on the CLI's subparsers."""
    p = sub.add_parser(
        "verify", help="judge requirements (STL) over scenarios and an envelope: PASS/FAIL, worst case, counterexamples"
    )
    p.add_argument("campaign", metavar="CAMPAIGN.toml", help="campaign file, or a built-in campaign's name")
    p.add_argument(
        "--out", default="verdict", metavar="DIR", help="output folder: verdict.json/.md/.html, counterexamples"
    )
    p.add_argument("--junit", metavar="FILE.xml", help="also write JUnit XML (one testcase per requirement)")
    p.add_argument(
        "--threads",
        type=thread_count,
        help="mujoco.batch threads per batch (default, or 0: all CPUs in-process, 1 on Dask)",
    )
    p.add_argument(
        "--scheduler", metavar="tcp://HOST:PORT", help="run each batch's simulations as tasks on this Dask scheduler"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_verify)


class _Progress:
    """A tqdm bar over the simulations of the campaign, advanced per generation or chunk."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.bar: Any = None

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        if self.bar is None:
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit="sim", desc="verify", file=sys.stderr, leave=False)
        if total != self.bar.total:
            self.bar.total = total
        self.bar.update(done - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


@contextmanager
def _first_ctrl_c_stops() -> Iterator[threading.Event]:
    """The first Ctrl-C sets the event (the search ends after the batch it is in, keeping what it found);
    a second one interrupts that batch at once (the search still keeps the finished batches)."""
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    def handler(signum, frame):
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()
        print("quadfl: stopping after this batch (Ctrl-C again to stop now)", file=sys.stderr)

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield stop
    finally:
        signal.signal(signal.SIGINT, previous)


def cmd_verify(args: argparse.Namespace) -> int:
    from pathlib import Path

    from quadfl.paths import check_output_dir, check_output_file
    from quadfl.verify.campaign import load_campaign

    campaign = load_campaign(args.campaign)  # a file or a built-in name; one-line errors
    out = check_output_dir(args.out, "--out")  # checked before any simulation
    check_output_file(args.junit, "--junit")
    from quadfl.verify.search import run_campaign
    from quadfl.verify.verdict import all_passed, format_robustness, predicate_unit, write_junit, write_verdict

    progress = _Progress(not args.quiet and sys.stderr.isatty())
    with _first_ctrl_c_stops() as stop:
        try:
            result = run_campaign(
                campaign, threads=args.threads or None, progress=progress, stop=stop, scheduler=args.scheduler
            )
        finally:
            progress.close()
    paths = write_verdict(result, out)
    if args.junit:
        paths.append(write_junit(result, args.junit))
    for f in result.findings:
        unit = predicate_unit(f.witness.predicate if f.witness is not None else None)
        where = ""
        if not f.passed and f.witness is not None and f.witness.predicate is not None:
            where = f" at t = {f.witness.time:.4g} s on {f.witness.text}"
        print(
            f"{'PASS' if f.passed else 'FAIL'}  {f.requirement} | {f.scenario} | {Path(f.controller).name}: "
            f"robustness {format_robustness(float(f.robustness), unit)}{where} ({f.simulations} simulations)"
        )
    if result.interrupted:
        print("quadfl: interrupted: the verdict covers what was found before Ctrl-C", file=sys.stderr)
    for path in paths:
        print(f"  wrote {path}")
    if any(not f.passed for f in result.findings):
        return EXIT_FAIL
    return EXIT_INTERRUPTED if result.interrupted or not all_passed(result) else EXIT_OK
