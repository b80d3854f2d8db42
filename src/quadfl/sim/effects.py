"""The plant beyond the controller's model: rotor speeds, aerodynamics, ground effect,
latency and an estimator, on both plants, in one held loop.

* :class:`PlantEffects` gathers what the plant has: the rotor-speed model and RotorPy's aerodynamics
  of the plant vehicle (``[vehicle.rotor]``, ``[vehicle.aero]``) and the ground effect of
  ``[realism.ground_effect]``.
* :class:`AnalyticEffectsPlant` integrates z = (x (12), omega (4)) by RK4, the body wrench of
  :func:`quadfl.model.rotor.body_wrench_B` (with the ground-effect gain) evaluated in every stage,
  the rotor speeds as states, omega' = (omega_cmd - omega) / tau_m.
* :class:`MujocoEffectsPlant` is the vehicle's MuJoCo model whose actuators are first-order filters
  (act = omega, ctrl = omega_cmd), with the same wrench applied by a compiled passive-force callback
  (:mod:`quadfl.sim.mujoco_effects`) in every RK4 stage of ``mj_step``.
* :func:`run_effects` is :func:`quadfl.sim.simulate.simulate`'s held loop for such a plant in
  Python, with the transport delay (``[realism] latency``) and the estimator (``[realism.estimator]``).
  A compiled controller flies them in the compiled engine instead (:func:`compiled_effects`;
  :mod:`quadfl.sim.engine`), which equals this loop: bit for bit on MuJoCo, to a few ulp on the
  analytic plant, and with an estimator to rounding (its covariance products are summed in
  another order).

Both plants hold the command omega_cmd = sqrt(clip(f, k_eta omega_min^2, k_eta omega_max^2) / k_eta)
and the wind over a step (zero-order hold), and evaluate everything that depends on the state in
every RK4 stage, so that they agree to RK4's truncation error, ~C dt^4 (``tests/test_effects.py``).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from quadfl.model.dynamics import rigid_body_derivative
from quadfl.model.kinematics import euler_jacobian, rotation_matrix
from quadfl.model.params import QuadParams
from quadfl.model.rotor import (
    AeroModel,
    GroundEffect,
    RotorModel,
    body_wrench_B,
    commanded_rotor_speeds,
    ground_effect_gain,
)
from quadfl.model.state import QuadState
from quadfl.sim.plants import AnalyticPlant, MujocoPlant, make_mujoco_plant
from quadfl.sim.realism import GUST_STREAM, MEASUREMENT_STREAM, GustStream, NoiseStream, add_noise, drag_force

__all__ = [
    "PlantEffects",
    "plant_effects",
    "uses_effects",
    "compiled_effects",
    "AnalyticEffectsPlant",
    "MujocoEffectsPlant",
    "effects_model",
    "run_effects",
]


@dataclass(frozen=True)
class PlantEffects:
    """What the plant has beyond eqs. (3)-(4): the rotor model (always, here), aerodynamics, ground effect."""

    rotor: RotorModel
    aero: AeroModel | None = None
    ground: GroundEffect | None = None


def plant_effects(scenario) -> PlantEffects | None:
    """The scenario's plant effects, or None when its plant vehicle has no rotor model."""
    vehicle = scenario.plant_vehicle
    if vehicle.rotor is None:
        return None
    return PlantEffects(rotor=vehicle.rotor, aero=vehicle.aero, ground=scenario.realism.ground_effect)


def uses_effects(scenario) -> bool:
    """Whether a run of ``scenario`` takes :func:`run_effects` (a rotor model, latency, ground effect or
    an estimator); everything else keeps its earlier path, bit for bit."""
    r = getattr(scenario, "realism", None)
    return scenario.plant_vehicle.has_effects or (r is not None and r.has_effects)


