"""What both plants share: the :class:`Plant` interface, the effect set :class:`PlantEffects`, the
rotors' and the air's wrench (:func:`effects_wrench`) and an ideal accelerometer's reading.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from quadfl.model.kinematics import euler_jacobian, rotation_matrix
from quadfl.model.params import PLUS_DIRECTIONS, QuadParams
from quadfl.model.rotor import (
    AeroModel,
    GroundEffect,
    RotorModel,
    body_wrench_B,
    ground_effect_gain,
)
from quadfl.model.state import QuadState

__all__ = [
    "Plant",
    "PlantEffects",
    "rk4_step",
    "effects_wrench",
    "specific_force_B",
    "ideal_specific_force_B",
    "ROTOR_DIRECTIONS",
]


class Plant(Protocol):
    """What the closed-loop runner needs of a plant (:class:`MujocoPlant` and :class:`AnalyticPlant`)."""

    dt: float
    external_force: np.ndarray  # [N], world frame, on the COM, held over the next step (wind drag)

    def reset(self, state: QuadState, rotor: np.ndarray | None = None) -> None:
        """Start at ``state`` with the rotors' state: lagged forces [N], or rotor speeds [rad/s] with effects."""

    def measure(self) -> QuadState: ...

    def step(self, rotor_forces: np.ndarray) -> None:
        """Advance dt with the commanded rotor forces [N] held."""

    def set_wind(self, wind_W: np.ndarray) -> None:
        """The air's velocity [m/s], world frame, held over the next step (read by the aerodynamics)."""

    @property
    def applied_forces(self) -> np.ndarray:
        """The rotor forces [N] acting now."""
        ...

    @property
    def rotor_speeds(self) -> np.ndarray | None:
        """The rotor speeds [rad/s] with effects, else None."""
        ...

    def specific_force_B(self) -> np.ndarray:
        """What an ideal accelerometer at the COM reads [m/s^2], body frame."""
        ...


def rk4_step(f, t: float, y: np.ndarray, h: float) -> np.ndarray:
    """One classical Runge-Kutta step of y' = f(t, y)."""
    k1 = f(t, y)
    k2 = f(t + 0.5 * h, y + 0.5 * h * k1)
    k3 = f(t + 0.5 * h, y + 0.5 * h * k2)
    k4 = f(t + h, y + h * k3)
    return y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@dataclass(frozen=True)
class PlantEffects:
    """What the plant has beyond eqs. (3)-(4): the rotor model (always, here), aerodynamics, ground effect."""

    rotor: RotorModel
    aero: AeroModel | None = None
    ground: GroundEffect | None = None


def _rotor_offsets(params: QuadParams) -> np.ndarray:
    """Hub positions from the COM in the body frame (4, 3) [m]."""
    return np.asarray(params.rotor_positions, float) - np.asarray(params.com, float)


def effects_wrench(
    params: QuadParams,
    effects: PlantEffects,
    x: np.ndarray,
    rotor_speeds: np.ndarray,
    wind_W: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(F_B (3,) [N], M_B (3,) [N m] about the COM) of the rotors and the air at state x (12,).

    The air velocity is v_a,B = R^T (p' - w_W) (RotorPy's ``body_airspeed_vector``), the body rate
    omega_B = J(alpha) alpha'; the ground-effect gain multiplies each rotor's thrust by
    :func:`~quadfl.model.rotor.ground_effect_gain` of its hub's world height p_z + (R r_i)_z.
    """
    R = rotation_matrix(x[6:9])
    omega_B = euler_jacobian(x[6:9]) @ x[9:12]
    v_air_B = R.T @ (x[3:6] - wind_W)
    r = _rotor_offsets(params)
    gain = None
    if effects.ground is not None:
        gain = ground_effect_gain(effects.ground, x[2] + r @ R[2])
    return body_wrench_B(
        effects.rotor, effects.aero, r, params.rotor_yaw_signs, v_air_B, omega_B, rotor_speeds, thrust_gain=gain
    )


def specific_force_B(
    params: QuadParams, effects: PlantEffects, x: np.ndarray, rotor_speeds: np.ndarray, wind_W, force_W
) -> np.ndarray:
    """(F_B + R^T F_W) / m [m/s^2]: the non-gravity force per unit mass in the body frame, what an
    ideal accelerometer at the COM reads (the estimator's IMU), at state x (12,) with the rotor
    speeds, the wind and the lumped world-frame drag force ``force_W`` [N]."""
    force_B, _ = effects_wrench(params, effects, x, rotor_speeds, np.asarray(wind_W, float))
    R = rotation_matrix(x[6:9])
    return (force_B + R.T @ np.asarray(force_W, float)) / params.mass


ROTOR_DIRECTIONS = PLUS_DIRECTIONS
"""Unit vectors from the centre of mass to rotors 1..4 in the body frame (layout of eq. 1)."""


def ideal_specific_force_B(
    params: QuadParams, state: QuadState, applied_forces: np.ndarray, external_force_W: np.ndarray
) -> np.ndarray:
    """An ideal accelerometer at the COM [m/s^2], body frame, on a plant whose rotors are eq. (1)'s:
    (e3 u + R^T F_ext) / m with u the thrust of the applied forces and F_ext the world-frame external
    force (gravity is not felt)."""
    R = rotation_matrix(state.as_vector()[6:9])
    w = params.wrench(applied_forces)
    return (np.array([0.0, 0.0, w[0]]) + R.T @ np.asarray(external_force_W, float)) / params.mass
