"""Train the shipped hover policy: SB3 PPO on quadfl's vector environment, on CPU.

    .venv/bin/python scripts/train_hover.py --seed 0 --out examples/hover

trains ``quadfl/Hover-v0`` on the scenario of the built-in campaign ``policy-hover`` (the paper's
vehicle at a 10 ms step holding (0, 0, 1) m from the environment's random initial error of +-0.5 m,
+-0.5 m/s and +-0.2 rad roll and pitch; ``ctbr`` actions at 100 Hz; 5 s episodes) on N lanes
of one :class:`~quadfl.sim.run.simulator.BatchSimulator` through the SB3 ``VecEnv`` adapter (no
subprocesses), with ``VecNormalize`` observations and rewards, until the time budget
(``--minutes``) or the step budget (``--timesteps``) is spent. Every ``--eval-every`` steps it flies
the deterministic policy on a fixed set of evaluation episodes (seed 10000 + k) and prints a row of
the learning curve: the timesteps, the wall time, and the *hover error*, the RMS position error over
the last 2 s of the episodes (mean over the episodes) with the fraction of episodes lost; the
best evaluated policy without a lost episode is the one kept. The curve goes to ``OUT.curve.csv``
and ``OUT.curve.png``. PPO: 64 steps per lane and update, minibatches of 2048, 5 epochs, a
learning rate falling linearly from 5e-4 to 0 over ``--timesteps``, gamma 0.995, one torch thread
(on a loaded machine two threads wait on each other: 30 times slower, measured).

The stated target: a hover error of at most 10 cm within 10 minutes on 2 CPU cores. Measured
(seed 0, the machine shared by other jobs, load average 8.6 on its 2 cores): 9.8 cm after 4.0M
steps in 469 s wall (242 s of CPU).

It writes, beside ``OUT`` (default ``examples/hover``):

* ``OUT.zip`` (the SB3 model) and ``OUT.vecnormalize.pkl`` (its observation statistics), the kept policy;
* ``OUT.onnx``: the deterministic actor (normalisation included: (obs - mean) / sqrt(var + eps),
  clipped to +-10) exported in float64, so that onnxruntime and the compiled forward pass of
  :mod:`quadfl.control.mlp` agree to rounding; its output is the raw action, which the loader clips;
* ``OUT.policy.toml``: the environment's contract (:class:`quadfl.control.contract.PolicyContract`).

The policy network is small (two tanh layers of 32), so that the files are a few tens of kB and the
forward pass costs little inside the compiled loop.
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import time
from pathlib import Path

import numpy as np

EVAL_SEED = 10_000
EVAL_EPISODES = 32
EPISODE_S = 5.0
TAIL_S = 2.0


def scenario_file() -> Path:
    """The built-in campaign policy-hover's scenario: the paper's vehicle at a 10 ms step (100 Hz)."""
    import quadfl.verify.campaigns as campaigns

    return Path(campaigns.__file__).parent / "scenarios" / "policy-hover.toml"


def build_env(n: int, seed: int):
    from quadfl.gym import make_sb3_vec_env

    return make_sb3_vec_env(
        "hover", n, seed=seed, scenario=str(scenario_file()), action="ctbr", episode_length=EPISODE_S, nthread=1
    )


def evaluate(model, norm, n: int = EVAL_EPISODES) -> tuple[float, float]:
    """(hover error [m], fraction lost) of the deterministic policy over n fixed episodes."""
    env = build_env(n, EVAL_SEED)
    obs = env.reset()
    dt = env.config.control_dt
    steps = round(EPISODE_S / dt)
    tail = round(TAIL_S / dt)
    sq = np.zeros(n)
    alive = np.ones(n, dtype=bool)
    for k in range(steps):
        a, _ = model.predict(norm.normalize_obs(obs), deterministic=True)
        obs, _, done, infos = env.step(a)
        e = np.array([inf["e_p"] for inf in infos])
        if k >= steps - tail:
            sq += np.where(alive, e * e, 0.0)
        # An episode that ends before its horizon was lost (terminated); the adapter resets it.
        alive &= ~(done & (k < steps - 1))
    env.close()
    rms = np.sqrt(sq / tail)
    lost = 1.0 - alive.mean()
    return float(rms[alive].mean()) if alive.any() else float("inf"), float(lost)


def export_onnx(model, norm, path: Path) -> None:
    """The deterministic actor with the observation normalisation, in float64 (module docstring)."""
    import torch
    from torch import nn

    policy = model.policy

    class Actor(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.mean = nn.Parameter(torch.as_tensor(norm.obs_rms.mean, dtype=torch.float64), requires_grad=False)
            std = np.sqrt(norm.obs_rms.var + norm.epsilon)
            self.std = nn.Parameter(torch.as_tensor(std, dtype=torch.float64), requires_grad=False)
            self.clip = float(norm.clip_obs)
            self.net = policy.mlp_extractor.policy_net
            self.head = policy.action_net

        def forward(self, obs):
            x = torch.clamp((obs - self.mean) / self.std, -self.clip, self.clip)
            return self.head(self.net(x))

    actor = Actor().double().eval()
    dummy = torch.zeros((1, policy.observation_space.shape[0]), dtype=torch.float64)
    torch.onnx.export(
        actor,
        (dummy,),
        str(path),
        input_names=["observation"],
        output_names=["action"],
        dynamic_axes={"observation": {0: "batch"}, "action": {0: "batch"}},
        opset_version=17,
        dynamo=False,
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="examples/hover", help="output stem (default examples/hover)")
    ap.add_argument("--n-envs", type=int, default=128)
    ap.add_argument("--timesteps", type=int, default=4_000_000)
    ap.add_argument("--minutes", type=float, default=9.0, help="wall-clock budget of the training [min]")
    ap.add_argument("--eval-every", type=int, default=400_000)
    ap.add_argument(
        "--threads", type=int, default=1, help="torch threads (1: on a loaded machine more threads wait on each other)"
    )
    args = ap.parse_args(argv)

    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    venv = VecNormalize(build_env(args.n_envs, args.seed), norm_obs=True, norm_reward=True, clip_obs=10.0)
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=64,
        batch_size=2048,
        n_epochs=5,
        learning_rate=lambda remaining: 5e-4 * remaining,  # linear to 0 over --timesteps
        gamma=0.995,
        gae_lambda=0.95,
        clip_range=0.2,
        ent_coef=0.0,
        policy_kwargs=dict(net_arch=dict(pi=[32, 32], vf=[64, 64]), activation_fn=torch.nn.Tanh, log_std_init=-1.0),
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    start = time.perf_counter()
    rows: list[tuple[int, float, float, float]] = []

    best = {"err": float("inf"), "steps": 0}

    def checkpoint() -> None:
        err, lost = evaluate(model, venv)
        wall = time.perf_counter() - start
        rows.append((model.num_timesteps, wall, err, lost))
        mark = ""
        if lost == 0.0 and err < best["err"]:  # keep the best evaluated policy (none lost)
            best.update(err=err, steps=model.num_timesteps)
            model.save(str(out.with_suffix(".zip")))
            venv.save(str(out.with_name(out.name + ".vecnormalize.pkl")))
            mark = "  <- kept"
        print(f"{model.num_timesteps:>10d} {wall:>8.1f} {100 * err:>12.2f} {100 * lost:>8.1f}{mark}", flush=True)

    class Budget(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.next_eval = args.eval_every

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next_eval:
                self.next_eval += args.eval_every
                checkpoint()
            return time.perf_counter() - start < 60.0 * args.minutes

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"quadfl/Hover-v0, ctbr, {args.n_envs} lanes, seed {args.seed}, {args.threads} torch threads; "
        f"load average at start {load:.1f} on {os.cpu_count()} CPUs"
    )
    print(f"{'timesteps':>10} {'wall [s]':>8} {'hover err [cm]':>12} {'lost [%]':>8}")
    model.learn(total_timesteps=args.timesteps, callback=Budget())
    if not rows or rows[-1][0] != model.num_timesteps:
        checkpoint()
    train_s = rows[-1][1]
    if best["steps"] == 0:  # no evaluation without a lost episode: the last policy
        model.save(str(out.with_suffix(".zip")))
        venv.save(str(out.with_name(out.name + ".vecnormalize.pkl")))
        best.update(err=rows[-1][2], steps=model.num_timesteps)
    import pickle

    kept = PPO.load(str(out.with_suffix(".zip")), device="cpu")
    with open(out.with_name(out.name + ".vecnormalize.pkl"), "rb") as fh:
        kept_norm = pickle.load(fh)
    export_onnx(kept, kept_norm, out.with_suffix(".onnx"))
    venv.venv.contract.write(out.with_name(out.name + ".policy.toml"))
    with open(out.with_name(out.name + ".curve.csv"), "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["timesteps", "wall_s", "hover_error_m", "lost_fraction"])
        w.writerows(rows)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot([r[0] for r in rows], [100 * r[2] for r in rows], "o-")
    ax.set_xlabel("timesteps")
    ax.set_ylabel("hover error [cm] (RMS, last 2 s)")
    ax.set_yscale("log")
    ax.set_title(f"PPO on quadfl/Hover-v0, {args.n_envs} lanes, seed {args.seed}")
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out.with_name(out.name + ".curve.png"), dpi=120)
    cpu = time.process_time()
    print(
        f"trained {model.num_timesteps} steps in {train_s:.0f} s ({cpu:.0f} s of CPU); kept the policy of "
        f"{best['steps']} steps, hover error {100 * best['err']:.2f} cm; wrote {out}.zip, .vecnormalize.pkl, "
        ".onnx, .policy.toml, .curve.csv, .curve.png"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
