"""Two plants behind one interface: the MuJoCo model and the analytic eqs. (3)-(4).

Both take rotor forces f_1..f_4 [N], held constant over a step of length dt (zero-order hold), and
report the state in the paper's coordinates (:class:`~quadfl.model.state.QuadState`). Each has the
same effect set (:class:`PlantEffects`: a rotor-speed model, RotorPy's aerodynamics, ground effect)
or none (eq. (1) rotors, optionally lagged):

* :class:`MujocoPlant`: the vehicle's MuJoCo model stepped by ``mj_step`` (RK4); with effects its
  actuators are first-order filters (act = omega, ctrl = omega_cmd) and the wrench of
  :func:`effects_wrench` is applied by the compiled passive-force callback
  (:mod:`quadfl.sim.mujoco_effects`) in every RK4 stage. Built by :func:`make_mujoco_plant`.
* :class:`AnalyticPlant`: RK4 in the compiled kernel on x (12,) with the lagged rotor forces or, with
  effects, z = (x, omega) (16,) under the wrench of :func:`effects_wrench` evaluated in every stage and
  omega' = (omega_cmd - omega) / tau_m.

With effects both hold omega_cmd = sqrt(clip(f, k_eta omega_min^2, k_eta omega_max^2) / k_eta) and
the wind over a step, so that they agree to RK4's truncation error, ~C dt^4 (``tests/test_effects.py``).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Protocol

import mujoco
import numpy as np

from quadfl.model.kinematics import euler_jacobian, quat_from_euler, rotation_matrix
from quadfl.model.params import PLUS_DIRECTIONS, QuadParams
from quadfl.model.rotor import (
    AeroModel,
    GroundEffect,
    RotorModel,
    body_wrench_B,
    commanded_rotor_speeds,
    ground_effect_gain,
)
from quadfl.model.state import QuadState
from quadfl.model.template import load_model
from quadfl.model.vehicle import PAPER_VEHICLE, Vehicle, apply_plant_params

__all__ = [
    "Plant",
    "PlantEffects",
    "MujocoPlant",
    "AnalyticPlant",
    "effects_wrench",
    "specific_force_B",
    "effects_model",
    "rk4_step",
    "mujoco_state",
    "build_mujoco_model",
    "apply_plant_params",
    "make_mujoco_plant",
    "plant_effects",
    "build_plant",
    "ideal_specific_force_B",
    "held_command_gap",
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


def mujoco_state(state: QuadState, com_B: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(qpos (7,), qvel (6,)) of the free joint for one vehicle's state (paper coordinates).

    The state is the COM's; with the COM at ``com_B`` (body frame) off the body origin, the free
    joint's origin is p - R c and its velocity p' - R (omega_B x c).
    """
    alpha = np.asarray(state.attitude, float)
    omega_B = euler_jacobian(alpha) @ np.asarray(state.attitude_rate, float)
    position = np.asarray(state.position, float)
    velocity = np.asarray(state.velocity, float)
    if com_B is not None and np.any(com_B):
        R = rotation_matrix(alpha)
        position = position - R @ com_B
        velocity = velocity - R @ np.cross(omega_B, com_B)
    qpos = np.concatenate([position, quat_from_euler(alpha)])
    qvel = np.concatenate([velocity, omega_B])
    return qpos, qvel


ROTOR_DIRECTIONS = PLUS_DIRECTIONS
"""Unit vectors from the centre of mass to rotors 1..4 in the body frame (layout of eq. 1)."""


def build_mujoco_model(
    dt: float, params: QuadParams | None = None, rotor_lag: float = 0.0, vehicle: Vehicle | None = None
) -> mujoco.MjModel:
    """The vehicle's MuJoCo model (``models/quadrotor.xml`` by default) with optional plant parameters
    and first-order rotor lag.

    ``vehicle`` selects the model (generated from parameters, or a user's MJCF; the paper's by
    default). ``params`` writes mass, inertia, rotor site positions and the yaw gear of a plant that
    differs from the vehicle's nominal one (:func:`apply_plant_params`). ``rotor_lag`` = tau_m > 0 [s]
    makes each actuator a first-order filter, act' = (ctrl - act) / tau_m, force = act (MuJoCo
    ``dyntype="filter"``), integrated by RK4 with the body. With the defaults this is
    :func:`~quadfl.model.template.load_model`.
    """
    vehicle = PAPER_VEHICLE if vehicle is None else vehicle
    model = vehicle.build_model(dt, rotor_lag, general_inertia=params is not None and not params.inertia_is_diagonal)
    model.opt.timestep = dt
    if params is not None and params != vehicle.params:
        apply_plant_params(model, params, vehicle)
    return model


