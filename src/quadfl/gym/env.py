"""One vehicle as a Gymnasium environment: ``quadfl/Hover-v0`` and ``quadfl/Track-v0``.

The observation and action follow :mod:`quadfl.control.contract` (the environment's contract is
:attr:`QuadflEnv.contract`); one :meth:`QuadflEnv.step` holds the action's rotor forces over one
control period of the scenario's engine (:class:`~quadfl.sim.run.simulator.Simulator`). The options are
:func:`quadfl.gym.setup.make_config`'s; ``docs/gym.md`` lists them with examples.

``step`` returns ``terminated`` where the position error exceeds ``lost_track``, the Euler angles
reach their singularity (|cos theta| below the engine's tolerance) or the simulator ends the run
(a non-finite state or command, MuJoCo's warnings, a state beyond the divergence limit), and
``truncated`` at the episode's horizon. ``info`` holds the verify signals of the true state
(:mod:`quadfl.verify.signals`: ``e_p``, ``tilt``, ``saturated``, ...) as floats, the flags
``lost_track``, ``singular`` and ``diverged``, and ``message`` (the simulator's failure, or "").
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from quadfl.control.contract import PolicyContract
from quadfl.gym.core import Lanes
from quadfl.gym.setup import EnvConfig, make_config

__all__ = ["QuadflEnv", "HoverEnv", "TrackEnv", "observation_space", "action_space"]


def observation_space(contract: PolicyContract) -> gym.spaces.Box:
    """The contract's observation box (float32): unbounded errors and rates, attitude and previous action in [-1, 1]."""
    n = contract.observation_size
    lo = np.full(n, -np.inf, dtype=np.float32)
    hi = np.full(n, np.inf, dtype=np.float32)
    for name in ("attitude", "previous_action"):
        s = contract.slices[name]
        lo[s], hi[s] = -1.0, 1.0
    return gym.spaces.Box(lo, hi, dtype=np.float32)


def action_space() -> gym.spaces.Box:
    """Four actions in [-1, 1] (float32), every mode."""
    return gym.spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)


class QuadflEnv(gym.Env):
    """One vehicle flying a scenario under a policy (``task`` "hover" or "track"; options: :func:`make_config`)."""

    metadata = {"render_modes": []}

    def __init__(self, task: str = "track", config: EnvConfig | None = None, **options: Any):
        self.config = config if config is not None else make_config(task, **options)
        self.contract = self.config.contract
        self.observation_space = observation_space(self.contract)
        self.action_space = action_space()
        self._lanes = Lanes(self.config, 1, single=True)
        self.control_dt = self._lanes.control_dt

    @property
    def simulator(self):
        """The :class:`~quadfl.sim.run.simulator.Simulator` being stepped (rebuilt by a reset where the plant is randomised)."""
        return self._lanes.sim

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs = self._lanes.reset_all(seed)[0]
        return obs, {"t": 0.0}

    def step(self, action):
        obs, reward, terminated, truncated, sig = self._lanes.step(np.asarray(action, dtype=float).reshape(1, 4))
        info: dict[str, Any] = {k: (bool(v[0]) if v.dtype == bool else float(v[0])) for k, v in sig.items()}
        info["message"] = self._lanes.messages()[0]
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), info

    def close(self) -> None:
        self._lanes.close()


class HoverEnv(QuadflEnv):
    """``quadfl/Hover-v0``: hold a target from a random initial error (:data:`quadfl.gym.setup.HOVER_RANDOMIZE`)."""

    def __init__(self, **options: Any):
        super().__init__("hover", **options)


class TrackEnv(QuadflEnv):
    """``quadfl/Track-v0``: follow the scenario's reference (expressions or waypoints)."""

    def __init__(self, **options: Any):
        super().__init__("track", **options)