def compiled_effects(scenario, engine: str) -> bool:
    """Whether the compiled engine runs ``scenario``'s effects: rotor speeds, aerodynamics, ground
    effect, latency and the estimator, on MuJoCo (the passive callback) or the analytic plant
    (:func:`quadfl.sim.engine.plant.effects_derivative` in its compiled RK4 loop; the latency's ring
    buffer, :func:`quadfl.sim.engine.stages.delay_slot`, and the estimator's kernels,
    :mod:`quadfl.sim.engine.estimator`, in both). A controller that is not compiled flies them in
    :func:`run_effects` (Python)."""
    return engine in ("mujoco", "analytic")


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


class AnalyticEffectsPlant:
    """Eqs. (3)-(4) under the rotors' and the air's wrench, by RK4 on z = (x, omega).

    ``step(rotor_forces)`` maps the commanded forces to omega_cmd (:func:`commanded_rotor_speeds`)
    and holds it and the wind over the step; the wrench (:func:`effects_wrench`) and the lumped wind
    drag of ``[realism.wind] drag`` (``external_force`` [N], world frame, set per step as MuJoCo's
    ``xfrc_applied``) enter every stage.
    """

    def __init__(self, dt: float, params: QuadParams, effects: PlantEffects):
        self.dt = dt
        self.params = params
        self.effects = effects
        self.x = np.zeros(12)
        self.rotor_speeds = np.zeros(4)
        self.wind_W = np.zeros(3)
        self.external_force = np.zeros(3)
        self._kernel = None
        self._cfg = np.zeros(0)
        self._scratch = np.zeros(96)

    def reset(self, state: QuadState, rotor_speeds: np.ndarray) -> None:
        self.x = state.as_vector().astype(float)
        self.rotor_speeds = np.asarray(rotor_speeds, float).copy()
        self.wind_W = np.zeros(3)
        self.external_force = np.zeros(3)

    def set_wind(self, wind_W: np.ndarray) -> None:
        self.wind_W = np.asarray(wind_W, float).copy()

    def measure(self) -> QuadState:
        return QuadState.from_vector(self.x.copy())

    def derivative(self, z: np.ndarray, omega_cmd: np.ndarray) -> np.ndarray:
        """z' of z = (x, omega) with omega_cmd held."""
        force_B, moment_B = effects_wrench(self.params, self.effects, z[:12], z[12:], self.wind_W)
        dz = np.empty(16)
        dz[:12] = rigid_body_derivative(z[:12], force_B, moment_B, self.params, self.external_force)
        dz[12:] = (omega_cmd - z[12:]) / self.effects.rotor.tau_m
        return dz

    def step(self, rotor_forces: np.ndarray) -> None:
        """One RK4 step in the compiled kernel (:func:`quadfl.sim.engine.plant.effects_plant_step`, the
        arithmetic of :meth:`derivative` in the compiled loops' order), omega_cmd of the forces clipped to
        the rotors' thrust range (:func:`~quadfl.model.rotor.commanded_rotor_speeds`)."""
        if self._kernel is None:
            from quadfl.control.gains import CG1
            from quadfl.sim.engine import kernels as K
            from quadfl.sim.engine import make_config, vehicle_vector
            from quadfl.sim.engine.cache import load

            self._cfg = make_config(
                dt=self.dt, every=1, law=K.LAW_PAPER, params=self.params, gains=CG1,
                plant_vehicle=vehicle_vector(self.params), effects=self.effects, effects_params=self.params,
            )  # fmt: skip
            self._kernel = load().effects_plant_step
        f_min, f_max = self.effects.rotor.thrust_limits
        f_app = np.clip(np.asarray(rotor_forces, dtype=float), f_min, f_max)
        z = np.concatenate([self.x, self.rotor_speeds])
        self._kernel(
            z, f_app, np.ascontiguousarray(self.wind_W, float), np.ascontiguousarray(self.external_force, float),
            self._cfg, self._scratch,
        )  # fmt: skip
        self.x, self.rotor_speeds = z[:12], z[12:]

    def specific_force_B(self) -> np.ndarray:
        """What an ideal accelerometer at the COM reads [m/s^2], body frame (:func:`specific_force_B`)."""
        return specific_force_B(self.params, self.effects, self.x, self.rotor_speeds, self.wind_W, self.external_force)

    @property
    def applied_forces(self) -> np.ndarray:
        """k_eta omega_i^2 [N], the thrust each rotor's speed gives (before ground effect and lift)."""
        return self.effects.rotor.k_eta * self.rotor_speeds**2