class MujocoPlant:
    """A vehicle's MuJoCo model stepped by ``mj_step`` (RK4) with ``ctrl`` = actuator commands.

    qpos = (body origin in the world, quaternion w, x, y, z body -> world); qvel = (the origin's
    world velocity, omega_B). The state reported and accepted is the COM's: with the COM at c_B
    (``com_B``, body frame) off the origin, p = qpos[:3] + R c_B and p' = v + R (omega_B x c_B).
    The paper's model has its COM at the body origin (``<inertial pos="0 0 0">``), so qpos[:3] is p.

    With rotor lag the model's actuators are filters and ``act`` holds the rotor forces [N];
    ``params`` (the plant's, set by :func:`make_mujoco_plant`) gives the accelerometer's view
    (:meth:`specific_force_B`).

    With ``effects`` (a model from :func:`effects_model`) the actuators are the rotor speeds'
    filters, ``act`` = omega [rad/s] and ``ctrl`` = omega_cmd of the commanded forces
    (:func:`~quadfl.model.rotor.commanded_rotor_speeds`), and the rotors' and the air's wrench
    (:func:`effects_wrench`) is applied by the passive-force callback of :mod:`quadfl.sim.mujoco_effects`
    (installed once per process when the model is built; it leaves models without quadfl's
    coefficients alone), which reads the wind from the model's userdata (:meth:`set_wind`).
    """

    def __init__(
        self,
        dt: float,
        model: mujoco.MjModel | None = None,
        com_B: np.ndarray | None = None,
        params: QuadParams | None = None,
        effects: PlantEffects | None = None,
    ):
        self.model = load_model(dt) if model is None else model
        self.model.opt.timestep = dt
        self.dt = dt
        self.data = mujoco.MjData(self.model)
        self._yaw = 0.0
        self.body_id = int(self.model.jnt_bodyid[0])  # the one free body
        self.com_B = None if com_B is None or not np.any(com_B) else np.asarray(com_B, float)
        self._veh: np.ndarray | None = None  # the read-out's vehicle layout (COM offset)
        self._s: np.ndarray | None = None  # and state buffer
        self.params = params
        self.effects = effects
        self.wind_W = np.zeros(3)
        self._last = np.zeros(4)  # the forces of the last step (without lag: what the rotors apply)

    def reset(self, state: QuadState, rotor: np.ndarray | None = None) -> None:
        """Start at ``state`` with the rotors' state ``rotor`` before t = 0: the forces [N] applied (a
        lagged model's ``act``), or with effects the rotor speeds [rad/s] (required; the wind is zeroed)."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:], self.data.qvel[:] = mujoco_state(state, self.com_B)
        self._yaw = float(np.asarray(state.attitude, float)[2])
        mujoco.mj_forward(self.model, self.data)
        if self.effects is not None:
            assert rotor is not None, "a rotor-speed plant starts at given rotor speeds"
            self.data.act[:] = rotor
            self.set_wind(np.zeros(3))
            mujoco.mj_forward(self.model, self.data)
            return
        if rotor is not None:
            if self.model.na > 0:
                self.data.act[:] = rotor
            self._last = np.asarray(rotor, float).copy()

    def set_wind(self, wind_W: np.ndarray) -> None:
        """The air's velocity [m/s], world frame (read by the aerodynamics: with effects, written into
        the model's userdata for the passive callback)."""
        if self.effects is None:
            self.wind_W = np.asarray(wind_W, float)
            return
        from quadfl.sim import mujoco_effects as E

        self.wind_W = np.asarray(wind_W, float).copy()
        E.set_wind(self.data, self.wind_W)

    @property
    def external_force(self) -> np.ndarray:
        """The world-frame force on the body [N] (``xfrc_applied``: the wind's lumped drag)."""
        return self.data.xfrc_applied[self.body_id, :3]

    @external_force.setter
    def external_force(self, value: np.ndarray) -> None:
        self.data.xfrc_applied[self.body_id, :3] = value

    @property
    def rotor_speeds(self) -> np.ndarray | None:
        """The rotor speeds omega [rad/s] (the actuators' ``act``) with effects, else None."""
        return np.asarray(self.data.act, float).copy() if self.effects is not None else None

    @property
    def applied_forces(self) -> np.ndarray:
        """The rotor forces [N] acting now: with effects k_eta omega_i^2 (before ground effect and
        lift), else the lagged ``act``, else the last step's command."""
        if self.effects is not None:
            return self.effects.rotor.k_eta * np.asarray(self.data.act, float) ** 2
        return np.asarray(self.data.act, float).copy() if self.model.na > 0 else self._last

    def specific_force_B(self) -> np.ndarray:
        """What an ideal accelerometer at the COM reads [m/s^2], body frame (:func:`specific_force_B`
        with effects, else :func:`ideal_specific_force_B`)."""
        assert self.params is not None, "a MujocoPlant built with its params (make_mujoco_plant)"
        if self.effects is not None:
            x = self.measure().as_vector()
            omega = np.asarray(self.data.act, float).copy()
            return specific_force_B(self.params, self.effects, x, omega, self.wind_W, self.external_force)
        return ideal_specific_force_B(self.params, self.measure(), self.applied_forces, self.external_force)

    def measure(self) -> QuadState:
        # The compiled engine's read-out (quadfl.sim.engine.kernels.readout_mujoco): the same code as the compiled
        # loops and every simulation of a batch, so a Python controller sees the very same state bits.
        from quadfl.sim.engine import kernels as K
        from quadfl.sim.engine.cache import load

        if self._veh is None or self._s is None:  # set together
            self._veh = np.zeros(K.VEH_SIZE)
            if self.com_B is not None:
                self._veh[K.V_COM : K.V_COM + 3] = self.com_B
            self._s = np.zeros(K.STATE_SIZE)
        s = self._s
        self._yaw = load().readout_mujoco(
            self.data.qpos, self.data.qvel, self._veh, self.com_B is not None, float(self._yaw), s
        )
        # The sensor-side fields straight from the free joint (exact where the Euler angles are singular).
        return QuadState.measured(
            position=s[K.S_P : K.S_P + 3].copy(),
            velocity=s[K.S_V : K.S_V + 3].copy(),
            attitude=s[K.S_A : K.S_A + 3].copy(),
            attitude_rate=s[K.S_AD : K.S_AD + 3].copy(),
            rotation=s[K.S_R : K.S_R + 9].reshape(3, 3).copy(),
            quaternion=s[K.S_Q : K.S_Q + 4].copy(),
            body_rate=s[K.S_W : K.S_W + 3].copy(),
        )

    def step(self, rotor_forces: np.ndarray) -> None:
        if self.effects is not None:
            self.data.ctrl[:] = commanded_rotor_speeds(self.effects.rotor, rotor_forces)
        else:
            self._last = np.asarray(rotor_forces, float).copy()
            self.data.ctrl[:] = rotor_forces
        mujoco.mj_step(self.model, self.data)

    @property
    def time(self) -> float:
        return float(self.data.time)


