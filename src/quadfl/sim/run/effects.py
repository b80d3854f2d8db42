"""Which runs have plant effects, and which of them the compiled engine flies.

The effects are what the plant has beyond the controller's model: rotor speeds, RotorPy's
aerodynamics and ground effect (the effect set :class:`~quadfl.sim.plant.PlantEffects` of the two
plants, gathered by :func:`~quadfl.sim.plant.plant_effects`), the transport delay
(``[realism] latency``) and the state estimator (``[realism.estimator]``). A run with any of them is
held and extended (applied forces and saturation logged, with ``rotor_speeds`` and ``estimate_*``
where they apply). A compiled controller flies it in the compiled engine (:func:`compiled_effects`;
:mod:`quadfl.sim.engine`), any other controller in the Python held loop
(:func:`quadfl.sim.run.loop.run_held`), which it equals: bit for bit on MuJoCo, to a few ulp on the
analytic plant, and with an estimator to rounding (its covariance products are summed in another
order).
"""

from __future__ import annotations

__all__ = ["uses_effects", "compiled_effects"]


def uses_effects(scenario) -> bool:
    """Whether a run of ``scenario`` has plant effects (a rotor model, latency, ground effect or an
    estimator): it runs held and extended; everything else keeps its earlier path, bit for bit."""
    r = getattr(scenario, "realism", None)
    return scenario.plant_vehicle.has_effects or (r is not None and r.has_effects)


def compiled_effects(scenario, engine: str) -> bool:
    """Whether the compiled engine runs ``scenario``'s effects: rotor speeds, aerodynamics, ground
    effect, latency and the estimator, on MuJoCo (the passive callback) or the analytic plant
    (:func:`quadfl.sim.engine.plant.effects_derivative` in its compiled RK4 loop; the latency's ring
    buffer, :func:`quadfl.sim.engine.stages.delay_slot`, and the estimator's kernels,
    :mod:`quadfl.sim.engine.estimator`, in both). A controller that is not compiled flies them in
    :func:`quadfl.sim.run.loop.run_held` (Python)."""
    return engine in ("mujoco", "analytic")
