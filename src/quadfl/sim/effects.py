"""The plant beyond the controller's model: rotor speeds, aerodynamics, ground effect,
latency and an estimator, on both plants, in one held loop.

* :func:`plant_effects` gathers what the plant has (:class:`~quadfl.sim.plants.PlantEffects`): the
  rotor-speed model and RotorPy's aerodynamics of the plant vehicle (``[vehicle.rotor]``,
  ``[vehicle.aero]``) and the ground effect of ``[realism.ground_effect]``.
* :func:`build_plant` builds a run's plant with that effect set: :class:`~quadfl.sim.plants.MujocoPlant`
  or :class:`~quadfl.sim.plants.AnalyticPlant` (``effects=``), the two plant classes.
* :func:`run_effects` is :func:`quadfl.sim.simulate.simulate`'s held loop for such a plant in
  Python, with the transport delay (``[realism] latency``) and the estimator (``[realism.estimator]``).
  A compiled controller flies them in the compiled engine instead (:func:`compiled_effects`;
  :mod:`quadfl.sim.engine`), which equals this loop: bit for bit on MuJoCo, to a few ulp on the
  analytic plant, and with an estimator to rounding (its covariance products are summed in
  another order).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from quadfl.model.params import QuadParams
from quadfl.model.rotor import commanded_rotor_speeds
from quadfl.model.state import QuadState
from quadfl.sim.plants import AnalyticPlant, PlantEffects, make_mujoco_plant
from quadfl.sim.realism import GUST_STREAM, MEASUREMENT_STREAM, GustStream, NoiseStream, add_noise, drag_force

__all__ = [
    "plant_effects",
    "uses_effects",
    "compiled_effects",
    "build_plant",
    "run_effects",
]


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


def build_plant(scenario, engine: str, plant_params: QuadParams, extended: bool, rotor_lag: float, effects=None):
    """The plant of a run, built here for every driver (the compiled drivers, :class:`~quadfl.sim.simulator.Simulator`,
    the Python loops) from the scenario's plant vehicle and its effect set ``effects``
    (:func:`plant_effects`; None: eq. (1) rotors):

    * ``engine="mujoco"``: the vehicle's :class:`~quadfl.sim.plants.MujocoPlant`, with ``effects``
      (rotor speeds as actuator states, the passive callback's wrench) where it has them, else with
      ``plant_params`` and ``rotor_lag`` [s] where the run is ``extended`` (realism toggles or a plant
      mismatch), else the vehicle's own model;
    * ``engine="analytic"``: the :class:`~quadfl.sim.plants.AnalyticPlant` of ``plant_params`` with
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
        check_plant(plant, t_grid[k + 1])
        if pbar is not None and k % 1000 == 999:
            pbar.update(1000)