MODEL_CACHE_SIZE = 32
"""Models :func:`shared_model` keeps (the most recently used)."""

_MODELS: OrderedDict[Hashable, mujoco.MjModel] = OrderedDict()
_MODELS_LOCK = threading.Lock()


def shared_model(key: Hashable, build: Callable[[], mujoco.MjModel]) -> mujoco.MjModel:
    """The model ``build()`` compiles for ``key`` (every parameter that determines it), compiled once
    per process and shared by every plant that asks for it: the runs of a sweep or a campaign on one
    vehicle skip the MjSpec compile (5 ms a run). Each plant makes its own MjData on it; nothing
    writes to a model once it is built (MuJoCo only reads it while stepping). The last
    :data:`MODEL_CACHE_SIZE` are kept; two threads missing at once may each compile (the same model)."""
    with _MODELS_LOCK:
        model = _MODELS.get(key)
        if model is not None:
            _MODELS.move_to_end(key)
            return model
    model = build()
    with _MODELS_LOCK:
        model = _MODELS.setdefault(key, model)
        while len(_MODELS) > MODEL_CACHE_SIZE:
            _MODELS.popitem(last=False)
    return model


def effects_model(
    dt: float,
    vehicle: Vehicle,
    params: QuadParams,
    effects: PlantEffects,
    general_inertia: bool = False,
    shared: bool = False,
) -> mujoco.MjModel:
    """The plant vehicle's MuJoCo model at step dt with the rotor speeds as actuator filters and the
    callback's coefficients (:mod:`quadfl.sim.mujoco_effects`) of ``params`` (a plant override's mass,
    inertia, rotor sites and COM written in) and ``effects``, finished (ids filled). Building one
    installs the passive callback (once per process, :func:`quadfl.sim.mujoco_effects.install_callback`:
    one line where it is unavailable). ``shared``: compiled once per process for these arguments and
    shared (:func:`shared_model`), for plants that only read it."""
    from quadfl.sim import mujoco_effects as E

    E.install_callback()
    if shared:
        key = ("effects", dt, vehicle, params, effects, bool(general_inertia))
        return shared_model(key, lambda: effects_model(dt, vehicle, params, effects, general_inertia))

    def edit(spec):
        E.add_effects(spec, params, effects.rotor, effects.aero, effects.ground, vehicle.body)

    model = vehicle.build_model(dt, 0.0, general_inertia=general_inertia, edit_spec=edit)
    if params != vehicle.params:
        apply_plant_params(model, params, vehicle.model_base or vehicle)
    # the coefficients of the final plant (a plant override moves rotor sites and the COM), then the ids
    vec = E._coefficients(model)
    assert vec is not None  # add_effects put them there
    vec[:] = E.effects_vector(
        params, effects.rotor, effects.aero, effects.ground, -1, -1, wind_adr=int(vec[E.SLOT_WIND])
    )
    E.finish_effects(model)
    return model


