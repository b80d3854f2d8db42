"""``quadfl identify FLIGHTS --vehicle BASE --out vehicle.toml``: fit a vehicle to recorded flights.

FLIGHTS: log files (PX4 ULog, CSV) or a flight-set TOML (``[[flight]]`` tables with file, format or
map, wind). BASE: a preset name or a TOML file with a ``[vehicle]`` table; it gives what the logs
cannot (geometry, k_eta, inertia, and the mass unless ``--mass``). The fits are
:mod:`quadfl.flight.identify`'s; the written file's ``[vehicle]`` tables go into any scenario.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from quadfl.cli.common import EXIT_OK, positive_float

__all__ = ["add_identify_command", "cmd_identify", "load_base_vehicle", "read_flights"]


def add_identify_command(sub) -> None:
    """Register ``identify`` on the CLI's subparsers."""
    p = sub.add_parser("identify", help="fit thrust map, aerodynamics, motors and inertia to recorded flights")
    p.add_argument("flights", nargs="+", metavar="FLIGHTS", help="flight logs (.ulg, .csv[.gz]) or a flight-set .toml")
    p.add_argument("--vehicle", required=True, metavar="PRESET|FILE.toml", help="the base vehicle")
    p.add_argument("--out", required=True, metavar="FILE.toml", help="write the identified vehicle here")
    p.add_argument("--mass", type=positive_float, metavar="KG", help="the vehicle's mass (default: the base's)")
    p.set_defaults(func=cmd_identify)


def load_base_vehicle(text: str, option: str = "--vehicle"):
    """A preset name, or a TOML file with a ``[vehicle]`` table (its ``[vehicle.rotor]``, ``[vehicle.aero]``
    included); a preset gets its rotor constants and aerodynamics."""
    from quadfl.errors import ScenarioError
    from quadfl.model.vehicle import PRESETS, parse_vehicle

    if text in PRESETS:
        table: dict = {"preset": text, "rotor": {}}
        from quadfl.model.vehicle import PRESET_AERO

        if text in PRESET_AERO:
            table["aero"] = {}
        try:
            return parse_vehicle(table, key=option)
        except ScenarioError:
            return parse_vehicle({"preset": text}, key=option)
    if not text.endswith(".toml"):
        raise ScenarioError(f"{option}: {text!r} is neither a preset ({', '.join(PRESETS)}) nor a TOML file")
    from quadfl.model.vehicle import vehicle_from_toml

    return vehicle_from_toml(text, option)


def read_flights(entries, base):
    """(FlightData list, FlightLog list) of the flight entries, read with the reader the entry names."""
    from quadfl.flight import read_flight
    from quadfl.flight.identify import flight_data

    data, logs = [], []
    for e in entries:
        log = read_flight(e.file, format=e.format, map=e.map)
        logs.append(log)
        data.append(flight_data(log, e.label, base, e.wind, e.motors))
    return data, logs


def cmd_identify(args: argparse.Namespace) -> int:
    from quadfl.flight.flightset import flight_entries
    from quadfl.flight.identify import base_vehicle, identify, report_lines, vehicle_toml
    from quadfl.paths import check_output_file

    vehicle = load_base_vehicle(args.vehicle)
    check_output_file(args.out, "--out")
    entries = flight_entries(args.flights)
    base = base_vehicle(vehicle, args.mass, "--mass" if args.mass else f"--vehicle {args.vehicle}")
    flights, _ = read_flights(entries, base)
    result = identify(flights, base)
    text = vehicle_toml(result, vehicle)
    Path(args.out).write_text(text)
    for line in report_lines(result):
        print(line)
    print(f"identified in {result.seconds:.2f} s")
    print(f"  wrote {args.out}")
    return EXIT_OK
