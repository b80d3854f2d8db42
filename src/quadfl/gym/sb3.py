"""A Stable-Baselines3 ``VecEnv`` over N lanes of one :class:`~quadfl.sim.run.simulator.BatchSimulator`:
SB3 trains on N vehicles with no subprocesses.

SB3's convention (automatic reset in the same step): a lane whose episode ended returns its next
episode's first observation, its last one in ``infos[k]["terminal_observation"]`` and, where the
horizon cut it, ``infos[k]["TimeLimit.truncated"] = True``. ``infos[k]`` also holds the signals of
``info_signals`` (verify's names; default ``e_p``, ``tilt``, ``saturated``) as floats.
stable-baselines3 is imported when :func:`make_sb3_vec_env` is called, not before.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from quadfl.gym.core import Lanes
from quadfl.gym.env import action_space, observation_space
from quadfl.gym.setup import make_config

__all__ = ["make_sb3_vec_env", "SB3_INFO"]

SB3_INFO = ("e_p", "tilt", "saturated")
"""The signals each lane's info carries by default (a dict per lane per step costs time at large N)."""


def make_sb3_vec_env(task: str = "hover", num_envs: int = 64, *, seed: int | None = None, **options: Any):
    """An SB3 ``VecEnv`` of ``num_envs`` lanes (options: :func:`quadfl.gym.setup.make_config`, plus
    ``info_signals``); ``seed`` seeds lane k with seed + k at the first reset."""
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv

    sb3_info = tuple(options.pop("info_signals", SB3_INFO))
    config = make_config(task, info_signals=[s for s in sb3_info if s not in ("saturated", "sat_time")], **options)

    class QuadflSB3VecEnv(VecEnv):
        """N quadfl lanes as an SB3 VecEnv (same-step automatic reset)."""

        def __init__(self) -> None:
            self.config = config
            self.contract = config.contract
            self.lanes = Lanes(config, num_envs, single=False)
            self._seed = seed
            self._actions: np.ndarray | None = None
            self.info_names = sb3_info
            self.render_mode = None
            super().__init__(num_envs, observation_space(self.contract), action_space())

        def reset(self):
            obs = self.lanes.reset_all(self._seed)
            self._seed = None
            self.reset_infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
            return obs

        def step_async(self, actions: np.ndarray) -> None:
            self._actions = np.asarray(actions, dtype=float)

        def step_wait(self):
            assert self._actions is not None
            obs, reward, terminated, truncated, sig = self.lanes.step(self._actions)
            done = terminated | truncated
            cols = {k: sig[k].tolist() for k in self.info_names}
            infos: list[dict[str, Any]] = [{k: cols[k][i] for k in cols} for i in range(self.num_envs)]
            if done.any():
                idx = np.flatnonzero(done)
                last = obs.copy()
                obs = self.lanes.reset_lanes(idx)
                for i in idx.tolist():
                    infos[i]["terminal_observation"] = last[i]
                    infos[i]["TimeLimit.truncated"] = bool(truncated[i])
            return obs, reward.astype(np.float32), done, infos

        def close(self) -> None:
            self.lanes.close()

        def get_attr(self, attr_name: str, indices=None) -> list[Any]:
            return [getattr(self, attr_name)] * len(list(self._get_indices(indices)))

        def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
            setattr(self, attr_name, value)

        def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
            raise AttributeError(f"QuadflSB3VecEnv has no per-lane environments to call {method_name!r} on")

        def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
            return [False] * len(list(self._get_indices(indices)))

        def seed(self, seed: int | None = None):
            self._seed = seed
            return [None if seed is None else seed + k for k in range(self.num_envs)]

    return QuadflSB3VecEnv()