def make_mujoco_plant(
    dt: float,
    vehicle: Vehicle | None = None,
    params: QuadParams | None = None,
    rotor_lag: float = 0.0,
    effects: PlantEffects | None = None,
) -> MujocoPlant:
    """A :class:`MujocoPlant` of ``vehicle`` (default the paper's), optionally with plant parameters
    ``params`` that differ from the vehicle's and rotor lag, or with the effect set ``effects`` (the
    model of :func:`effects_model`; no rotor lag: the rotor model has its own); the COM offset is the
    plant's. Its model is compiled once per process for these arguments (:func:`shared_model`)."""
    vehicle = PAPER_VEHICLE if vehicle is None else vehicle
    if effects is not None:
        if rotor_lag > 0:
            raise ValueError("a plant with a rotor model takes its lag from it (tau_m), not rotor_lag")
        p = vehicle.params if params is None else params
        model = effects_model(dt, vehicle, p, effects, not p.inertia_is_diagonal, shared=True)
        return MujocoPlant(dt, model=model, com_B=p.com, params=p, effects=effects)
    if vehicle.is_paper and params is None and rotor_lag <= 0:
        from quadfl.model.template import model_path

        model = shared_model(("template", str(model_path()), dt), lambda: load_model(dt))
        return MujocoPlant(dt, model=model, params=vehicle.params)
    model = shared_model(
        ("vehicle", dt, vehicle, params, float(rotor_lag)), lambda: build_mujoco_model(dt, params, rotor_lag, vehicle)
    )
    return MujocoPlant(dt, model=model, com_B=(params or vehicle.params).com, params=params or vehicle.params)