def effects_model(
    dt: float, vehicle, params: QuadParams, effects: PlantEffects, general_inertia: bool = False, shared: bool = False
):
    """The plant vehicle's MuJoCo model at step dt with the rotor speeds as actuator filters and the
    callback's coefficients (:mod:`quadfl.sim.mujoco_effects`) of ``params`` (a plant override's mass,
    inertia, rotor sites and COM written in) and ``effects``, finished (ids filled). Building one
    installs the passive callback (once per process, :func:`quadfl.sim.mujoco_effects.install_callback`:
    one line where it is unavailable). ``shared``: compiled once per process for these arguments and
    shared (:func:`quadfl.sim.plants.shared_model`), for plants that only read it."""
    from quadfl.sim import mujoco_effects as E

    E.install_callback()
    if shared:
        from quadfl.sim.plants import shared_model

        key = ("effects", dt, vehicle, params, effects, bool(general_inertia))
        return shared_model(key, lambda: effects_model(dt, vehicle, params, effects, general_inertia))

    def edit(spec):
        E.add_effects(spec, params, effects.rotor, effects.aero, effects.ground, vehicle.body)

    model = vehicle.build_model(dt, 0.0, general_inertia=general_inertia, edit_spec=edit)
    if params != vehicle.params:
        from quadfl.model.vehicle import apply_plant_params

        apply_plant_params(model, params, vehicle.model_base or vehicle)
    # the coefficients of the final plant (a plant override moves rotor sites and the COM), then the ids
    vec = E._coefficients(model)
    assert vec is not None  # add_effects put them there
    vec[:] = E.effects_vector(
        params, effects.rotor, effects.aero, effects.ground, -1, -1, wind_adr=int(vec[E.SLOT_WIND])
    )
    E.finish_effects(model)
    return model


class MujocoEffectsPlant:
    """The plant vehicle's MuJoCo model with the rotor speeds as actuator states and the wrench of
    :func:`effects_wrench` applied by :mod:`quadfl.sim.mujoco_effects`' passive-force callback.

    The callback is global to the process: building the model installs it, once per process
    (:func:`quadfl.sim.mujoco_effects.install_callback`), and it leaves every model without quadfl's
    coefficients alone.
    """

    def __init__(self, dt: float, vehicle, params: QuadParams, effects: PlantEffects):
        from quadfl.sim import mujoco_effects as E

        self._E = E
        self.params = params
        self.effects = effects
        model = effects_model(dt, vehicle, params, effects, not params.inertia_is_diagonal, shared=True)
        self._plant = MujocoPlant(dt, model=model, com_B=params.com)
        self.model, self.data = self._plant.model, self._plant.data
        self.dt = dt
        self.body_id = self._plant.body_id

    def reset(self, state: QuadState, rotor_speeds: np.ndarray) -> None:
        self._plant.reset(state)
        self.data.act[:] = rotor_speeds
        self.set_wind(np.zeros(3))
        import mujoco

        mujoco.mj_forward(self.model, self.data)

    def set_wind(self, wind_W: np.ndarray) -> None:
        self.wind_W = np.asarray(wind_W, float).copy()
        self._E.set_wind(self.data, self.wind_W)

    @property
    def external_force(self) -> np.ndarray:
        return self.data.xfrc_applied[self.body_id, :3]

    @external_force.setter
    def external_force(self, value: np.ndarray) -> None:
        self.data.xfrc_applied[self.body_id, :3] = value

    def measure(self) -> QuadState:
        return self._plant.measure()

    def step(self, rotor_forces: np.ndarray) -> None:
        import mujoco

        self.data.ctrl[:] = commanded_rotor_speeds(self.effects.rotor, rotor_forces)
        mujoco.mj_step(self.model, self.data)

    @property
    def rotor_speeds(self) -> np.ndarray:
        return np.asarray(self.data.act, float).copy()

    @property
    def applied_forces(self) -> np.ndarray:
        return self.effects.rotor.k_eta * self.rotor_speeds**2

    def specific_force_B(self) -> np.ndarray:
        """What an ideal accelerometer at the COM reads [m/s^2], body frame (:func:`specific_force_B`)."""
        x = self.measure().as_vector()
        return specific_force_B(self.params, self.effects, x, self.rotor_speeds, self.wind_W, self.external_force)


