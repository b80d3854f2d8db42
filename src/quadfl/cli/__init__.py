"""The ``quadfl`` command: one module per subcommand, this package's :func:`main` and :func:`build_parser`.

:mod:`~quadfl.cli.run`, :mod:`~quadfl.cli.render`, :mod:`~quadfl.cli.reproduce`,
:mod:`~quadfl.cli.compare`, :mod:`~quadfl.cli.scenarios`, :mod:`~quadfl.cli.sweep`,
:mod:`~quadfl.cli.check` and :mod:`~quadfl.cli.verify` each register their options (argparse only) and hold the command, which
imports what it uses when it runs: building the parser imports nothing heavy. The command line is the
top layer: it may import every other role (studies, viz, sim, control, trajectory, model), and nothing
imports it.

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

from quadfl import __version__
from quadfl.cli.check import add_check_command
from quadfl.cli.common import EXIT_USAGE
from quadfl.cli.compare import add_compare_command
from quadfl.cli.identify import add_identify_command
from quadfl.cli.import_ import add_import_command
from quadfl.cli.render import add_render_command
from quadfl.cli.replay import add_replay_command
from quadfl.cli.reproduce import add_reproduce_command
from quadfl.cli.run import add_run_command
from quadfl.cli.scenarios import add_scenarios_command
from quadfl.cli.sweep import add_sweep_command
from quadfl.cli.verify import add_verify_command
from quadfl.errors import QuadflError

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2, like every other input error
        self.exit(EXIT_USAGE, f"quadfl: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    """The parser of every subcommand (each module's ``add_*_command``)."""
    parser = _Parser(
        prog="quadfl", description="Validate quadrotor trajectory-tracking controllers (feedback linearization)."
    )
    parser.add_argument("--version", action="version", version=f"quadfl {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for add in (
        add_run_command,
        add_render_command,
        add_reproduce_command,
        add_compare_command,
        add_scenarios_command,
        add_sweep_command,
        add_check_command,
        add_verify_command,
        add_import_command,
        add_identify_command,
        add_replay_command,
    ):
        add(sub)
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
    """Run ``quadfl ARGV`` (default: the process's arguments); returns the exit status."""
    from quadfl.diagnostics import captured

    parser = build_parser()
    args = parser.parse_args(argv)
    renders = getattr(args, "renders", None)  # a command that says when it renders (``run``: --video)
    if renders is not None and not renders(args):
        from quadfl.cli.common import import_mujoco_without_gl

        import_mujoco_without_gl()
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
