#!/usr/bin/env python3
"""Benchmarks (not tests): every figure is a ratio against a baseline measured in the same run.

    python scripts/bench.py            # core: closed-loop step vs bare mj_step; reproduce wall time
    python scripts/bench.py video      # video path vs bare Renderer.render (scripts/bench_video.py)
    python scripts/bench.py batch      # batched loop vs bare Batch.step (scripts/bench_batch.py)
    python scripts/bench.py compare    # quadfl compare as batches vs one run after another
    python scripts/bench.py all

Machines are noisy: each timing is the best of ``--repeat`` repetitions.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported, so the video section can render

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent


def _best(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench_core(repeat: int = 3, steps: int = 5000) -> None:
    """The single-run figures, each a ratio to bare ``mj_step`` measured in the same run
    (interleaved, best of ``repeat``), and the start-up of ``quadfl run``."""
    import subprocess

    from quadfl.model.params import PAPER_PARAMS
    from quadfl.model.template import load_model
    from quadfl.scenario.format import load_scenario
    from quadfl.sim.run.simulate import simulate
    from quadfl.studies.reproduce import reproduce

    model = load_model(0.001)
    data = mujoco.MjData(model)

    def bare():
        mujoco.mj_resetDataKeyframe(model, data, 0)
        data.ctrl[:] = PAPER_PARAMS.hover_thrust / 4
        for _ in range(steps):
            mujoco.mj_step(model, data)

    sc = load_scenario("sim1").with_overrides(duration=steps * 0.001)
    simulate(sc, "mujoco"), simulate(sc, "analytic")  # load (or build) the compiled kernels first
    from quadfl.control import CascadedPID, GeometricController

    runs = {
        "bare": bare,
        "mujoco": lambda: simulate(sc, "mujoco"),
        "continuous": lambda: simulate(sc, "analytic"),
        "held": lambda: simulate(sc, "analytic", analytic_control="held"),
        "se3": lambda: simulate(sc, "mujoco", controller=GeometricController(PAPER_PARAMS, sc.gains)),
        "pid": lambda: simulate(sc, "mujoco", controller=CascadedPID(PAPER_PARAMS, sc.gains)),
    }
    best = {k: float("inf") for k in runs}
    for _ in range(repeat):  # interleaved: load from other processes hurts every figure alike
        for k, fn in runs.items():
            best[k] = min(best[k], _best(fn, 1))
    t_bare = best["bare"] / steps
    print("== core: single closed-loop run (Sim 1, dt = 1 ms, RK4), best of", repeat, "==")
    print(f"bare mj_step (Python loop)               {t_bare * 1e6:8.2f} us/step")
    for key, label, aim in (
        ("mujoco", "closed loop on MuJoCo (with logging)", 1.5),
        ("continuous", "closed loop, analytic continuous", 1.0),
        ("held", "closed loop, analytic held", 1.0),
        ("se3", "baseline SE(3) on MuJoCo (with logging)", 1.5),
        ("pid", "baseline PID on MuJoCo (with logging)", 1.5),
    ):
        t = best[key] / (steps + 1)
        print(f"{label:<40} {t * 1e6:8.2f} us/step   ratio {t / t_bare:5.2f}x bare mj_step (target <= {aim}x)")
    cmd = [sys.executable, "-m", "quadfl.cli", "run", "sim1", "--duration", "0.01", "--quiet"]
    subprocess.run(cmd, capture_output=True, check=True)  # warm caches
    start = _best(lambda: subprocess.run(cmd, capture_output=True, check=True), repeat)
    print(f"start-up: quadfl run sim1 --duration 0.01   {start:6.2f} s wall (target <= 1.0 s)")
    t0 = time.perf_counter()
    reproduce(cross_check=None)
    t_rep = time.perf_counter() - t0
    t0 = time.perf_counter()
    reproduce(cross_check="analytic")
    t_rep_x = time.perf_counter() - t0
    print(f"reproduce (3 paper runs, MuJoCo, no figures)        {t_rep:6.1f} s")
    print(f"reproduce with analytic cross-check (no figures)    {t_rep_x:6.1f} s")


def _section(name: str) -> None:
    path = HERE / f"bench_{name}.py"
    if not path.exists():
        print(f"== {name}: {path.name} not present ==")
        return
    spec = importlib.util.spec_from_file_location(f"bench_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    mod.main([])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", nargs="?", default="core", choices=("core", "video", "batch", "compare", "all"))
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    print(f"mujoco {mujoco.__version__}, numpy {np.__version__}, python {sys.version.split()[0]}")
    if args.what in ("core", "all"):
        bench_core(args.repeat)
    for name in ("video", "batch", "compare"):
        if args.what in (name, "all"):
            _section(name)
    return 0


if __name__ == "__main__":
    sys.exit(main())
