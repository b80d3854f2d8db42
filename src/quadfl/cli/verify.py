"""``quadfl verify CAMPAIGN.toml [--flights FLIGHT ...] [--out DIR] [--junit FILE] [--threads K]
[--scheduler tcp://HOST:PORT] [--quiet]``: a verdict per requirement x scenario x controller and per
requirement x recorded flight (:mod:`quadfl.verify`). ``quadfl verify --list``: the built-in campaigns,
one line each.

``--flights`` judges these flights (log files or flight-set TOMLs, relative to the working folder)
instead of the campaign's own ``flights``: the campaign's requirements on your recorded flights.

Each finding is printed (robustness in the unit its formula used, on the predicate as written, and
the simulations judged) before the verdict files are written; the output paths are checked before
any simulation, and a write that fails all the same (a full disk) is one line, exit 2.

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
from quadfl.errors import QuadflError

__all__ = ["add_verify_command", "cmd_verify"]

EXIT_FAIL = EXIT_FAILED_RUN
"""Exit status when a requirement fails (1)."""
EXIT_INTERRUPTED = 130
"""Exit status of a Ctrl-C'd search that found no failure (as :func:`quadfl.cli.main` for an interrupt)."""


def add_verify_command(sub) -> None:
    """Register the ``verify`` subcommand on the CLI's subparsers."""
    p = sub.add_parser(
        "verify",
        help="judge requirements (STL) over scenarios and an envelope: PASS/FAIL, worst case, counterexamples",
        description="Judge a campaign's requirements (STL) over its scenarios and envelope. "
        "'quadfl verify --list' lists the built-in campaigns.",
    )
    p.add_argument(
        "campaign",
        nargs="?",
        metavar="CAMPAIGN.toml",
        help="campaign file, or a built-in campaign's name (see --list)",
    )
    p.add_argument("--list", action="store_true", help="list the built-in campaigns, one line each, and exit")
    p.add_argument(
        "--flights",
        nargs="+",
        metavar="FLIGHT",
        help="judge these recorded flights (.npz, .ulg, .csv[.gz] or flight-set .toml) instead of the campaign's",
    )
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


def _list_campaigns() -> int:
    from quadfl.verify.campaign import builtin_campaigns

    rows = builtin_campaigns()
    width = max((len(name) for name, _ in rows), default=0) + 2
    for name, description in rows:
        print(f"{name:<{width}}{description}")
    return EXIT_OK


def _probe_writable(path: str | None, option: str) -> None:
    """An existing ``path`` opened for writing (not truncated) and given an empty write, which a full
    device (``/dev/full``) refuses: one line now instead of after the search."""
    import os

    if not path or not os.path.exists(path) or os.path.isdir(path):
        return
    try:
        fd = os.open(path, os.O_WRONLY | os.O_NONBLOCK)
        try:
            os.write(fd, b"")
        finally:
            os.close(fd)
    except OSError as exc:
        raise QuadflError(f"{option}: cannot write {path!r}: {exc.strerror or exc}") from None


def finding_line(f) -> str:
    """One finding for the terminal: verdict, names, robustness in the formula's unit on the predicate as
    written (with where a failure is decided) and what its simulation count is."""
    from quadfl.verify.verdict import controller_label, predicate_text, robustness_text, simulations_text

    w = f.witness
    pred = w.predicate if w is not None else None
    on = ""
    if pred is not None:
        when = f" at t = {w.time:.4g} s" if not f.passed else ""
        on = f"{when} on {predicate_text(pred)}"
    return (
        f"{'PASS' if f.passed else 'FAIL'}  {f.requirement} | {f.scenario} | {controller_label(f.controller)}: "
        f"robustness {robustness_text(float(f.robustness), pred)}{on} ({simulations_text(f)})"
    )


def cmd_verify(args: argparse.Namespace) -> int:
    from quadfl.paths import check_output_dir, check_output_file
    from quadfl.verify.campaign import load_campaign

    if args.list:
        return _list_campaigns()
    if not args.campaign:
        raise QuadflError("campaign: give a campaign file or a built-in campaign's name (quadfl verify --list)")
    campaign = load_campaign(args.campaign, args.flights)  # a file or a built-in name; one-line errors
    if campaign.flights_note:
        print(f"quadfl: {campaign.flights_note}", file=sys.stderr)
    from quadfl.verify.recorded import read_campaign_flights

    flights = read_campaign_flights(campaign)  # read and checked before any output is made
    out = check_output_dir(args.out, "--out")  # checked before any simulation
    check_output_file(args.junit, "--junit")
    _probe_writable(args.junit, "--junit")
    from quadfl.verify.search import run_campaign
    from quadfl.verify.verdict import all_passed, write_junit, write_verdict

    progress = _Progress(not args.quiet and sys.stderr.isatty())
    with _first_ctrl_c_stops() as stop:
        try:
            result = run_campaign(
                campaign,
                threads=args.threads or None,
                progress=progress,
                stop=stop,
                scheduler=args.scheduler,
                flights=flights,  # read above from this campaign (empty: it has none)
            )
        finally:
            progress.close()
    for f in result.findings:  # printed first: a write that fails below loses none of it
        print(finding_line(f))
    option = "--out"
    try:
        paths = write_verdict(result, out)
        if args.junit:
            option = "--junit"
            paths.append(write_junit(result, args.junit))
    except OSError as exc:
        where = exc.filename if exc.filename is not None else (args.junit if option == "--junit" else str(out))
        raise QuadflError(f"{option}: cannot write {str(where)!r}: {exc.strerror or exc}") from None
    if result.interrupted:
        print("quadfl: interrupted: the verdict covers what was found before Ctrl-C", file=sys.stderr)
    for path in paths:
        print(f"  wrote {path}")
    if any(not f.passed for f in result.findings):
        return EXIT_FAIL
    return EXIT_INTERRUPTED if result.interrupted or not all_passed(result) else EXIT_OK
