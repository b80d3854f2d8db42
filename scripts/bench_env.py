"""Environment steps per second: quadfl.gym against RotorPy's QuadrotorEnv and PyFlyt's QuadX, in one run.

Every figure is measured in this run on this machine, and the ratios are between figures of this
run. A "step" is one control step of one vehicle (a vector of N makes N steps per call).

* **Vector** (N = 1, 64, 1024 lanes at 100 Hz): ``quadfl/Hover-v0``'s vector environment
  (:class:`quadfl.gym.vector.HoverVectorEnv`, rotor-force actions) against RotorPy's
  ``QuadrotorEnv`` (``cmd_motor_thrusts``, the Crazyflie, aerodynamics on, CPU torch: the better
  of 1 thread and the machine's cores), both holding hover-ish actions (a small random perturbation
  of hover). Physics steps: RotorPy integrates one RK4 step of 10 ms per control step (``sim_rate = 100``). quadfl
  runs its scenario's 1 ms step: MuJoCo (10 ``mj_step`` per control step, one ``mujoco.batch``
  for the lanes) and the compiled analytic RK4 (10 steps); and both at RotorPy's 10 ms (one step).
* **One environment** at 40 Hz (a divisor of PyFlyt's 120 Hz loop): ``gymnasium.make("quadfl/Hover-v0")``
  (wrappers included, MuJoCo, 1 ms: 25 steps per control step; and at PyFlyt's 1/240 s: 6 steps)
  against ``gymnasium.make("PyFlyt/QuadX-Hover-v4", agent_hz=40)`` (PyBullet at 240 Hz, 6 steps).
  PyFlyt pins numpy < 2, which the project's venv cannot take: it runs in its own interpreter
  (``--pyflyt-python``, default ``/tmp/pyflyt-venv/bin/python``; make one with
  ``python3.11 -m venv /tmp/pyflyt-venv && /tmp/pyflyt-venv/bin/pip install pyflyt``), timed there
  with the same loop. gym-pybullet-drones is not on the package index here (``pip install
  gym-pybullet-drones`` finds no distribution), so it is not measured.

The machine's load average is printed before and after (other processes share its cores): read the
ratios, measured under the same load, rather than the absolute rates.

    .venv/bin/python scripts/bench_env.py [--seconds 2] [--sizes 1,64,1024] [--nthread 2] [--skip-rotorpy] [--skip-pyflyt]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

PYFLYT_LOOP = r"""
import sys, time, numpy as np, gymnasium as gym, PyFlyt.gym_envs  # noqa
hz, seconds = int(sys.argv[1]), float(sys.argv[2])
env = gym.make("PyFlyt/QuadX-Hover-v4", agent_hz=hz)
env.reset(seed=0)
rng = np.random.default_rng(0)
a = np.zeros(env.action_space.shape, np.float64)
def run(t_end):
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < t_end:
        _, _, term, trunc, _ = env.step(a + 0.01 * rng.standard_normal(a.shape))
        n += 1
        if term or trunc:
            env.reset()
    return n / (time.perf_counter() - t0)