def build_plant(scenario, engine: str, plant_params: QuadParams, extended: bool, rotor_lag: float, effects=None):
    """The plant of a run, built here for every driver (the compiled drivers, :class:`~quadfl.sim.simulator.Simulator`,
    the Python loops) from the scenario's plant vehicle and its effect set ``effects``
    (:func:`plant_effects`; None: eq. (1) rotors):

    * ``engine="mujoco"``: with rotor speeds the :class:`MujocoEffectsPlant`; else the vehicle's
      :class:`~quadfl.sim.plants.MujocoPlant`, with ``plant_params`` and ``rotor_lag`` [s] where the run is
      ``extended`` (realism toggles or a plant mismatch), else the vehicle's own model;
    * ``engine="analytic"``: with rotor speeds the :class:`AnalyticEffectsPlant`, else the
      :class:`~quadfl.sim.plants.AnalyticPlant` of ``plant_params`` with ``rotor_lag``.
    """
    dt = scenario.dt
    vehicle = getattr(scenario, "plant_vehicle", None)
    if engine == "mujoco":
        if effects is not None:
            return MujocoEffectsPlant(dt, vehicle, plant_params, effects)
        if extended:
            return make_mujoco_plant(dt, vehicle, plant_params, rotor_lag)
        return make_mujoco_plant(dt, vehicle)
    if effects is not None:
        return AnalyticEffectsPlant(dt, plant_params, effects)
    return AnalyticPlant(dt, plant_params, rotor_lag)


def _checked(plant):
    """The object :func:`quadfl.sim.loop.check_plant` checks: the MuJoCo plant, or one with ``x``."""
    if isinstance(plant, MujocoEffectsPlant):
        return plant._plant
    return plant


