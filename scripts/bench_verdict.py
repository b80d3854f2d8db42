"""Benchmark: what writing a campaign's verdict files costs beside its simulations.

Runs a campaign (default the built-in ``paper-acceptance``) in-process with
:func:`quadfl.verify.search.run_campaign`, then writes its verdict (``verdict.json``, ``.md``, ``.html``
with its figures, the counterexamples and their reruns) with :func:`quadfl.verify.verdict.write_verdict`
into a temporary folder, and prints both wall times and their ratio, measured in the same run on the
same machine. The verdict-writing time includes importing matplotlib (a fresh ``quadfl verify``
process pays it too), so the script runs in a fresh interpreter each time it is called.

Usage: ``.venv/bin/python scripts/bench_verdict.py [CAMPAIGN] [--threads K]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("campaign", nargs="?", default="paper-acceptance", help="campaign file or built-in name")
    parser.add_argument("--threads", type=int, default=None, help="threads per batch (default: all CPUs)")
    args = parser.parse_args()

    from quadfl.verify.campaign import load_campaign
    from quadfl.verify.search import run_campaign
    from quadfl.verify.verdict import write_verdict

    campaign = load_campaign(args.campaign)
    run_campaign(campaign, threads=args.threads)  # warm-up: compiled kernels, MuJoCo models, imports
    t0 = time.perf_counter()
    result = run_campaign(campaign, threads=args.threads)
    simulate = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        paths = write_verdict(result, out)
        write = time.perf_counter() - t0
    n_sim = sum(1 for _ in {(f.scenario, f.controller) for f in result.findings})
    print(f"campaign {campaign.name}: {len(result.findings)} findings, {len(paths)} files")
    print(f"  simulations (run_campaign, {n_sim} scenario x controller pairs): {simulate:.3f} s")
    print(f"  verdict files (write_verdict):                                 {write:.3f} s")
    print(f"  ratio verdict / simulations: {write / simulate:.3f}")
    print(f"  verdict share of the campaign (verdict / (simulations + verdict)): {write / (simulate + write):.1%}")


if __name__ == "__main__":
    main()
