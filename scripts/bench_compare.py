"""Benchmark of ``quadfl compare``: its runs as batches against the same runs one after another.

Measured in the same run, interleaved, best of ``--repeat`` (load from other processes hurts both
sides alike):

* ``run_comparison()`` of the default suite and controllers as batches (one Batch per trajectory,
  trajectories on 2 threads) and with ``batch=False`` (one run after another): compare's own share;
* ``write_report`` (the CSV, the Markdown and the 8 figures) of the same comparison;
* the whole command, ``quadfl compare --out DIR --quiet``, as a subprocess (imports included).

    python scripts/bench_compare.py            # about a minute
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="best of this many (default 3)")
    args = ap.parse_args(argv)
    from quadfl.scenario.format import load_scenario
    from quadfl.studies.compare import DEFAULT_SUITE, run_comparison, write_report

    for name in DEFAULT_SUITE:  # parse once outside the timings' first round too
        load_scenario(name)
    best = {"batched": float("inf"), "sequential": float("inf"), "report": float("inf"), "cli": float("inf")}
    load = []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeat):
            load.append(os.getloadavg()[0])
            for key, batch in (("batched", True), ("sequential", False)):
                t0 = time.perf_counter()
                comp = run_comparison(batch=batch)
                best[key] = min(best[key], time.perf_counter() - t0)
            t0 = time.perf_counter()
            write_report(comp, Path(tmp) / "report")
            best["report"] = min(best["report"], time.perf_counter() - t0)
            t0 = time.perf_counter()
            subprocess.run(
                [sys.executable, "-m", "quadfl.cli", "compare", "--out", str(Path(tmp) / "cli"), "--quiet"],
                check=True,
                capture_output=True,
                cwd=ROOT,
            )
            best["cli"] = min(best["cli"], time.perf_counter() - t0)
    print(
        f"quadfl compare, default suite and controllers, {os.cpu_count()} CPUs, load {min(load):.2f}-{max(load):.2f}, "
        f"best of {args.repeat}"
    )
    rows = [
        ("run_comparison as batches", best["batched"], ""),
        (
            "run_comparison one run after another",
            best["sequential"],
            f"({best['sequential'] / best['batched']:.2f}x the batches)",
        ),
        ("write_report (CSV, Markdown, 8 figures)", best["report"], ""),
        ("quadfl compare --quiet (whole command)", best["cli"], "(target <= 6 s)"),
    ]
    for label, seconds, note in rows:
        print(f"{label:<42} {seconds:6.2f} s  {note}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
