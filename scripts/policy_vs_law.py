"""Where the shipped hover policy fails and the paper's law does not, and the reverse.

    .venv/bin/python scripts/policy_vs_law.py [--sims 400] [--seed 0]

Draws ``--sims`` points of the built-in campaign ``policy-hover``'s envelope (Monte Carlo, seed
``--seed``), flies each point with both of the campaign's controllers (the same plant, wind, lag and
initial error for both), judges every requirement on each flight, and prints per requirement how
many points both pass, only the policy fails, only the law fails, and both fail. For each group of
disagreement it prints which parameters set it apart: the mean of each parameter in the group, in
units of its envelope interval (0 = the lower bound, 1 = the upper bound; 0.5 is the envelope's
middle) and its mean distance from the middle (0 the middle, 1 a bound), and the group's worst point.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sims", type=int, default=400)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    if args.sims < 1:
        print("quadfl: error: --sims must be at least 1", file=sys.stderr)
        return 2

    from quadfl.studies.sweep import sample
    from quadfl.verify.campaign import envelope_spec, load_campaign
    from quadfl.verify.search import _simulate_and_judge, make_controller, signal_names

    camp = load_campaign("policy-hover")
    ((label, scenario),) = camp.scenarios
    values = sample(envelope_spec(scenario, camp.envelope, args.sims, args.seed))
    names = sorted(camp.envelope)
    reqs = camp.requirements
    rob = {}
    for ref in camp.controllers:
        ctrl = make_controller(camp, ref, scenario)
        _, _, r = _simulate_and_judge(scenario, ctrl, reqs, signal_names(reqs), values, args.sims, args.threads)
        rob["policy" if ref.startswith("onnx:") else ref] = r
    pol, law = rob["policy"], rob["paper"]
    box = {k: camp.envelope[k][1] for k in names}
    unit = {k: (values[k] - box[k][0]) / (box[k][1] - box[k][0]) for k in names}
    print(f"policy-hover: {args.sims} envelope points (seed {args.seed}), each flown by the policy and the paper's law")
    for r, req in enumerate(reqs):
        p_ok, l_ok = pol[r] >= 0, law[r] >= 0
        groups = {
            "both pass": p_ok & l_ok,
            "policy fails, law passes": ~p_ok & l_ok,
            "law fails, policy passes": p_ok & ~l_ok,
            "both fail": ~p_ok & ~l_ok,
        }
        print(f"\n{req.name}: {req.formula}")
        print("  " + ", ".join(f"{k}: {int(v.sum())}" for k, v in groups.items()))
        for g in ("policy fails, law passes", "law fails, policy passes"):
            mask = groups[g]
            if not mask.any():
                continue
            print(f"  {g} ({int(mask.sum())}): mean position in the envelope (0 lower bound, 1 upper) and mean")
            print("    distance from its middle (0 middle, 1 a bound); over all points about 0.50 each:")
            for k in names:
                m = float(unit[k][mask].mean())
                dist = float(np.abs(2.0 * unit[k][mask] - 1.0).mean())
                flag = "  <-" if abs(m - 0.5) > 0.15 or abs(dist - 0.5) > 0.15 else ""
                print(f"    {k:<26} {m:5.2f} {dist:5.2f}{flag}")
            who = pol if g.startswith("policy") else law
            i = int(np.flatnonzero(mask)[np.argmin(who[r][mask])])
            pt = ", ".join(f"{k}={values[k][i]:.3g}" for k in names)
            print(f"    worst: robustness policy {pol[r][i]:+.3g}, law {law[r][i]:+.3g} at {pt}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
