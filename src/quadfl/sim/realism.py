"""Realism toggles the paper leaves out, each off by default (the paper's model stays exact).

* rotor force limits [f_min, f_max]: commanded forces are clipped before they reach the rotors;
* first-order rotor lag tau_m: f' = (f_cmd - f) / tau_m (MuJoCo ``dyntype="filter"``);
* Gaussian, seeded state-measurement noise on p, p', alpha, alpha' (drawn at each control step);
* ``control_dt``: the controller runs every ``control_dt / dt`` physics steps, its command held;
* wind: a constant wind plus gusts (first-order Gauss-Markov per axis, std ``gust_std``, correlation
  time ``gust_time``), acting through quadratic drag F = -drag |v - w| (v - w) on the centre of mass,
  and, on a vehicle with ``[vehicle.aero]``, through RotorPy's aerodynamics (the air velocity);
* ``latency``: a pure transport delay [s]: the controller sees the state measured that long ago;
* ``ground_effect``: the Cheeseman-Bennett thrust gain near the floor (needs ``[vehicle.rotor]``);
* ``imu``, ``fix``, ``estimator``: sensors and the state estimator the controller reads
  (:mod:`quadfl.sim.estimation`).

Wind is an applied force (MuJoCo ``xfrc_applied``), not MuJoCo's fluid model: the fluid model derives
the body's drag from its equivalent inertia box, and the paper's inertia (1.24 kg m^2 for 2 kg) makes
that box metres wide, with rotational drag the analytic model does not have. The applied force is one
explicit formula, the same for the MuJoCo and the analytic plant, per simulation and time-varying.

This module holds the toggles and their stages (noise and gust streams, drag); the one held loop
that applies them is :func:`quadfl.sim.simulate.simulate`'s (compiled for the built-in laws in
:mod:`quadfl.sim.engine`), and :mod:`quadfl.sim.batch` runs the same steps, in the same order, on N
simulations at once, so a batched simulation equals its single run bit for bit. It imports
nothing of the runner or the scenarios (no import circle).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from quadfl.model.state import QuadState

__all__ = ["Realism", "NoiseStream", "BatchNoiseStream", "GustStream", "add_noise", "drag_force", "NOISE_BLOCK"]

NOISE_BLOCK = 256
"""Noise and gust samples are drawn from each simulation's generator in blocks of this many steps."""


@dataclass(frozen=True)
class Realism:
    """The toggles of a scenario's ``[realism]`` table; the defaults switch everything off.

    Attributes
    ----------
    rotor_limits : (f_min, f_max) [N] for every actuator, ((lo, hi) x 4) per actuator (a vehicle's
        own limits, e.g. an MJCF's ctrlrange), or None (no saturation).
    rotor_lag : tau_m [s]; 0 = forces reach the rotors at once.
    noise_std : std of the measurement noise on (p [m], p' [m/s], alpha [rad], alpha' [rad/s]).
    control_dt : controller period [s], an integer multiple of dt; None = dt.
    wind_velocity : constant wind (3,) [m/s], world frame.
    gust_std : std of each gust component [m/s]; gust_time : its correlation time [s].
    drag : lumped quadratic drag coefficient 1/2 rho C_d A [N s^2/m^2]; 0 = no wind force.
    seed : seed of the noise and gust generators.
    latency : transport delay [s], a multiple of dt; 0 = none.
    ground_effect : :class:`~quadfl.model.rotor.GroundEffect` or None (off).
    imu, fix, estimator : :mod:`quadfl.sim.estimation` specs, or None (the controller reads the truth).
    """

    rotor_limits: tuple | None = None
    rotor_lag: float = 0.0
    noise_std: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    control_dt: float | None = None
    wind_velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std: float = 0.0
    gust_time: float = 1.0
    drag: float = 0.0
    seed: int = 0
    latency: float = 0.0
    ground_effect: Any = None
    imu: Any = None
    fix: Any = None
    estimator: Any = None

    @property
    def has_noise(self) -> bool:
        return any(s > 0 for s in self.noise_std)

    @property
    def has_wind(self) -> bool:
        return self.drag > 0

    @property
    def active(self) -> bool:
        """Whether any toggle is on (else runs take the paper's exact path)."""
        return (
            self.rotor_limits is not None
            or self.rotor_lag > 0
            or self.has_noise
            or self.control_dt is not None
            or self.has_wind
            or self.has_effects
        )

    @property
    def has_effects(self) -> bool:
        """Whether a plant-effect toggle is on (latency, ground effect, an estimator): the effects loop."""
        return self.latency > 0 or self.ground_effect is not None or self.estimator is not None

    def latency_steps(self, dt: float) -> int:
        """The transport delay in physics steps."""
        return int(round(self.latency / dt))

    def limit_bounds(self) -> tuple | None:
        """(lo, hi) for ``np.clip``: floats, or arrays (4,) for per-actuator limits; None without limits."""
        if self.rotor_limits is None:
            return None
        lim = np.asarray(self.rotor_limits, float)
        return (float(lim[0]), float(lim[1])) if lim.shape == (2,) else (lim[:, 0].copy(), lim[:, 1].copy())

    def control_every(self, dt: float) -> int:
        """Physics steps per control step."""
        return 1 if self.control_dt is None else int(round(self.control_dt / dt))

    def as_dict(self) -> dict:
        return {
            "rotor_limits": None if self.rotor_limits is None else np.asarray(self.rotor_limits, float).tolist(),
            "rotor_lag": self.rotor_lag,
            "noise_std": list(self.noise_std),
            "control_dt": self.control_dt,
            "wind_velocity": list(self.wind_velocity),
            "gust_std": self.gust_std,
            "gust_time": self.gust_time,
            "drag": self.drag,
            "seed": self.seed,
            **({"latency": self.latency} if self.latency > 0 else {}),
            **({"ground_effect": vars(self.ground_effect).copy()} if self.ground_effect is not None else {}),
            **{k: vars(getattr(self, k)).copy() for k in ("imu", "fix", "estimator") if getattr(self, k) is not None},
        }


def _generator(seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), stream])


class NoiseStream:
    """Standard normal samples (dim,) per step from one simulation's seeded generator, in blocks."""

    def __init__(self, seed: int, stream: int, dim: int):
        self._rng = _generator(seed, stream)
        self._dim = dim
        self._block = np.empty((0, dim))
        self._i = 0

    def next(self) -> np.ndarray:
        if self._i == len(self._block):
            self._block = self._rng.standard_normal((NOISE_BLOCK, self._dim))
            self._i = 0
        out = self._block[self._i]
        self._i += 1
        return out


class BatchNoiseStream:
    """N :class:`NoiseStream` s side by side: sample k of simulation i equals its single stream's."""

    def __init__(self, seeds: np.ndarray, stream: int, dim: int):
        self._rngs = [_generator(s, stream) for s in np.asarray(seeds).tolist()]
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


MEASUREMENT_STREAM, GUST_STREAM = 0, 1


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
