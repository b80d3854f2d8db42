"""The controller interface: what any controller (the paper's, a baseline, a user's) must provide.

Each control step the runner calls ``controller.step(t, state, ref, dt)`` with

* ``t`` [s], the time of the sample;
* ``state``: :class:`~quadfl.state.QuadState` measured at t — p_W [m], p_W' [m/s], XYZ Euler angles
  alpha [rad] (yaw continuous), alpha' [rad/s] (omega_B = J(alpha) alpha');
* ``ref``: :class:`~quadfl.reference.ReferenceSample` at t — p_r and its derivatives up to the 4th
  (``position``, shape (5, 3)), psi_r and its first two derivatives (``yaw``, shape (3,));
* ``dt`` [s], how long the returned command will be held (the controller advances its internal
  state over it).

and applies the returned :class:`Command` (rotor forces f_1..f_4 [N]) over [t, t + dt).
``reset()`` restores the initial internal state; the runner calls it before every run.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from .params import QuadParams
from .reference import ReferenceSample
from .state import QuadState

__all__ = ["Command", "Controller", "command_from_wrench"]


@dataclass(frozen=True)
class Command:
    """A controller's output for one step.

    rotor_forces : (4,) f_1..f_4 [N], applied by the plant.
    thrust : u = sum f_i [N].
    torque : (3,) tau_B [N m], body frame (eq. 1).
    thrust_rate : u' [N/s] where the controller has it (NaN otherwise); logged only.
    """

    rotor_forces: np.ndarray
    thrust: float | np.ndarray
    torque: np.ndarray
    thrust_rate: float | np.ndarray = float("nan")


def command_from_wrench(thrust, torque_body, params: QuadParams) -> Command:
    """A command from total thrust u [N] and body torque [N m], mapped through the inverse of eq. (1)."""
    return Command(rotor_forces=params.rotor_forces(thrust, torque_body), thrust=thrust, torque=np.asarray(torque_body, float))


@runtime_checkable
class Controller(Protocol):
    """A trajectory-tracking controller. See the module docstring for the contract."""

    name: str

    def reset(self) -> None: ...

    def step(self, t: float, state: QuadState, ref: ReferenceSample, dt: float) -> Command: ...
