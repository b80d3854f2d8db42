"""Delay margin of the paper's loop: predicted by the linearised loop (15), measured in closed loop.

Predicted: with the law's exact cancellation, each position axis is the chain of four integrators
e'''' = v closed by v = -(K4 e''' + K3 e'' + K2 e' + K1 e) (eq. 15; yaw: two integrators with
k_psi1, k_psi2). A transport delay tau on the state the law reads multiplies the loop gain
L(s) = (K4 s^3 + K3 s^2 + K2 s + K1) / s^4 by e^(-s tau); the loop stays stable while tau is below
the delay margin PM / omega_c (python-control's ``margin``: phase margin PM at crossover omega_c).

Measured: ``[realism] latency`` (:mod:`quadfl.sim.run.effects`), the paper's law on the paper's vehicle,
hovering after a 0.1 m offset (the linear regime); a delay is unstable when the error envelope over
the last quarter of the run exceeds the first quarter's. Bisection on whole steps of dt.

    .venv/bin/python scripts/delay_margin.py [--gains CG1] [--dt 0.001] [--duration 12] [--engine analytic]
"""

from __future__ import annotations

import argparse
import math
import time

import control
import numpy as np

from quadfl.control.gains import NAMED_GAINS
from quadfl.scenario.format import parse_scenario
from quadfl.sim.run.simulate import simulate


def predicted(gains) -> tuple[float, float, float]:
    """(delay margin [s], phase margin [deg], crossover [rad/s]) of the slowest loop of (15)."""
    best = (math.inf, 0.0, 0.0)
    K = np.asarray(gains.K, float)
    loops = [control.tf(K[::-1, ax].tolist(), [1, 0, 0, 0, 0]) for ax in range(3)]
    loops.append(control.tf([gains.k_psi[1], gains.k_psi[0]], [1, 0, 0]))
    for L in loops:
        _, pm, _, wc = control.margin(L)
        dm = math.radians(pm) / wc
        if dm < best[0]:
            best = (dm, pm, wc)
    return best


def growth(latency: float, gains_name: str, dt: float, duration: float, engine: str) -> tuple[float, str]:
    """Late / early error envelope ratio of a hover after a 0.1 m offset with this latency [s]."""
    data = {
        "name": "delay-margin",
        "duration": duration,
        "dt": dt,
        "gains": gains_name,
        "engine": engine,
        "initial": {"position": [0.1, -0.05, 1.05]},
        "reference": {"x": "0", "y": "0", "z": "1", "yaw": "0"},
        "realism": {"latency": latency} if latency > 0 else {},
    }
    sc = parse_scenario(data)
    log = simulate(sc, max_position_error=50.0)
    if log.metadata["status"] != "completed":
        return math.inf, log.metadata["status"]
    e = np.linalg.norm(log.arrays["position"] - log.arrays["ref_position"], axis=1)
    q = len(e) // 4
    return float(e[-q:].max() / e[q : 2 * q].max()), "completed"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gains", default="CG1", choices=sorted(NAMED_GAINS))
    ap.add_argument("--dt", type=float, default=0.001)
    ap.add_argument("--duration", type=float, default=12.0)
    ap.add_argument("--engine", default="analytic", choices=("analytic", "mujoco"))
    args = ap.parse_args()
    gains = NAMED_GAINS[args.gains]
    dm, pm, wc = predicted(gains)
    print(f"{args.gains}: predicted delay margin {dm * 1e3:.1f} ms (phase margin {pm:.2f} deg at {wc:.3f} rad/s)")
    lo, hi = 0, int(round(3 * dm / args.dt))  # steps: lo stable, hi unstable (checked)
    t0 = time.perf_counter()
    g_hi, _ = growth(hi * args.dt, args.gains, args.dt, args.duration, args.engine)
    if not g_hi > 1.0:
        raise SystemExit(f"latency {hi * args.dt:g} s is still stable; lengthen the search")
    while hi - lo > 1:
        mid = (lo + hi) // 2
        g, status = growth(mid * args.dt, args.gains, args.dt, args.duration, args.engine)
        print(f"  latency {mid * args.dt * 1e3:7.1f} ms: envelope ratio {g:.3g} ({status})")
        lo, hi = (mid, hi) if g <= 1.0 else (lo, mid)
    measured = 0.5 * (lo + hi) * args.dt
    print(
        f"{args.gains}: measured delay margin {measured * 1e3:.1f} ms +- {0.5 * args.dt * 1e3:g} ms "
        f"({args.engine}, dt = {args.dt:g} s), measured / predicted = {measured / dm:.3f} "
        f"[{time.perf_counter() - t0:.1f} s]"
    )


if __name__ == "__main__":
    main()
