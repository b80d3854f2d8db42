"""Replay numbers on the shared Neural-Fly flights: tracking RMS simulated against real per flight and
wind speed, with the SE(3) law standing in for each flight's own controller (and the cascaded PID, which
has the integral action SE(3) lacks), and how long the open-loop prediction stays within 10 cm.

    .venv/bin/python scripts/replay_study.py [--vehicle vehicle.toml] [--controller se3 --controller pid]

The vehicle defaults to a fresh ``quadfl identify`` of the six flights (``--vehicle iris --mass 2.645``,
the winds of the shared README toward -x), written to a temporary folder. Needs ../shared/flightdata
(exits 0 with a note without it).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "flightdata" / "neural-fly"
WINDS = {"nowind": "[0, 0, 0]", "35wind": "[-4.2, 0, 0]", "70p20sint": '["-(8.5 + 2.4*sin(t))", "0", "0"]'}


def flight_set(folder: Path) -> Path:
    """The six shared flights as a flight-set TOML with their winds."""
    text = []
    for path in sorted(DATA.glob("custom_figure8_*.csv.gz")):
        name = path.name[15:-7]
        cond = name.split("_")[-1]
        text.append(f'[[flight]]\nfile = "{path}"\nmap = "neural-fly"\nname = "{name}"\nwind = {WINDS[cond]}\n')
    out = folder / "neural-fly.toml"
    out.write_text("\n".join(text))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicle", help="an identified vehicle TOML (default: identify one now)")
    ap.add_argument("--controller", action="append", help="simulated controller(s) (default se3 and pid)")
    args = ap.parse_args()
    if not DATA.is_dir():
        print(f"no {DATA}: nothing to measure")
        return 0
    from quadfl.cli import main as quadfl

    tmp = Path(tempfile.mkdtemp(prefix="quadfl-replay-"))
    fs = flight_set(tmp)
    vehicle = args.vehicle
    if vehicle is None:
        vehicle = str(tmp / "vehicle.toml")
        t0 = time.perf_counter()
        quadfl(["identify", str(fs), "--vehicle", "iris", "--mass", "2.645", "--out", vehicle])
        print(f"identify: {time.perf_counter() - t0:.1f} s (wall, reading included)")
    controllers = [x for c in (args.controller or ["se3", "pid"]) for x in ("--controller", c)]
    t0 = time.perf_counter()
    code = quadfl(["replay", str(fs), "--vehicle", vehicle, *controllers, "--out", str(tmp / "closed")])
    print(f"closed loop: {time.perf_counter() - t0:.1f} s")
    t0 = time.perf_counter()
    code |= quadfl(["replay", str(fs), "--vehicle", vehicle, "--open-loop", "--out", str(tmp / "open")])
    print(f"open loop: {time.perf_counter() - t0:.1f} s")
    for name in ("closed/by_wind.md", "closed/summary.md", "open/open_loop.md"):
        print(f"\n{name}:\n{(tmp / name).read_text()}")
    print(f"figures in {tmp}")
    return code


if __name__ == "__main__":
    sys.exit(main())
