"""A verify campaign over the shipped MLP policy against the same campaign over the compiled SE(3) law.

    .venv/bin/python scripts/bench_policy.py [--sims 1000] [--repeat 3] [--threads 1]

Runs the built-in campaign ``policy-hover`` (its scenario, envelope and requirements) as a Monte Carlo
campaign of ``--sims`` simulations, once with the controller ``onnx:examples/hover.onnx`` (the shipped
policy: its network runs inside the compiled loop, quadfl.sim.engine.policy_law) and once with
``se3`` (the compiled SE(3) law), each ``--repeat`` times interleaved, and prints the best wall
time of each and their ratio, measured in this run on this machine (target: policy <= 1.5 x SE(3)).
Also the same campaign with the policy's forward pass in Python (onnxruntime, one call per control
step for all simulations, ``options.compiled = false``) for reference.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def campaign(controller: str, sims: int, options: dict | None = None):
    import tomllib
    from importlib import resources

    from quadfl.verify.campaign import parse_campaign

    folder = resources.files("quadfl.verify").joinpath("campaigns")
    data = tomllib.loads(folder.joinpath("policy-hover.toml").read_text())
    entry = controller if options is None else {"name": controller, "options": options}
    data = {**data, "controllers": [entry], "search": {"method": "monte-carlo", "budget": sims, "seed": 0}}
    with resources.as_file(folder) as path:
        return parse_campaign(data, path, "bench policy-hover")


def run(camp, threads: int) -> float:
    from quadfl.verify.search import run_campaign

    t = time.perf_counter()
    res = run_campaign(camp, threads=threads)
    wall = time.perf_counter() - t
    assert res.findings and all(f.simulations == camp.search.budget for f in res.findings)
    return wall


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sims", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--python", action="store_true", help="also time the policy's forward pass in Python (slow)")
    args = ap.parse_args(argv)
    if args.sims < 1 or args.repeat < 1:
        print("quadfl: error: --sims and --repeat must be at least 1", file=sys.stderr)
        return 2
    policy = f"onnx:{ROOT / 'examples' / 'hover.onnx'}"
    camps = {"policy (compiled MLP)": campaign(policy, args.sims), "se3 (compiled law)": campaign("se3", args.sims)}
    if args.python:
        camps["policy (Python forward)"] = campaign(policy, args.sims, {"compiled": False})
    for camp in camps.values():  # warm-up: kernels loaded, the policy read
        run(replace(camp, search=replace(camp.search, budget=8)), args.threads)
    best = {k: float("inf") for k in camps}
    for _ in range(args.repeat):
        for k, camp in camps.items():
            best[k] = min(best[k], run(camp, args.threads))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"verify policy-hover, monte-carlo, {args.sims} simulations of 8 s at 10 ms, {args.threads} thread(s); "
        f"best of {args.repeat}; load average {load:.1f} on {os.cpu_count()} CPUs"
    )
    for k, v in best.items():
        print(f"  {k:<26} {v:8.2f} s   {1e3 * v / args.sims:7.2f} ms/simulation")
    ratio = best["policy (compiled MLP)"] / best["se3 (compiled law)"]
    print(f"ratio policy / se3: {ratio:.2f}  (target <= 1.5)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
