"""The MuJoCo plant: the vehicle's model stepped by ``mj_step`` (RK4), with rotor lag or the effect set,
and its models (built once per process and shared).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable

import mujoco
import numpy as np

from quadfl.model.kinematics import euler_jacobian, quat_from_euler, rotation_matrix
from quadfl.model.params import QuadParams
from quadfl.model.rotor import (
    commanded_rotor_speeds,
)
from quadfl.model.state import QuadState
from quadfl.model.template import load_model
from quadfl.model.vehicle import PAPER_VEHICLE, Vehicle, apply_plant_params
from quadfl.sim.plant.base import PlantEffects, ideal_specific_force_B, specific_force_B

__all__ = [
    "MujocoPlant",
    "mujoco_state",
    "build_mujoco_model",
    "shared_model",
    "effects_model",
    "make_mujoco_plant",
    "MODEL_CACHE_SIZE",
]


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
    (:func:`effects_wrench`) is applied by the passive-force callback of :mod:`quadfl.sim.plant.mujoco_effects`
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
        from quadfl.sim.plant import mujoco_effects as E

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
    callback's coefficients (:mod:`quadfl.sim.plant.mujoco_effects`) of ``params`` (a plant override's mass,
    inertia, rotor sites and COM written in) and ``effects``, finished (ids filled). Building one
    installs the passive callback (once per process, :func:`quadfl.sim.plant.mujoco_effects.install_callback`:
    one line where it is unavailable). ``shared``: compiled once per process for these arguments and
    shared (:func:`shared_model`), for plants that only read it."""
    from quadfl.sim.plant import mujoco_effects as E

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