class _CompiledStep:
    """One RK4 step of the analytic plant in the compiled kernel: z = (x, rotor forces with lag)."""

    def __init__(self, dt: float, params: QuadParams, rotor_lag: float):
        from quadfl.control.gains import CG1
        from quadfl.sim.engine import kernels as K
        from quadfl.sim.engine import make_config, vehicle_vector
        from quadfl.sim.engine.cache import load

        self._cfg = make_config(
            dt=dt, every=1, law=K.LAW_PAPER, params=params, gains=CG1, plant_vehicle=vehicle_vector(params),
            rotor_lag=rotor_lag,
        )  # fmt: skip
        self._z = np.zeros(16)
        self._f = np.zeros(4)
        self._fext = np.zeros(3)
        self._scratch = np.zeros(96)
        self._kern = load().analytic_plant_step

    def __call__(self, x: np.ndarray, rotor, forces, fext_per_mass) -> np.ndarray:
        z = self._z
        z[:12] = x
        if rotor is not None:
            z[12:] = rotor
        self._f[:] = forces
        if fext_per_mass is None:
            self._fext[:] = 0.0
        else:
            self._fext[:] = fext_per_mass
        self._kern(z, self._f, self._fext, self._cfg, self._scratch)
        return z


class AnalyticPlant:
    """Eqs. (3)-(4) integrated by fixed-step RK4 with the rotor forces held over each step, with the
    realism toggles that make sense for the analytic model.

    * rotor lag (``rotor_lag`` [s] > 0): the state carries the rotor forces f (4,),
      f' = (f_cmd - f) / tau_m, integrated in the same RK4 as the body (as MuJoCo's
      ``dyntype="filter"``); ``rotor_lag=0`` applies f_cmd directly;
    * an external world-frame force on the centre of mass [N] (``external_force``, wind drag), held
      over the step, as MuJoCo's ``xfrc_applied``;
    * the effect set ``effects`` (:class:`PlantEffects`): RK4 on z = (x, omega) under the rotors' and
      the air's wrench (:func:`effects_wrench`, with the ground-effect gain) evaluated in every stage,
      omega' = (omega_cmd - omega) / tau_m; ``step(rotor_forces)`` maps the commanded forces to
      omega_cmd (:func:`~quadfl.model.rotor.commanded_rotor_speeds`) and holds it and the wind
      (:meth:`set_wind`) over the step.

    The step is the compiled engine's (:func:`quadfl.sim.engine.plant.analytic_plant_step`, with effects
    :func:`quadfl.sim.engine.plant.effects_plant_step`), so a Python loop over this plant and the compiled
    loops integrate the very same arithmetic."""

    def __init__(self, dt: float, params: QuadParams, rotor_lag: float = 0.0, effects: PlantEffects | None = None):
        if effects is not None and rotor_lag > 0:
            raise ValueError("a plant with a rotor model takes its lag from it (tau_m), not rotor_lag")
        self.dt = dt
        self.params = params
        self.rotor_lag = rotor_lag
        self.effects = effects
        self.x = np.zeros(12)
        self.rotor = np.zeros(4)  # the lagged rotor forces [N]
        self._omega = np.zeros(4)  # the rotor speeds [rad/s] (with effects)
        self.external_force = np.zeros(3)
        self.wind_W = np.zeros(3)
        self._last = np.zeros(4)  # the forces of the last step (without lag: what the rotors apply)
        self._step: _CompiledStep | None = None
        self._kernel = None  # the effects step (with effects)
        self._cfg = np.zeros(0)
        self._scratch = np.zeros(96)

    def reset(self, state: QuadState, rotor: np.ndarray | None = None) -> None:
        """Start at ``state`` with the rotors' state ``rotor``: the (lagged) forces [N] (default the
        hover split), or with effects the rotor speeds [rad/s] (required; the wind is zeroed)."""
        self.x = state.as_vector().astype(float)
        self.external_force = np.zeros(3)
        if self.effects is not None:
            assert rotor is not None, "a rotor-speed plant starts at given rotor speeds"
            self._omega = np.asarray(rotor, float).copy()
            self.wind_W = np.zeros(3)
            return
        self.rotor = self.params.hover_forces if rotor is None else np.asarray(rotor, float).copy()
        self._last = np.asarray(self.rotor, float).copy()

    def set_wind(self, wind_W: np.ndarray) -> None:
        """The air's velocity [m/s], world frame (read by the aerodynamics of ``effects`` only)."""
        self.wind_W = np.asarray(wind_W, float).copy() if self.effects is not None else np.asarray(wind_W, float)

    @property
    def rotor_speeds(self) -> np.ndarray | None:
        """The rotor speeds omega [rad/s] with effects, else None."""
        return self._omega if self.effects is not None else None

    @property
    def applied_forces(self) -> np.ndarray:
        """The rotor forces [N] acting now: with effects k_eta omega_i^2 (before ground effect and
        lift), else the lagged rotor state, else the last step's command."""
        if self.effects is not None:
            return self.effects.rotor.k_eta * self._omega**2
        return np.asarray(self.rotor, float).copy() if self.rotor_lag > 0 else self._last

    def specific_force_B(self) -> np.ndarray:
        """What an ideal accelerometer at the COM reads [m/s^2], body frame (:func:`specific_force_B`
        with effects, else :func:`ideal_specific_force_B`)."""
        if self.effects is not None:
            return specific_force_B(self.params, self.effects, self.x, self._omega, self.wind_W, self.external_force)
        return ideal_specific_force_B(self.params, self.measure(), self.applied_forces, self.external_force)

    def measure(self) -> QuadState:
        return QuadState.from_vector(self.x.copy())

    def step(self, rotor_forces: np.ndarray) -> None:
        if self.effects is not None:
            self._step_effects(rotor_forces)
            return
        self._last = np.asarray(rotor_forces, float).copy()
        if self._step is None:
            self._step = _CompiledStep(self.dt, self.params, self.rotor_lag)
        fext = np.asarray(self.external_force, float) / self.params.mass
        z = self._step(self.x, self.rotor if self.rotor_lag > 0 else None, rotor_forces, fext)
        self.x = z[:12].copy()
        self.rotor = z[12:].copy()

    def _step_effects(self, rotor_forces: np.ndarray) -> None:
        """One RK4 step of z = (x, omega) in the compiled kernel, omega_cmd of the forces clipped to the
        rotors' thrust range (:func:`~quadfl.model.rotor.commanded_rotor_speeds`)."""
        effects = self.effects
        assert effects is not None
        if self._kernel is None:
            from quadfl.control.gains import CG1
            from quadfl.sim.engine import kernels as K
            from quadfl.sim.engine import make_config, vehicle_vector
            from quadfl.sim.engine.cache import load

            self._cfg = make_config(
                dt=self.dt, every=1, law=K.LAW_PAPER, params=self.params, gains=CG1,
                plant_vehicle=vehicle_vector(self.params), effects=effects, effects_params=self.params,
            )  # fmt: skip
            self._kernel = load().effects_plant_step
        f_min, f_max = effects.rotor.thrust_limits
        f_app = np.clip(np.asarray(rotor_forces, dtype=float), f_min, f_max)
        z = np.concatenate([self.x, self._omega])
        self._kernel(
            z, f_app, np.ascontiguousarray(self.wind_W, float), np.ascontiguousarray(self.external_force, float),
            self._cfg, self._scratch,
        )  # fmt: skip
        self.x, self._omega = z[:12], z[12:]


