"""The plant: two classes behind one interface: the MuJoCo model and the analytic eqs. (3)-(4).

Both take rotor forces f_1..f_4 [N], held constant over a step of length dt (zero-order hold), and
report the state in the paper's coordinates (:class:`~quadfl.model.state.QuadState`). Each has the
same effect set (:class:`PlantEffects`: a rotor-speed model, RotorPy's aerodynamics, ground effect)
or none (eq. (1) rotors, optionally lagged):

* :class:`MujocoPlant`: the vehicle's MuJoCo model stepped by ``mj_step`` (RK4); with effects its
  actuators are first-order filters (act = omega, ctrl = omega_cmd) and the wrench of
  :func:`effects_wrench` is applied by the compiled passive-force callback
  (:mod:`quadfl.sim.plant.mujoco_effects`) in every RK4 stage. Built by :func:`make_mujoco_plant`.
* :class:`AnalyticPlant`: RK4 in the compiled kernel on x (12,) with the lagged rotor forces or, with
  effects, z = (x, omega) (16,) under the wrench of :func:`effects_wrench` evaluated in every stage and
  omega' = (omega_cmd - omega) / tau_m.

With effects both hold omega_cmd = sqrt(clip(f, k_eta omega_min^2, k_eta omega_max^2) / k_eta) and
the wind over a step, so that they agree to RK4's truncation error, ~C dt^4 (``tests/test_effects.py``).

Modules: :mod:`~quadfl.sim.plant.base` (the interface, the effect set and its wrench),
:mod:`~quadfl.sim.plant.mujoco` and :mod:`~quadfl.sim.plant.analytic` (the two plants),
:mod:`~quadfl.sim.plant.mujoco_effects` (the compiled passive callback of the MuJoCo plant's effects),
:mod:`~quadfl.sim.plant.build` (a run's plant from its scenario; the cross-validation of the two).
"""

from quadfl.model.vehicle import apply_plant_params
from quadfl.sim.plant.analytic import AnalyticPlant
from quadfl.sim.plant.base import (
    ROTOR_DIRECTIONS,
    Plant,
    PlantEffects,
    effects_wrench,
    ideal_specific_force_B,
    rk4_step,
    specific_force_B,
)
from quadfl.sim.plant.build import build_plant, held_command_gap, plant_effects
from quadfl.sim.plant.mujoco import (
    MODEL_CACHE_SIZE,
    MujocoPlant,
    build_mujoco_model,
    effects_model,
    make_mujoco_plant,
    mujoco_state,
    shared_model,
)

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
    "shared_model",
    "plant_effects",
    "build_plant",
    "ideal_specific_force_B",
    "held_command_gap",
    "ROTOR_DIRECTIONS",
    "MODEL_CACHE_SIZE",
]
