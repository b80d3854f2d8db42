"""The environments' default tracking reward, per control step and lane.

    r = alive - w_p e_p - w_omega |omega_B| - w_a |a|^2 - terminated * w_end

with e_p = |p - p_r| [m] (the true state, as ``verify``'s signal), omega_B the true body rate
[rad/s], a the action in [-1, 1] (0 is hover), and the defaults alive = 2, w_p = 1 /m,
w_omega = 0.05 s/rad, w_a = 0.02, w_end = 10. With the default lost-track threshold of 2 m a live
step earns at least about 0 and a step on the reference 2: surviving pays, and ending an episode
early costs w_end. Replace it with ``reward=callable(signals, action, observation) -> (N,)``: the
signals are the step's ``info`` (verify's names, each (N,)), the action (N, 4) clipped to [-1, 1]
and the observation (N, D).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["TrackingReward", "tracking_reward"]


@dataclass(frozen=True)
class TrackingReward:
    """The default reward's weights (module docstring)."""

    alive: float = 2.0
    position: float = 1.0  # per m of e_p
    rate: float = 0.05  # per rad/s of |omega_B|
    action: float = 0.02  # per |a|^2
    termination: float = 10.0  # once, on the step that ends an episode by failure

    def __call__(
        self, signals: dict[str, np.ndarray], action: np.ndarray, observation: np.ndarray, terminated: np.ndarray
    ) -> np.ndarray:
        a = action
        a2 = a[:, 0] * a[:, 0] + a[:, 1] * a[:, 1] + a[:, 2] * a[:, 2] + a[:, 3] * a[:, 3]
        r = self.alive - self.position * signals["e_p"] - self.rate * signals["omega"] - self.action * a2
        r = r - self.termination * terminated
        return np.where(np.isfinite(r), r, -self.termination)


_DEFAULT = TrackingReward()


def tracking_reward(
    signals: dict[str, np.ndarray], action: np.ndarray, observation: np.ndarray, terminated: np.ndarray
) -> np.ndarray:
    """The default :class:`TrackingReward` (N,)."""
    return _DEFAULT(signals, action, observation, terminated)