run(0.3)
print(run(seconds))
"""


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (1 min), {five:.2f} (5 min) on {os.cpu_count()} cores"


def timed(step, seconds: float, per_call: int) -> float:
    """Steps per second of ``step()`` (each call ``per_call`` steps), after a short warm-up."""
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < min(0.3, seconds / 4):
        step()
    calls, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        step()
        calls += 1
    return calls * per_call / (time.perf_counter() - t0)


def quadfl_vector(n: int, engine: str, dt: float | None, seconds: float, nthread: int) -> float:
    from quadfl.gym import HoverVectorEnv

    env = HoverVectorEnv(
        num_envs=n, engine=engine, dt=dt, control_rate=100.0, randomize={}, lost_track=None, nthread=nthread
    )
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    pert = 0.01 * rng.standard_normal((16, n, 4)).astype(np.float32)
    k = [0]

    def step():
        env.step(pert[k[0] % 16])
        k[0] += 1

    rate = timed(step, seconds, n)
    env.close()
    return rate


def quadfl_single(hz: float, dt: float | None, seconds: float) -> float:
    import gymnasium as gym

    import quadfl.gym  # noqa: F401

    env = gym.make("quadfl/Hover-v0", control_rate=hz, dt=dt, randomize={}, lost_track=None)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    pert = 0.01 * rng.standard_normal((16, 4)).astype(np.float32)
    k = [0]

    def step():
        _, _, term, trunc, _ = env.step(pert[k[0] % 16])
        k[0] += 1
        if term or trunc:
            env.reset()

    return timed(step, seconds, 1)


def rotorpy_vector(n: int, seconds: float, threads: int) -> float:
    import torch
    from rotorpy.learning.quadrotor_environments import QuadrotorEnv
    from rotorpy.vehicles.crazyflie_params import quad_params

    torch.set_num_threads(threads)
    m, g = quad_params["mass"], 9.81
    k_eta = quad_params["k_eta"]
    w_hover = float(np.sqrt(m * g / (4 * k_eta)))
    init = {
        "x": torch.zeros(n, 3).double(),
        "v": torch.zeros(n, 3).double(),
        "q": torch.tensor([0, 0, 0, 1]).repeat(n, 1).double(),
        "w": torch.zeros(n, 3).double(),
        "wind": torch.zeros(n, 3).double(),
        "rotor_speeds": torch.full((n, 4), w_hover).double(),
    }
    env = QuadrotorEnv(n, initial_states=init, control_mode="cmd_motor_thrusts", sim_rate=100, aero=True, max_time=10)
    env.reset()
    # The action that is hover under its min-max map of [-1, 1] to [k_eta w_min^2, k_eta w_max^2].
    f_lo, f_hi = k_eta * quad_params["rotor_speed_min"] ** 2, k_eta * quad_params["rotor_speed_max"] ** 2
    a_hover = 2 * (m * g / 4 - f_lo) / (f_hi - f_lo) - 1
    rng = np.random.default_rng(0)
    pert = (a_hover + 0.01 * rng.standard_normal((16, n, 4))).astype(np.float32)
    k = [0]

    def step():
        env.step(pert[k[0] % 16])
        k[0] += 1

    return timed(step, seconds, n)


def pyflyt_single(python: str, hz: int, seconds: float) -> float | str:
    if not Path(python).exists():
        return f"not measured: no interpreter {python} (see the module docstring)"
    out = subprocess.run(
        [python, "-c", PYFLYT_LOOP, str(hz), str(seconds)], capture_output=True, text=True, timeout=600
    )
    if out.returncode != 0:
        return f"not measured: {out.stderr.strip().splitlines()[-1] if out.stderr.strip() else out.returncode}"
    return float(out.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="timing per figure [s]")
    ap.add_argument("--sizes", default="1,64,1024", help="vector sizes N")
    ap.add_argument("--nthread", type=int, default=2, help="MuJoCo batch threads")
    ap.add_argument("--pyflyt-python", default="/tmp/pyflyt-venv/bin/python")
    ap.add_argument("--skip-rotorpy", action="store_true")
    ap.add_argument("--skip-pyflyt", action="store_true")
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    threads = sorted({1, os.cpu_count() or 1})
    print(f"before: {load()}")
    rows = []
    print("\nvector environments at 100 Hz (steps/s = vehicles x control steps per second)")
    print(
        f"{'N':>6} {'quadfl mujoco 1ms':>18} {'mujoco 10ms':>12} {'analytic 1ms':>13} {'analytic 10ms':>14} "
        f"{'RotorPy rk4 10ms':>17}"
    )
    for n in sizes:
        mj = quadfl_vector(n, "mujoco", None, args.seconds, args.nthread)
        mj10 = quadfl_vector(n, "mujoco", 0.01, args.seconds, args.nthread)
        an = quadfl_vector(n, "analytic", None, args.seconds, args.nthread)
        an10 = quadfl_vector(n, "analytic", 0.01, args.seconds, args.nthread)
        rp_each = [float("nan")] if args.skip_rotorpy else [rotorpy_vector(n, args.seconds, t) for t in threads]
        rp = max(rp_each)  # RotorPy's best torch thread count (a loaded machine can favour one thread)
        rows.append((n, mj, mj10, an, an10, rp))
        each = ", ".join(f"{t} thread(s) {r:.0f}" for t, r in zip(threads, rp_each))
        print(f"{n:>6} {mj:>18.0f} {mj10:>12.0f} {an:>13.0f} {an10:>14.0f} {rp:>17.0f}   (RotorPy: {each})")
    print("\nratios to RotorPy at the same N (same control rate, this run)")
    for n, mj, mj10, an, an10, rp in rows:
        print(
            f"  N = {n:>5}: mujoco 1 ms {mj / rp:6.2f}x   mujoco 10 ms {mj10 / rp:6.2f}x   "
            f"analytic 1 ms {an / rp:6.2f}x   analytic 10 ms {an10 / rp:6.2f}x"
        )
    print("\none environment at 40 Hz, gymnasium.make with its wrappers")
    q1 = quadfl_single(40.0, None, args.seconds)
    q240 = quadfl_single(40.0, 1.0 / 240.0, args.seconds)
    pf = "skipped" if args.skip_pyflyt else pyflyt_single(args.pyflyt_python, 40, args.seconds)
    print(f"  quadfl MuJoCo, 1 ms step (25 per control step):        {q1:8.0f} steps/s")
    print(f"  quadfl MuJoCo, 1/240 s step (6 per control step):      {q240:8.0f} steps/s")
    if isinstance(pf, float):
        print(f"  PyFlyt QuadX-Hover-v4, PyBullet 1/240 s (6 per step):  {pf:8.0f} steps/s")
        print(f"  ratios: quadfl 1 ms / PyFlyt {q1 / pf:.2f}x   quadfl 1/240 s / PyFlyt {q240 / pf:.2f}x")
    else:
        print(f"  PyFlyt: {pf}")
    print(f"\nafter: {load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
