"""N vehicles as one Gymnasium vector environment on :class:`~quadfl.sim.run.simulator.BatchSimulator`.

``gymnasium.make_vec("quadfl/Track-v0", num_envs=N, vectorization_mode="vector_entry_point", ...)``
builds it: one MuJoCo batch (or N compiled analytic plants) stepped in one call per control step,
no subprocesses. Lane k after ``reset(seed=s)`` equals the single environment after
``reset(seed=s + k)`` given the same actions, bit for bit, until either one is reset again (a
single environment redraws its randomised plant at every reset; a vector environment's lanes keep
theirs across their automatic resets and redraw them when the whole environment is reset).

Automatic reset follows Gymnasium's default (``AutoresetMode.NEXT_STEP``): the step after a lane's
episode ended resets that lane (its action ignored) and returns its first observation, reward 0.
``info`` holds each verify signal (N,) plus ``lost_track``, ``singular``, ``diverged`` (N,) bool, and
``message`` (N,) (the simulator's failure, "" on the other lanes) on a step where a lane failed.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from quadfl.gym.core import Lanes
from quadfl.gym.env import action_space, observation_space
from quadfl.gym.setup import EnvConfig, make_config

__all__ = ["QuadflVectorEnv", "HoverVectorEnv", "TrackVectorEnv"]


class QuadflVectorEnv(VectorEnv):
    """``num_envs`` vehicles of one configuration (options: :func:`quadfl.gym.setup.make_config`)."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, task: str = "track", num_envs: int = 1, config: EnvConfig | None = None, **options: Any):
        self.config = config if config is not None else make_config(task, **options)
        self.contract = self.config.contract
        self.num_envs = int(num_envs)
        self.single_observation_space = observation_space(self.contract)
        self.single_action_space = action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.lanes = Lanes(self.config, self.num_envs, single=False)
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self.control_dt = self.lanes.control_dt

    @property
    def simulator(self):
        """The :class:`~quadfl.sim.run.simulator.BatchSimulator` being stepped."""
        return self.lanes.sim

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._np_random, self._np_random_seed = gym.utils.seeding.np_random(seed)
        obs = self.lanes.reset_all(seed)
        self._autoreset[:] = False
        return obs, {"t": np.zeros(self.num_envs)}

    def step(self, actions):
        obs, reward, terminated, truncated, info = self.lanes.step(np.asarray(actions, dtype=float))
        if info["diverged"].any():  # the simulator's failure messages, "" on the other lanes
            info["message"] = np.array(self.lanes.messages(), dtype=object)
        again = self._autoreset
        if again.any():
            idx = np.flatnonzero(again)
            obs = self.lanes.reset_lanes(idx)
            reward[idx] = 0.0
            terminated[idx] = False
            truncated[idx] = False
        self._autoreset = terminated | truncated
        return obs, reward, terminated, truncated, info

    def close_extras(self, **kwargs: Any) -> None:
        self.lanes.close()


class HoverVectorEnv(QuadflVectorEnv):
    """The vector form of ``quadfl/Hover-v0``."""

    def __init__(self, num_envs: int = 1, **options: Any):
        super().__init__("hover", num_envs, **options)


class TrackVectorEnv(QuadflVectorEnv):
    """The vector form of ``quadfl/Track-v0``."""

    def __init__(self, num_envs: int = 1, **options: Any):
        super().__init__("track", num_envs, **options)
