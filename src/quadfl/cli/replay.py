"""``quadfl replay FLIGHTS --vehicle vehicle.toml [--controller NAME|FILE.py:CLASS ...] [--open-loop] --out DIR``:
fly recorded flights again in simulation and report the simulation against the flight.

FLIGHTS: log files (PX4 ULog, CSV, a quadfl flight ``.npz``) or a flight-set TOML (``[[flight]]``
tables with file, format or map, wind). The vehicle file is what ``quadfl identify`` writes (its
commented thrust map is needed for ``--open-loop`` and for the thrust and residual-force comparison),
or any TOML with a ``[vehicle]`` table with ``[vehicle.rotor]``. The replays are
:mod:`quadfl.flight.replay`'s. DIR receives one figure per signal and flight, ``summary.md`` and
``summary.csv`` (per flight), and ``by_wind.md``, ``by_wind.csv`` (tracking RMS per wind speed and
controller, simulated beside real). A flight whose replay fails is reported and the others go on; what
was computed is written in any case.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from quadfl.cli.common import EXIT_OK, positive_float

__all__ = ["add_replay_command", "cmd_replay"]


def add_replay_command(sub) -> None:
    """Register ``replay`` on the CLI's subparsers."""
    p = sub.add_parser(
        "replay",
        help="fly recorded flights again in simulation (identified vehicle, recorded wind) and compare",
        description="Closed loop: fly each flight's recorded reference from its first state, in its recorded wind, "
        "with the identified vehicle and a chosen controller; report tracking error, attitude, thrust and residual "
        "force, simulated against recorded. --open-loop: drive the plant with the recorded motor commands instead "
        "and report how long the prediction stays within 10 cm.",
    )
    p.add_argument(
        "flights", nargs="+", metavar="FLIGHTS", help="flight logs (.ulg, .csv[.gz], .npz) or a flight-set .toml"
    )
    p.add_argument("--vehicle", required=True, metavar="FILE.toml", help="the vehicle (as quadfl identify writes it)")
    p.add_argument(
        "--controller",
        action="append",
        metavar="NAME|FILE.py:CLASS",
        help="the simulated controller (repeatable; default se3): paper, small-angle, se3, pid or a user class",
    )
    p.add_argument(
        "--gains",
        default="CG1",
        metavar="NAME",
        help="the paper's gains the built-in controllers derive theirs from: CG1 (default) or CG2",
    )
    p.add_argument(
        "--reference-knots",
        type=positive_float,
        default=0.5,
        metavar="S",
        help="knot spacing [s] of the spline fitted to the recorded reference (default 0.5)",
    )
    p.add_argument("--open-loop", action="store_true", help="replay the recorded motor commands instead")
    p.add_argument(
        "--dt", type=positive_float, default=None, metavar="S", help="step of the replay [s] (default 0.005)"
    )
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the figures and tables")
    p.set_defaults(func=cmd_replay)


def _read(entry, base):
    from quadfl.flight import load_flight, read_flight
    from quadfl.flight.identify import flight_data

    if entry.file.suffix == ".npz":
        log = load_flight(entry.file)
    else:
        log = read_flight(entry.file, format=entry.format, map=entry.map)
    return log, flight_data(log, entry.label, base, entry.wind, entry.motors)


def cmd_replay(args: argparse.Namespace) -> int:
    from quadfl.errors import QuadflError
    from quadfl.flight import replay as R
    from quadfl.flight.flightset import flight_entries
    from quadfl.flight.identify import base_vehicle
    from quadfl.paths import check_output_dir

    rv = R.load_replay_vehicle(args.vehicle)
    out = check_output_dir(args.out, "--out")
    entries = flight_entries(args.flights)
    controllers = args.controller or ["se3"]
    dt = args.dt or R.DEFAULT_DT
    from quadfl.control.gains import NAMED_GAINS

    if args.gains not in NAMED_GAINS:
        raise R.ReplayError(f"--gains: unknown gains {args.gains!r}; use one of {', '.join(NAMED_GAINS)}")
    gains = NAMED_GAINS[args.gains]
    if args.open_loop and rv.thrust is None:
        raise R.ReplayError(
            f"--open-loop: {args.vehicle!r} has no thrust map of the motor command (the "
            f"{R.IDENTIFICATION_HEADER[2:]} comments quadfl identify writes)"
        )
    if not args.open_loop:  # every controller is checked before the first flight is flown
        from quadfl.control import resolve_controller

        for spec in controllers:
            resolve_controller(spec, rv.vehicle.params, gains)
    base = base_vehicle(rv.vehicle, mass_source=f"--vehicle {args.vehicle}")
    replays, loops, failed = [], [], []
    for e in entries:
        try:
            log, data = _read(e, base)
            if args.open_loop:
                o = R.replay_open_loop(log, data, rv, e.wind, dt, e.label)
                loops.append(o)
                R.plot_open_loop(o, out)
                leave = f"{o.within_s:.2f} s" + ("" if o.left else " (the whole flight)")
                print(f"{e.label}: open loop within {R.WITHIN_M * 100:.0f} cm for {leave}; {o.status}")
                for note in o.notes:
                    print(f"  note: {note}")
                continue
            for spec in controllers:
                r = R.replay_closed_loop(
                    log, data, rv, spec, e.wind, dt, gains, name=e.label, knot_s=args.reference_knots
                )
                replays.append(r)
                R.plot_replay(r, out)
                m = r.metrics()
                print(
                    f"{e.label} [{r.controller}], wind {r.wind}: tracking RMS sim {m['tracking_rms_sim_m']:.3f} m, "
                    f"real {m['tracking_rms_real_m']:.3f} m (max {m['tracking_max_sim_m']:.3f} / "
                    f"{m['tracking_max_real_m']:.3f} m); position sim - real RMS {m['position_rms_diff_m']:.3f} m; "
                    f"{r.status}"
                )
                for note in r.notes:
                    print(f"  note: {note}")
        except QuadflError as exc:
            failed.append(f"{e.label}: {' '.join(str(exc).split())}")
            print(f"{e.label}: not replayed: {' '.join(str(exc).split())}")
    _write_tables(out, replays, loops)
    print(f"  wrote {out}")
    if failed and not (replays or loops):
        raise R.ReplayError(f"no flight could be replayed ({failed[0]})")
    return EXIT_OK if not failed else 1


def _write_tables(out: Path, replays, loops) -> None:
    from quadfl.flight import replay as R

    if replays:
        rows = R.summary_rows(replays)
        R.write_csv(out / "summary.csv", rows, R.SUMMARY_COLUMNS)
        (out / "summary.md").write_text(R.markdown_table(rows, R.SUMMARY_COLUMNS))
        by_wind = R.wind_table(replays)
        R.write_csv(out / "by_wind.csv", by_wind)
        (out / "by_wind.md").write_text(R.markdown_table(by_wind))
    if loops:
        rows = [
            {
                "flight": o.name,
                "within_10cm_s": o.within_s,
                "left": o.left,
                "status": o.status,
                "duration_s": float(o.t[-1]),
            }
            for o in loops
        ]
        R.write_csv(out / "open_loop.csv", rows)
        (out / "open_loop.md").write_text(R.markdown_table(rows))
