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

__all__ = ["Plant", "MujocoPlant", "AnalyticPlant", "AnalyticRealismPlant", "rk4_step", "mujoco_state",
           "build_mujoco_model", "apply_plant_params"]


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


def mujoco_state(state: QuadState) -> tuple[np.ndarray, np.ndarray]:
    """(qpos (7,), qvel (6,)) of the free joint for one vehicle's state (paper coordinates)."""
    alpha = np.asarray(state.attitude, float)
    qpos = np.concatenate([np.asarray(state.position, float), quat_from_euler(alpha)])
    qvel = np.concatenate([np.asarray(state.velocity, float), euler_jacobian(alpha) @ np.asarray(state.attitude_rate, float)])
    return qpos, qvel


ROTOR_DIRECTIONS = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
"""Unit vectors from the centre of mass to rotors 1..4 in the body frame (layout of eq. 1)."""


def build_mujoco_model(dt: float, params: QuadParams | None = None, rotor_lag: float = 0.0) -> mujoco.MjModel:
    """``models/quadrotor.xml`` with optional plant parameters and first-order rotor lag.

    ``params`` writes mass, inertia, rotor site positions (arm length l) and the yaw gear (c) of the
    model and re-runs ``mj_setConst``. ``rotor_lag`` = tau_m > 0 [s] makes each actuator a first-order
    filter, act' = (ctrl - act) / tau_m, force = act (MuJoCo ``dyntype="filter"``), integrated by
    RK4 with the body. ``params=None`` and ``rotor_lag=0`` give :func:`~quadfl.model.load_model`.
    """
    if rotor_lag > 0:
        from .model import model_path

        spec = mujoco.MjSpec.from_file(str(model_path()))
        for act in spec.actuators:
            act.dyntype = mujoco.mjtDyn.mjDYN_FILTER
            act.dynprm[0] = rotor_lag
        model = spec.compile()
    else:
        model = load_model(dt)
    model.opt.timestep = dt
    if params is not None:
        apply_plant_params(model, params)
    return model


def apply_plant_params(model: mujoco.MjModel, params: QuadParams) -> None:
    """Write mass, inertia, arm length and yaw coefficient of ``params`` into ``model``, then mj_setConst."""
    model.body("quad").mass[:] = params.mass
    model.body("quad").inertia[:] = params.inertia_diag
    signs = params.rotor_yaw_signs
    for i in range(4):
        model.site(f"thrust{i + 1}").pos[:] = params.arm_length * ROTOR_DIRECTIONS[i]
        model.actuator(f"rotor{i + 1}").gear[5] = signs[i] * params.c
    mujoco.mj_setConst(model, mujoco.MjData(model))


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
        self.data.qpos[:], self.data.qvel[:] = mujoco_state(state)
        self._yaw = float(np.asarray(state.attitude, float)[2])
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


class AnalyticRealismPlant:
    """Eqs. (3)-(4) by RK4 with the realism toggles that make sense for the analytic model.

    * rotor lag: the state carries the rotor forces f (4,), f' = (f_cmd - f) / tau_m, integrated in the
      same RK4 as the body (as MuJoCo's ``dyntype="filter"``); ``rotor_lag=0`` applies f_cmd directly;
    * an external world-frame force on the centre of mass [N] (wind drag), held over the step, as
      MuJoCo's ``xfrc_applied``.
    """

    def __init__(self, dt: float, params: QuadParams, rotor_lag: float = 0.0):
        self.dt = dt
        self.params = params
        self.rotor_lag = rotor_lag
        self.x = np.zeros(12)
        self.rotor = np.zeros(4)
        self.external_force = np.zeros(3)

    def reset(self, state: QuadState, rotor: np.ndarray | None = None) -> None:
        self.x = state.as_vector().astype(float)
        self.rotor = np.full(4, self.params.hover_thrust / 4.0) if rotor is None else np.asarray(rotor, float).copy()
        self.external_force = np.zeros(3)

    def measure(self) -> QuadState:
        return QuadState.from_vector(self.x.copy())

    def step(self, rotor_forces: np.ndarray) -> None:
        params, fext = self.params, self.external_force / self.params.mass
        f_cmd = np.asarray(rotor_forces, float)
        tau_m = self.rotor_lag

        def deriv(_t, z):
            f = z[12:] if tau_m > 0 else f_cmd
            w = params.wrench(f)
            dz = np.empty_like(z)
            dz[:12] = state_derivative(z[:12], w[0], w[1:], params)
            dz[3:6] += fext
            if tau_m > 0:
                dz[12:] = (f_cmd - z[12:]) / tau_m
            return dz

        z = np.concatenate([self.x, self.rotor]) if tau_m > 0 else self.x
        z = rk4_step(deriv, 0.0, z, self.dt)
        self.x = z[:12]
        self.rotor = z[12:] if tau_m > 0 else f_cmd.copy()
