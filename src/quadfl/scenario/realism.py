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
  (:mod:`quadfl.sim.plant.estimator`).

Wind is an applied force (MuJoCo ``xfrc_applied``), not MuJoCo's fluid model: the fluid model derives
the body's drag from its equivalent inertia box, and the paper's inertia (1.24 kg m^2 for 2 kg) makes
that box metres wide, with rotational drag the analytic model does not have. The applied force is one
explicit formula, the same for the MuJoCo and the analytic plant, per simulation and time-varying.

This module holds the toggles, part of the scenario file format; their stages (the seeded noise and
gust streams, the drag force) are :mod:`quadfl.sim.plant.noise`, and the one loop that applies them is
:mod:`quadfl.sim.run` (compiled for the built-in laws in :mod:`quadfl.sim.engine`; :mod:`quadfl.sim.run.batch`
runs the same steps, in the same order, on N simulations at once, so a batched simulation equals its
single run bit for bit).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Realism"]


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
    imu, fix, estimator : :mod:`quadfl.sim.plant.estimator` specs, or None (the controller reads the truth).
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
