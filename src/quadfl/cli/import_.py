"""``quadfl import FLIGHT --out flight.npz [--format ulog|csv] [--map MAP.toml] [--time-base TOPIC]``:
read a recorded flight (PX4 ULog or CSV), prove its frames, write it as a quadfl log."""

from __future__ import annotations

import argparse

from quadfl.cli.common import EXIT_OK

__all__ = ["add_import_command", "cmd_import"]


def add_import_command(sub) -> None:
    """Register ``import`` on the CLI's subparsers."""
    imp = sub.add_parser(
        "import",
        help="read a flight log (PX4 ULog, CSV) into a quadfl log, checking its frames",
        description="Read a recorded flight into quadfl's frames (z up, body FLU), print the frame consistency "
        "report, and write a quadfl log (.npz). A log whose residuals show a frame or sign mistake is refused.",
    )
    imp.add_argument("flight", metavar="FLIGHT", help="the flight log: a PX4 .ulg, or a CSV (.csv, .csv.gz)")
    imp.add_argument("--out", required=True, metavar="FLIGHT.npz", help="the quadfl log to write")
    imp.add_argument("--format", choices=("ulog", "csv"), default=None, help="the log's format (default: detected)")
    imp.add_argument(
        "--map",
        default=None,
        metavar="MAP",
        help="a CSV's column map: a TOML file or a built-in name (default: neural-fly)",
    )
    imp.add_argument(
        "--time-base",
        default=None,
        metavar="TOPIC",
        help="the ULog topic whose samples are the time base (default: vehicle_angular_velocity)",
    )
    imp.set_defaults(func=cmd_import)


def cmd_import(args: argparse.Namespace) -> int:
    from quadfl.errors import QuadflError
    from quadfl.flight import consistency_report, read_flight

    log = read_flight(args.flight, format=args.format, map=args.map, time_base=args.time_base)
    fl = log.flight
    print(
        f"read {args.flight}: {fl['format']}, {log.n} samples over {float(log.t[-1]):.3f} s "
        f"({fl['rate_hz']:.4g} Hz, time base {fl['time_base']})"
    )
    if log.extras:
        print(f"  flight arrays: {', '.join(sorted(log.extras))}")
    rep = consistency_report(log)
    for line in rep.lines():
        print(line)
    fl["consistency"] = rep.as_dict()
    if not rep.ok:
        bad = "; ".join(
            f"{c.name} {c.value:.3g} {c.unit} (limit {c.limit:g}{', ' + c.note if c.note else ''})" for c in rep.failed
        )
        raise QuadflError(f"{args.flight}: frame check failed, not imported: {bad}")
    path = log.save(args.out)
    print(f"  wrote {path}")
    return EXIT_OK
