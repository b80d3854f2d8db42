"""Start-up of the command: ``quadfl run sim1 --duration 0.01`` against ``python -c "import numpy, mujoco"``.

Each command runs as a subprocess, interleaved with the others (load from other processes hurts every
figure alike), best of N wall times. Printed: the baseline (the two libraries every run needs), the
run with its derived reference in the cache (every run after the first), the run with an empty
reference cache (the first run of a new reference: sympy derives it), and their ratios to the
baseline. The compiled kernels are built before timing (a first-ever run builds them once, ~20 s).

    python scripts/bench_startup.py            # best of 7
    python scripts/bench_startup.py --repeat 15
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RUN_ARGS = ["run", "sim1", "--duration", "0.01", "--quiet"]
BASELINE = [sys.executable, "-c", "import numpy, mujoco"]


def _quadfl() -> list[str]:
    """The installed ``quadfl`` command beside this interpreter, else ``python -m quadfl``."""
    exe = Path(sys.executable).parent / "quadfl"
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "quadfl"]


def _cold(folder: str) -> list[str]:
    """The same run with the reference cache pointed at ``folder`` (emptied before each run)."""
    code = (
        "import sys; from pathlib import Path; from quadfl.trajectory import cache; "
        f"cache.FOLDERS = [Path({folder!r})]; from quadfl.cli import main; sys.exit(main({RUN_ARGS!r}))"
    )
    return [sys.executable, "-c", code]


def _wall(cmd: list[str]) -> tuple[float, float]:
    """(wall, CPU) seconds of one run of ``cmd``: CPU is the child's user + system time, which other
    processes' load inflates much less than the wall time."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7, help="runs of each command (best is kept)")
    args = parser.parse_args(argv)
    run = _quadfl() + RUN_ARGS
    subprocess.run(run, check=True, capture_output=True)  # kernels built, reference cached, files in the page cache
    best = {k: [float("inf"), float("inf")] for k in ("baseline", "run", "cold")}  # [wall, CPU]

    def keep(key: str, cmd: list[str]) -> None:
        best[key] = [min(old, new) for old, new in zip(best[key], _wall(cmd), strict=True)]

    with tempfile.TemporaryDirectory(prefix="quadfl-bench-") as tmp:
        cold = _cold(tmp)
        for _ in range(args.repeat):
            keep("baseline", BASELINE)
            keep("run", run)
            shutil.rmtree(Path(tmp) / "references", ignore_errors=True)
            keep("cold", cold)
    load = os.getloadavg()[0]
    print(f"start-up, best of {args.repeat} (python {sys.version.split()[0]}, load average {load:.2f})")
    print(f"  {'':52s} {'wall':>7s} {'ratio':>6s}  {'CPU':>7s} {'ratio':>6s}")
    rows = (
        ("baseline  python -c 'import numpy, mujoco'", "baseline"),
        (f"quadfl {' '.join(RUN_ARGS)}", "run"),
        ("the same, empty reference cache (sympy derives)", "cold"),
    )
    for label, key in rows:
        (wall, cpu), (base_wall, base_cpu) = best[key], best["baseline"]
        print(f"  {label:52s} {wall:6.3f}s {wall / base_wall:5.2f}x  {cpu:6.3f}s {cpu / base_cpu:5.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