def plant_effects(scenario) -> PlantEffects | None:
    """The scenario's plant effects, or None when its plant vehicle has no rotor model."""
    vehicle = scenario.plant_vehicle
    if vehicle.rotor is None:
        return None
    return PlantEffects(rotor=vehicle.rotor, aero=vehicle.aero, ground=scenario.realism.ground_effect)


def build_plant(
    scenario,
    engine: str,
    plant_params: QuadParams,
    extended: bool,
    rotor_lag: float,
    effects: PlantEffects | None = None,
):  # MujocoPlant | AnalyticPlant by ``engine`` (callers use the engine's own attributes)
    """The plant of a run, built here for every driver (the compiled drivers, :class:`~quadfl.sim.simulator.Simulator`,
    the Python loops) from the scenario's plant vehicle and its effect set ``effects``
    (:func:`plant_effects`; None: eq. (1) rotors):

    * ``engine="mujoco"``: the vehicle's :class:`MujocoPlant`, with ``effects``
      (rotor speeds as actuator states, the passive callback's wrench) where it has them, else with
      ``plant_params`` and ``rotor_lag`` [s] where the run is ``extended`` (realism toggles or a plant
      mismatch), else the vehicle's own model;
    * ``engine="analytic"``: the :class:`AnalyticPlant` of ``plant_params`` with
      ``effects``, else with ``rotor_lag``.
    """
    dt = scenario.dt
    vehicle = getattr(scenario, "plant_vehicle", None)
    if engine == "mujoco":
        if effects is not None:
            return make_mujoco_plant(dt, vehicle, plant_params, effects=effects)
        if extended:
            return make_mujoco_plant(dt, vehicle, plant_params, rotor_lag)
        return make_mujoco_plant(dt, vehicle)
    if effects is not None:
        return AnalyticPlant(dt, plant_params, effects=effects)
    return AnalyticPlant(dt, plant_params, rotor_lag)


