#!/usr/bin/env python3
"""Benchmarks (not tests): every figure is a ratio against a baseline measured in the same run.

    python scripts/bench.py            # core: closed-loop step vs bare mj_step; reproduce wall time
    python scripts/bench.py video      # issue 3: video path vs bare Renderer.render (scripts/bench_video.py)
    python scripts/bench.py batch      # issue 4: batched loop vs bare Batch.step (scripts/bench_batch.py)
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
    from quadfl.model import load_model
    from quadfl.params import PAPER_PARAMS
    from quadfl.reproduce import reproduce
    from quadfl.scenarios import load_scenario
    from quadfl.simulate import simulate

    model = load_model(0.001)
    data = mujoco.MjData(model)

    def bare():
        mujoco.mj_resetDataKeyframe(model, data, 0)
        data.ctrl[:] = PAPER_PARAMS.hover_thrust / 4
        for _ in range(steps):
            mujoco.mj_step(model, data)

    sc = load_scenario("sim1").with_overrides(duration=steps * 0.001)
    t_bare = _best(bare, repeat) / steps
    t_loop = _best(lambda: simulate(sc, "mujoco"), repeat) / (steps + 1)
    t_analytic = _best(lambda: simulate(sc, "analytic"), 1) / (steps + 1)
    print("== core: single closed-loop run (Sim 1, dt = 1 ms, RK4) ==")
    print(f"bare mj_step (Python loop)          {t_bare * 1e6:8.2f} us/step")
    print(f"closed loop on MuJoCo (with logging) {t_loop * 1e6:8.2f} us/step   ratio {t_loop / t_bare:5.2f}x bare mj_step (aim <= 10x)")
    print(f"closed loop, analytic continuous    {t_analytic * 1e6:8.2f} us/step   ratio {t_analytic / t_bare:5.2f}x bare mj_step")
    t0 = time.perf_counter()
    reproduce(cross_check=None)
    t_rep = time.perf_counter() - t0
    t0 = time.perf_counter()
    reproduce(cross_check="analytic")
    t_rep_x = time.perf_counter() - t0
    print(f"reproduce (3 paper runs, MuJoCo)                  {t_rep:6.1f} s")
    print(f"reproduce with analytic cross-check (the CLI's)   {t_rep_x:6.1f} s")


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
    parser.add_argument("what", nargs="?", default="core", choices=("core", "video", "batch", "all"))
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    print(f"mujoco {mujoco.__version__}, numpy {np.__version__}, python {sys.version.split()[0]}")
    if args.what in ("core", "all"):
        bench_core(args.repeat)
    for name in ("video", "batch"):
        if args.what in (name, "all"):
            _section(name)
    return 0


if __name__ == "__main__":
    sys.exit(main())
