"""A run's plant, built once from the scenario's plant vehicle and its effect set, and the cross-validation of
the two plants on one vehicle.
"""

from __future__ import annotations

import numpy as np

from quadfl.model.params import QuadParams
from quadfl.model.state import QuadState
from quadfl.model.vehicle import PAPER_VEHICLE, Vehicle
from quadfl.sim.plant.analytic import AnalyticPlant
from quadfl.sim.plant.base import PlantEffects
from quadfl.sim.plant.mujoco import make_mujoco_plant

__all__ = ["plant_effects", "build_plant", "held_command_gap"]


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
    """The plant of a run, built here for every driver (the compiled drivers, :class:`~quadfl.sim.run.simulator.Simulator`,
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
