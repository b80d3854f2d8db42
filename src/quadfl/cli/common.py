"""What several subcommands share: exit codes and option types (argparse only: nothing heavy)."""

from __future__ import annotations

import argparse

__all__ = [
    "EXIT_OK",
    "EXIT_FAILED_RUN",
    "EXIT_USAGE",
    "positive_float",
    "thread_count",
    "add_scenario_argument",
    "import_mujoco_without_gl",
]

EXIT_OK, EXIT_FAILED_RUN, EXIT_USAGE = 0, 1, 2
"""Exit statuses: success; a run that failed midway (or an infeasible check, a claim that fails); bad input."""


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be positive and finite, got {text!r}")
    return value


def thread_count(text: str) -> int:
    """argparse type of ``--threads``: an integer >= 0 (0: all CPUs)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0 (0: all CPUs), got {text!r}")
    return value


def add_scenario_argument(parser: argparse.ArgumentParser) -> None:
    """The positional SCENARIO of ``run`` and ``check``."""
    parser.add_argument("scenario", help="built-in scenario name (see 'quadfl scenarios') or a TOML file")


def import_mujoco_without_gl() -> None:
    """Import MuJoCo without its OpenGL backend, for a command that renders nothing.

    ``import mujoco`` picks its OpenGL context from ``MUJOCO_GL`` once, at import; with quadfl's default
    ``egl`` it loads PyOpenGL's EGL bindings, tens of milliseconds of a short run's start-up. Where mujoco
    is not imported yet and ``MUJOCO_GL`` is that default, it is imported with ``MUJOCO_GL=disable`` and the
    variable is set back at once (child processes still get ``egl``). A render later in this process
    fails with one line (:mod:`quadfl.viz.render` names the backend mujoco was imported with).
    """
    import os
    import sys

    if "mujoco" in sys.modules or os.environ.get("MUJOCO_GL") != "egl":
        return
    os.environ["MUJOCO_GL"] = "disable"
    try:
        import mujoco  # noqa: F401
    finally:
        os.environ["MUJOCO_GL"] = "egl"
