"""``quadfl scenarios``: the built-in scenarios, one line each."""

from __future__ import annotations

import argparse

from quadfl.cli.common import EXIT_OK

__all__ = ["add_scenarios_command", "cmd_scenarios"]


def add_scenarios_command(sub) -> None:
    """Register ``scenarios`` on the CLI's subparsers."""
    lst = sub.add_parser("scenarios", help="list the built-in scenarios")
    lst.set_defaults(func=cmd_scenarios)


def cmd_scenarios(args: argparse.Namespace) -> int:
    from quadfl.sim.scenarios import builtin_names, load_scenario

    for name in builtin_names():
        sc = load_scenario(name)
        gains = getattr(getattr(sc, "gains", None), "name", None)
        print(f"{name:<18} {sc.duration:g} s, dt {sc.dt:g} s{f', gains {gains}' if gains else ''}: {sc.description}")
    return EXIT_OK
