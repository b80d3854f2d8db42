"""Gymnasium environments on the stepping engine (the optional extra ``quadfl[rl]``).

Importing this package registers

* ``quadfl/Hover-v0`` (:class:`~quadfl.gym.env.HoverEnv`): hold a target from a random initial error;
* ``quadfl/Track-v0`` (:class:`~quadfl.gym.env.TrackEnv`): follow a scenario's reference;

each with a native vector form (``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")``,
:mod:`quadfl.gym.vector`) on :class:`~quadfl.sim.run.simulator.BatchSimulator`, and an SB3 ``VecEnv``
(:func:`~quadfl.gym.sb3.make_sb3_vec_env`). ``gymnasium.make("quadfl.gym:quadfl/Track-v0")`` imports
it on the way. The observation and action contract is :mod:`quadfl.control.contract`'s; the
options are :func:`~quadfl.gym.setup.make_config`'s (``docs/gym.md``).
"""

from __future__ import annotations

import gymnasium

from quadfl.gym.env import HoverEnv, QuadflEnv, TrackEnv
from quadfl.gym.setup import EnvConfig, make_config
from quadfl.gym.vector import HoverVectorEnv, QuadflVectorEnv, TrackVectorEnv

__all__ = [
    "QuadflEnv",
    "HoverEnv",
    "TrackEnv",
    "QuadflVectorEnv",
    "HoverVectorEnv",
    "TrackVectorEnv",
    "EnvConfig",
    "make_config",
    "make_sb3_vec_env",
    "IDS",
]

IDS = ("quadfl/Hover-v0", "quadfl/Track-v0")
"""The registered environment ids."""

for _id, _name in zip(IDS, ("Hover", "Track")):
    if _id not in gymnasium.registry:
        gymnasium.register(
            id=_id,
            entry_point=f"quadfl.gym.env:{_name}Env",
            vector_entry_point=f"quadfl.gym.vector:{_name}VectorEnv",
        )


def make_sb3_vec_env(*args, **kwargs):
    """:func:`quadfl.gym.sb3.make_sb3_vec_env` (stable-baselines3 imported on call)."""
    from quadfl.gym.sb3 import make_sb3_vec_env as make

    return make(*args, **kwargs)
