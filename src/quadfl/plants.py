"""Two plants behind one interface: the MuJoCo model and the analytic eqs. (3)-(4).

Both take rotor forces f_1..f_4 [N], held constant over a step of length dt (zero-order hold), and
report the state in the paper's coordinates (:class:`~quadfl.state.QuadState`).
"""

from __future__ import annotations

import math
from typing import Protocol

import mujoco
import numpy as np

from .dynamics import state_derivative
from .kinematics import (
    Trig,
    euler_components_from_quat,
    euler_jacobian,
    euler_rates_components,
    quat_from_euler,
    unwrap_near,
)
from .model import load_model
from .params import QuadParams
from .state import QuadState

__all__ = ["Plant", "MujocoPlant", "AnalyticPlant", "rk4_step"]


class Plant(Protocol):
    """What the closed-loop runner needs of a plant."""

    dt: float

    def reset(self, state: QuadState) -> None: ...

    def measure(self) -> QuadState: ...

    def step(self, rotor_forces: np.ndarray) -> None: ...


def rk4_step(f, t: float, y: np.ndarray, h: float) -> np.ndarray:
    """One classical Runge-Kutta step of y' = f(t, y)."""
    k1 = f(t, y)
    k2 = f(t + 0.5 * h, y + 0.5 * h * k1)
    k3 = f(t + 0.5 * h, y + 0.5 * h * k2)
    k4 = f(t + h, y + h * k3)
    return y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


class MujocoPlant:
    """``models/quadrotor.xml`` stepped by ``mj_step`` (RK4) with ``ctrl`` = rotor forces.

    qpos = (p_W, quaternion w, x, y, z body -> world); qvel = (p_W', omega_B). The body origin is the
    centre of mass (the MJCF's ``<inertial pos="0 0 0">``), so qpos[:3] is p.
    """

    def __init__(self, dt: float, model: mujoco.MjModel | None = None):
        self.model = load_model(dt) if model is None else model
        self.model.opt.timestep = dt
        self.dt = dt
        self.data = mujoco.MjData(self.model)
        self._yaw = 0.0

    def reset(self, state: QuadState) -> None:
        mujoco.mj_resetData(self.model, self.data)
        alpha = np.asarray(state.attitude, float)
        self.data.qpos[:3] = state.position
        self.data.qpos[3:7] = quat_from_euler(alpha)
        self.data.qvel[:3] = state.velocity
        self.data.qvel[3:6] = euler_jacobian(alpha) @ np.asarray(state.attitude_rate, float)
        self._yaw = float(alpha[2])
        mujoco.mj_forward(self.model, self.data)

    def measure(self) -> QuadState:
        # Scalar arithmetic on Python floats: this runs once per physics step.
        qpos, qvel = self.data.qpos.tolist(), self.data.qvel.tolist()
        w, x, y, z = qpos[3:7]
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        phi, theta, psi = euler_components_from_quat(w / norm, x / norm, y / norm, z / norm)
        psi = unwrap_near(psi, self._yaw)
        self._yaw = psi
        rates = euler_rates_components(Trig(phi, theta, psi), *qvel[3:6])
        return QuadState(
            position=np.array(qpos[:3]),
            velocity=np.array(qvel[:3]),
            attitude=np.array((phi, theta, psi)),
            attitude_rate=np.array(rates),
        )

    def step(self, rotor_forces: np.ndarray) -> None:
        self.data.ctrl[:] = rotor_forces
        mujoco.mj_step(self.model, self.data)

    @property
    def time(self) -> float:
        return float(self.data.time)


class AnalyticPlant:
    """Eqs. (3)-(4) integrated by fixed-step RK4 with the rotor forces held over each step."""

    def __init__(self, dt: float, params: QuadParams):
        self.dt = dt
        self.params = params
        self.x = np.zeros(12)

    def reset(self, state: QuadState) -> None:
        self.x = state.as_vector().astype(float)

    def measure(self) -> QuadState:
        return QuadState.from_vector(self.x.copy())

    def step(self, rotor_forces: np.ndarray) -> None:
        wrench = self.params.wrench(rotor_forces)
        u, tau = wrench[0], wrench[1:]
        self.x = rk4_step(lambda _t, x: state_derivative(x, u, tau, self.params), 0.0, self.x, self.dt)
