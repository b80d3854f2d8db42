"""Falsification benchmark: CMA-ES against uniform random search at equal budget, ARCH-COMP style.

Runs the built-in campaign ``falsify-benchmark`` (``src/quadfl/verify/campaigns/falsify-benchmark.toml``:
the paper's law holding a hover in a constant wind with a mass mismatch; six parameters, one
requirement ``always[8, end] (e_p <= 90 cm)``) with ``method = "falsify"`` (CMA-ES) and
``method = "random"`` for seeds 0 .. N-1, each stopping at its first violation or at the budget,
and prints, per method, the falsification rate and the median (and range) of the simulations spent
until the first violation over the falsified runs, as the ARCH-COMP falsification track reports them,
with the wall time.

It also states the failing region's measure as a fraction of the box, from the steady state of the
law's error dynamics (eqs. 4 and 15 with the drag force F = drag |w| w, :func:`steady_offset`) on
uniform samples of the box, with a 95 % Clopper-Pearson interval, and what that measure means for
random search: the chance 1 - (1 - p)^budget that ``budget`` uniform draws hit it at least once.

Usage: ``.venv/bin/python scripts/bench_falsify.py [--seeds 10] [--budget B] [--threads K]
[--samples S]`` (a few minutes at most on 2 cores; ~20 s when the cores are free).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from dataclasses import replace

import numpy as np

from quadfl.control.gains import CG1
from quadfl.errors import QuadflError
from quadfl.verify.campaign import Campaign, load_campaign
from quadfl.verify.search import run_campaign
from quadfl.verify.stl import Const, Signal, predicates_of

CAMPAIGN = "falsify-benchmark"
WIND = tuple(f"realism.wind.velocity.{a}" for a in "xyz")


def steady_offset(values: dict[str, np.ndarray], mass: float, g: float) -> np.ndarray:
    """|e_ss| [m] of the hover hold, per sample: the paper's law (CG1) with a plant of mass
    ``values["plant.mass"]`` (the controller's model mass ``mass`` [kg]) in a constant wind w
    [m/s] through drag [N s^2/m^2].

    At rest the plant balances u R k = m_p g k − F with F = drag |w| w (drag on the centre of mass,
    the vehicle still), so the law's model acceleration error is e''_model = (ρ − 1) g k − F / m
    (ρ = m_p / m); with no integral action eq. (15) settles at K3 e''_model + K1 e = 0:
    e_ss = (K3 / K1) (F / m − (ρ − 1) g k), the same K on every axis for CG1.
    """
    k1, _, k3, _ = CG1.K[:, 2]
    w = np.stack([np.asarray(values[name], dtype=float) for name in WIND], axis=-1)
    drag = np.asarray(values["realism.wind.drag"], dtype=float)
    accel = drag[:, None] * np.linalg.norm(w, axis=-1, keepdims=True) * w / mass
    accel[:, 2] -= (np.asarray(values["plant.mass"], dtype=float) / mass - 1.0) * g
    return (k3 / k1) * np.linalg.norm(accel, axis=-1)


def threshold(campaign: Campaign) -> float:
    """The requirement's bound r on e_p [m] (its formula ``always[a, end] (e_p <= r)``)."""
    (pred,) = predicates_of(campaign.requirements[0].tree)
    if not (isinstance(pred.left, Signal) and pred.left.name == "e_p" and isinstance(pred.right, Const)):
        raise QuadflError(
            f"{CAMPAIGN}: expected a requirement on e_p <= constant, got {campaign.requirements[0].formula!r}"
        )
    return float(pred.right.value)


def failing_measure(campaign: Campaign, samples: int, seed: int = 0) -> tuple[float, float, float]:
    """(fraction, 95 % lo, hi) of the envelope's box where the steady offset exceeds the bound."""
    from scipy.stats import binomtest

    _, scenario = campaign.scenarios[0]
    params = scenario.vehicle.params
    r = threshold(campaign)
    rng = np.random.default_rng(seed)
    hits, done, chunk = 0, 0, 1_000_000
    while done < samples:
        n = min(chunk, samples - done)
        values = {name: rng.uniform(args[0], args[1], n) for name, (_, args) in sorted(campaign.envelope.items())}
        hits += int(np.sum(steady_offset(values, params.mass, params.g) > r))
        done += n
    ci = binomtest(hits, samples).proportion_ci(0.95, method="exact")
    return hits / samples, float(ci.low), float(ci.high)


def run(campaign: Campaign, method: str, seeds: int, budget: int, threads: int) -> list[int | None]:
    """Simulations to the first violation (None: not falsified within the budget) for each seed."""
    out: list[int | None] = []
    for seed in range(seeds):
        search = replace(campaign.search, method=method, seed=seed, budget=budget, worst_case=False)
        result = run_campaign(replace(campaign, search=search), threads=threads)
        if result.interrupted:
            raise KeyboardInterrupt
        out.append(result.findings[0].first_violation)
    return out


def row(name: str, firsts: list[int | None], budget: int) -> str:
    hit = [n for n in firsts if n is not None]
    rate = f"{len(hit)}/{len(firsts)}"
    med = f"{statistics.median(hit):g}" if hit else "-"
    span = f"{min(hit)}-{max(hit)}" if hit else "-"
    return f"| {name:<13} | {budget:>6} | {rate:>10} | {med:>18} | {span:>9} |"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10, help="seeds per method (default 10)")
    ap.add_argument("--budget", type=int, default=None, help="simulations per search (default: the campaign's)")
    ap.add_argument("--threads", type=int, default=2, help="threads per batch (default 2)")
    ap.add_argument("--samples", type=int, default=10_000_000, help="uniform samples for the region's measure")
    args = ap.parse_args(argv)
    for name in ("seeds", "threads", "samples"):
        if getattr(args, name) < 1:
            ap.error(f"--{name}: expected an integer >= 1, got {getattr(args, name)}")
    if args.budget is not None and args.budget < 1:
        ap.error(f"--budget: expected an integer >= 1, got {args.budget}")
    try:
        campaign = load_campaign(CAMPAIGN)
    except QuadflError as exc:
        print(f"bench_falsify: error: {exc}", file=sys.stderr)
        return 2
    budget = args.budget or campaign.search.budget

    p, lo, hi = failing_measure(campaign, args.samples)
    print(f"campaign {CAMPAIGN}: {len(campaign.envelope)} parameters, requirement {campaign.requirements[0].formula!r}")
    print(
        f"failing region (steady state of eq. 15, {args.samples:.0e} uniform samples): {p:.3g} of the box "
        f"(95 % CI {lo:.3g} .. {hi:.3g}); {budget} uniform draws hit it with probability {1 - (1 - p) ** budget:.3f}"
        + (f"; random search needs 1 / p = {1 / p:.0f} simulations on average to its first violation" if p else "")
    )
    t0 = time.perf_counter()
    results = {}
    for method, label in (("falsify", "CMA-ES"), ("random", "random search")):
        t = time.perf_counter()
        results[label] = run(campaign, method, args.seeds, budget, args.threads)
        print(f"{label}: first violations {results[label]} ({time.perf_counter() - t:.1f} s)")
    wall = time.perf_counter() - t0
    print()
    print("| method        | budget | falsified  | median sims to FV  | range     |")
    print("|---------------|-------:|-----------:|-------------------:|----------:|")
    for label, firsts in results.items():
        print(row(label, firsts, budget))
    print()
    print(f"wall time {wall:.1f} s ({args.seeds} seeds x 2 methods, {args.threads} threads)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
