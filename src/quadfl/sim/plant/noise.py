"""The realism toggles' stages: the seeded measurement-noise and gust streams and the wind's drag force.

The toggles themselves are :class:`quadfl.scenario.realism.Realism` (a scenario's ``[realism]`` table).
Stream identity: simulation seed ``s`` draws its measurement noise from ``default_rng([s, 0])`` and its
gusts from ``default_rng([s, 1])``, in blocks of :data:`NOISE_BLOCK` steps (streams 2 and 3 are the
estimator's IMU and fix, :mod:`quadfl.sim.plant.estimator`), so a run is deterministic for its seed and
a batched simulation draws exactly its single run's numbers.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from quadfl.model.state import QuadState
from quadfl.sim.engine import GUST_STREAM, MEASUREMENT_STREAM, NOISE_BLOCK, NoiseStream, stream_generator

__all__ = [
    "NoiseStream",
    "BatchNoiseStream",
    "GustStream",
    "add_noise",
    "drag_force",
    "NOISE_BLOCK",
    "MEASUREMENT_STREAM",
    "GUST_STREAM",
]


class BatchNoiseStream:
    """N :class:`NoiseStream` s side by side: sample k of simulation i equals its single stream's."""

    def __init__(self, seeds: np.ndarray, stream: int, dim: int):
        self._rngs = [stream_generator(s, stream) for s in np.asarray(seeds).tolist()]
        self._dim = dim
        self._block = np.empty((len(self._rngs), 0, dim))
        self._i = 0

    def next(self) -> np.ndarray:
        if self._i == self._block.shape[1]:
            self._block = np.stack([g.standard_normal((NOISE_BLOCK, self._dim)) for g in self._rngs])
            self._i = 0
        out = self._block[:, self._i]
        self._i += 1
        return out


def add_noise(state: QuadState, xi: np.ndarray, std: npt.ArrayLike) -> QuadState:
    """Measured state: each field plus std_field * xi, xi (..., 12) standard normal; std (4,) or (..., 4)."""
    std = np.asarray(std, float)
    s = [std[..., j, None] for j in range(4)]
    return QuadState(
        position=state.position + s[0] * xi[..., 0:3],
        velocity=state.velocity + s[1] * xi[..., 3:6],
        attitude=state.attitude + s[2] * xi[..., 6:9],
        attitude_rate=state.attitude_rate + s[3] * xi[..., 9:12],
    )


class GustStream:
    """Gust velocity g_k (3,) or (N, 3): first-order Gauss-Markov, g_{k+1} = a g_k + sigma sqrt(1 - a^2) xi.

    Starts stationary (g_0 = sigma xi_0); a = exp(-dt / gust_time).
    """

    def __init__(
        self, noise: NoiseStream | BatchNoiseStream, sigma: npt.ArrayLike, dt: float, gust_time: npt.ArrayLike
    ) -> None:
        self._noise = noise
        self._a = np.exp(-dt / np.asarray(gust_time, float))
        self._sigma = np.asarray(sigma, float)
        self._b = self._sigma * np.sqrt(1.0 - self._a * self._a)
        a, b = self._a, self._b
        self._a, self._b = (a[..., None], b[..., None]) if np.ndim(a) else (a, b)
        sig = self._sigma[..., None] if np.ndim(self._sigma) else self._sigma
        self.value = sig * noise.next()

    def advance(self) -> None:
        self.value = self._a * self.value + self._b * self._noise.next()


def drag_force(velocity: np.ndarray, wind: np.ndarray, drag: npt.ArrayLike) -> np.ndarray:
    """Quadratic drag F = -drag |v - w| (v - w) [N], world frame; velocity, wind (..., 3), drag () or (...)."""
    rel = np.asarray(velocity) - np.asarray(wind)
    x, y, z = rel[..., 0], rel[..., 1], rel[..., 2]
    speed = np.sqrt(x * x + y * y + z * z)
    k = -np.asarray(drag, float) * speed
    return np.stack([k * x, k * y, k * z], axis=-1)
