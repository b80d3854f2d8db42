"""``quadfl scenarios``: the built-in scenarios, one line each."""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from quadfl.cli.common import EXIT_OK

__all__ = ["add_scenarios_command", "cmd_scenarios"]


def add_scenarios_command(sub) -> None:
    """Register ``scenarios`` on the CLI's subparsers."""
    lst = sub.add_parser("scenarios", help="list the built-in scenarios")
    lst.set_defaults(func=cmd_scenarios)


def scenario_table(rows: Sequence[Sequence[str]], gap: int = 2) -> list[str]:
    """``rows`` (the first the header) as lines of left-aligned columns, each as wide as its widest
    cell plus ``gap`` spaces; the last column is not padded."""
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]) - 1)]
    return ["".join(cell.ljust(w + gap) for cell, w in zip(row[:-1], widths)) + row[-1] for row in rows]


def cmd_scenarios(args: argparse.Namespace) -> int:
    from quadfl.scenario.format import builtin_names, load_scenario

    rows = [("name", "duration", "dt", "gains", "description")]
    for name in builtin_names():
        sc = load_scenario(name)
        gains = getattr(getattr(sc, "gains", None), "name", None) if sc.gains_given else None
        rows.append((name, f"{sc.duration:g} s", f"{sc.dt:g} s", gains or "-", sc.description))
    for line in scenario_table(rows):
        print(line)
    return EXIT_OK