def ideal_specific_force_B(
    params: QuadParams, state: QuadState, applied_forces: np.ndarray, external_force_W: np.ndarray
) -> np.ndarray:
    """An ideal accelerometer at the COM [m/s^2], body frame, on a plant whose rotors are eq. (1)'s:
    (e3 u + R^T F_ext) / m with u the thrust of the applied forces and F_ext the world-frame external
    force (gravity is not felt)."""
    R = rotation_matrix(state.as_vector()[6:9])
    w = params.wrench(applied_forces)
    return (np.array([0.0, 0.0, w[0]]) + R.T @ np.asarray(external_force_W, float)) / params.mass


def held_command_gap(
    vehicle: Vehicle | None, dt: float, horizon: float = 1.0, seed: int = 3, start: QuadState | None = None
) -> tuple[np.ndarray, int]:
    """Cross-validate a vehicle: MuJoCo against eqs. (3)-(4) with its numbers, same held commands.

    Ten random segments of commands about hover are held in turn over ``horizon`` [s]: thrust
    +-15 % and body torques giving alpha'' of a few rad/s^2 on any vehicle (tilts of tens of degrees),
    mapped through B^-1 and kept inside the actuator limits (MuJoCo would clamp). Returns the max
    |MuJoCo - analytic| per state block (p [m], p' [m/s], alpha [rad, mod 2 pi], alpha' [rad/s]) and
    the number of MuJoCo warnings. Both plants are 4th order, so the gap is RK4 truncation ~ C dt^4;
    a wrong mass, COM, tensor or B leaves a gap that does not shrink with dt.
    """
    from quadfl.model.kinematics import wrap_angle

    vehicle = PAPER_VEHICLE if vehicle is None else vehicle
    p = vehicle.params
    rng = np.random.default_rng(seed)
    wrench = np.concatenate(
        [p.hover_thrust * (1 + 0.15 * rng.normal(size=(10, 1))), rng.normal(size=(10, 3)) * 3.0 * np.diag(p.inertia)],
        axis=1,
    )
    segments = wrench @ p.mixer_inverse.T
    if p.limits is not None:
        segments = np.clip(segments, p.limits[:, 0] + 1e-12, p.limits[:, 1] - 1e-12)
    x0 = start or QuadState(
        np.array([0.3, -0.2, 1.0]), np.array([0.5, -0.4, 0.2]), np.array([0.2, -0.3, 0.5]), np.array([0.4, -0.3, 0.6])
    )
    mj, an = make_mujoco_plant(dt, vehicle), AnalyticPlant(dt, p)
    mj.reset(x0)
    an.reset(x0)
    n = int(round(horizon / dt))
    gap = np.abs(mj.measure().as_vector() - x0.as_vector())  # the COM read-out round trip
    for k in range(n):
        f = segments[min(k * len(segments) // n, len(segments) - 1)]
        mj.step(f)
        an.step(f)
        d = mj.measure().as_vector() - an.measure().as_vector()
        d[6:9] = wrap_angle(d[6:9])
        gap = np.maximum(gap, np.abs(d))
    return gap.reshape(4, 3).max(axis=1), int(sum(w.number for w in mj.data.warning))