def run_effects(engine: str, controller, scenario, t_grid, ref, recorder, plant_params: QuadParams, pbar) -> None:
    """The held closed loop with the plant effects (see the module docstring); fills ``recorder``.

    Per physics step k: read the true state; feed the estimator (if any) the sensors' view of it;
    push what the controller would read into the delay line and take the entry ``latency`` old; at
    control steps add the measurement noise and evaluate the controller; clip to the rotor limits;
    set the wind (air velocity of the aerodynamics, and the lumped drag force); record; step.
    The log keeps the true state in ``position`` ... ``attitude_rate`` and adds ``rotor_speeds``
    and the ``estimate_*`` arrays (:data:`quadfl.sim.log.EFFECT_ARRAYS`).
    """
    r = scenario.realism
    n = len(t_grid) - 1
    dt = scenario.dt
    effects = plant_effects(scenario)
    forces0 = getattr(getattr(controller, "params", None), "hover_forces", plant_params.hover_forces)
    forces0 = np.asarray(forces0, float)
    plant = build_plant(scenario, engine, plant_params, True, r.rotor_lag, effects)
    if effects is None:  # eq. (1) rotors (lag, limits) with latency, ground effect or an estimator
        plant.reset(scenario.initial, forces0)
    else:
        plant.reset(scenario.initial, commanded_rotor_speeds(effects.rotor, forces0))  # the hover speeds
    noise = NoiseStream(r.seed, MEASUREMENT_STREAM, 12) if r.has_noise else None
    gusty = r.has_wind or r.gust_std > 0
    gust = GustStream(NoiseStream(r.seed, GUST_STREAM, 3), r.gust_std, dt, r.gust_time) if gusty else None
    estimator = None
    if r.estimator is not None:
        from quadfl.sim.estimation import StateEstimator

        estimator = StateEstimator(r.imu, r.fix, r.estimator, dt, r.seed, scenario.initial, g=plant_params.g)
    a = recorder.arrays
    a["applied_forces"] = np.full((n + 1, 4), np.nan)
    a["saturated"] = np.zeros(n + 1, dtype=bool)
    if effects is not None:
        a["rotor_speeds"] = np.full((n + 1, 4), np.nan)
    if estimator is not None:
        for name in ("position", "velocity", "attitude", "attitude_rate"):
            a[f"estimate_{name}"] = np.full((n + 1, 3), np.nan)
    _loop(plant, controller, scenario, t_grid, ref, recorder, effects, noise, gust, estimator, pbar)


def _loop(plant, controller, scenario, t_grid, ref, recorder, effects, noise, gust, estimator, pbar) -> None:
    """:func:`run_effects`' steps."""
    from quadfl.sim.loop import _ref_at, check_command, check_plant

    r = scenario.realism
    n = len(t_grid) - 1
    dt = scenario.dt
    every = r.control_every(dt)
    control_dt = every * dt
    a = recorder.arrays
    wind0 = np.asarray(r.wind_velocity, float)
    delay = r.latency_steps(dt)
    line: deque[QuadState] = deque(maxlen=delay + 1)
    bounds = r.limit_bounds()
    f_lo, f_hi = effects.rotor.thrust_limits if effects is not None else (-np.inf, np.inf)
    out = None
    wind = wind0.copy()
    for k in range(n + 1):
        t = t_grid[k]
        state = plant.measure()
        if gust is not None:
            wind = wind0 + gust.value
        plant.set_wind(wind)
        if r.drag > 0:
            plant.external_force = drag_force(state.velocity, wind, r.drag)
        seen = state
        if estimator is not None:
            seen = estimator.update(k, state, plant.specific_force_B())
            a["estimate_position"][k] = seen.position
            a["estimate_velocity"][k] = seen.velocity
            a["estimate_attitude"][k] = seen.attitude
            a["estimate_attitude_rate"][k] = seen.attitude_rate
        line.append(seen)
        seen = line[0]  # the entry `delay` steps old (the initial one until then)
        if k % every == 0:
            measured = add_noise(seen, noise.next(), r.noise_std) if noise is not None else seen
            out = controller.step(t, measured, _ref_at(ref, k), control_dt)
            check_command(controller, t, out.rotor_forces)
        assert out is not None  # k = 0 is a control step
        forces = np.asarray(out.rotor_forces, float)
        clipped = forces if bounds is None else np.clip(forces, bounds[0], bounds[1])
        a["saturated"][k] = bool(np.any(clipped != forces) or np.any(clipped < f_lo) or np.any(clipped > f_hi))
        if gust is not None:
            gust.advance()
        recorder.record(k, t, state, out, ref.position[k, 0], ref.yaw[k, 0])
        a["applied_forces"][k] = clipped if effects is None and r.rotor_lag <= 0 else plant.applied_forces
        if effects is not None:
            a["rotor_speeds"][k] = plant.rotor_speeds
        if k == n:
            break
        plant.step(clipped)
        check_plant(_checked(plant), t_grid[k + 1])
        if pbar is not None and k % 1000 == 999:
            pbar.update(1000)
