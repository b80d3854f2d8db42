"""Cross-validate every vehicle: MuJoCo against the analytic model, open and closed loop.

For each vehicle (the presets and the example MJCFs in examples/vehicles/, or those named):

* held commands: the same held random commands on MuJoCo and on eqs. (3)-(4) with the vehicle's
  mass, COM, full inertia tensor and allocation B (``quadfl.sim.plant.held_command_gap``); both are
  RK4, so the gap is O(dt^4): it must fall about 16x when dt halves (ratio 10-25 passes);
* closed loop: the paper's law (CG1) on a ramped circle from hover, MuJoCo (command held over each
  step) against the continuous analytic loop; the gap is the O(dt) hold error: ratio 1.6-2.5 passes.

Prints one row per vehicle and exits 1 if any ratio is outside its band::

    python scripts/vehicle_crossval.py                 # all
    python scripts/vehicle_crossval.py crazyflie examples/vehicles/xframe.xml
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from quadfl.model.vehicle import PRESETS, parse_vehicle
from quadfl.scenario.format import parse_scenario
from quadfl.sim.plant import held_command_gap
from quadfl.sim.run.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = [
    *PRESETS,
    str(ROOT / "examples" / "vehicles" / "xframe.xml"),
    str(ROOT / "examples" / "vehicles" / "micro-wrench.xml"),
]


def vehicle_of(name: str):
    return parse_vehicle({"mjcf": name} if name.endswith(".xml") else {"preset": name})


def closed_loop_gap(vehicle, dt: float, duration: float = 2.0) -> float:
    """max |p_mujoco - p_analytic| [m] of the paper's law on a ramped circle started at hover."""
    size = (
        float(np.max(np.linalg.norm(vehicle.params.rotor_positions[:, :2], axis=1)))
        if vehicle.params.allocation_B is None
        else 0.05
    )
    r = float(np.clip(10 * size, 0.2, 2.0))  # a circle of about ten arm lengths
    s = "(0.5*(t - 1 + exp(-t)))"
    # CG2 (soft) suits a moment-limited micro quad as well as the rest; limits off: the continuous
    # analytic loop has none.
    data = {
        "name": "crossval",
        "duration": duration,
        "dt": dt,
        "gains": "CG2",
        "initial": {"position": [r, 0.0, 1.0]},
        "reference": {"x": f"{r}*cos{s}", "y": f"{r}*sin{s}", "z": "1", "yaw": f"0.2*{s}"},
    }
    sc = replace(parse_scenario(data), vehicle=replace(vehicle, params=replace(vehicle.params, rotor_limits=None)))
    return float(np.abs(simulate(sc, "mujoco").position - simulate(sc, "analytic").position).max())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "vehicles", nargs="*", default=DEFAULT, help="presets or MJCF paths (default: all presets and examples)"
    )
    args = parser.parse_args(argv)
    ok = True
    print(
        f"{'vehicle':<18} {'held 4 ms':>10} {'held 2 ms':>10} {'ratio':>6}   {'loop 2 ms':>10} {'loop 1 ms':>10} {'ratio':>6}"
    )
    for name in args.vehicles:
        v = vehicle_of(name)
        (g4, w4), (g2, w2) = held_command_gap(v, 0.004), held_command_gap(v, 0.002)
        c2, c1 = closed_loop_gap(v, 0.002), closed_loop_gap(v, 0.001)
        r_held, r_loop = g4.max() / g2.max(), c2 / c1
        good = 10 < r_held < 25 and 1.6 < r_loop < 2.5 and w4 == w2 == 0
        ok &= good
        print(
            f"{v.name:<18} {g4.max():10.2e} {g2.max():10.2e} {r_held:6.1f}   {c2:10.2e} {c1:10.2e} {r_loop:6.2f}"
            f"{'' if good else '   FAILED'}"
        )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
