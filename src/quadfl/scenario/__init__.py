"""The scenario file format: what a run is, read from TOML and checked before anything runs.

A scenario (:class:`Scenario`, :func:`load_scenario`, :func:`parse_scenario`) names the vehicle, the
reference, the controller and its gains, the engine, the step dt and duration, and its realism:

* :mod:`~quadfl.scenario.format`: the ``Scenario`` dataclass and the TOML reader (every key checked,
  one line naming the file and key on a mistake; the built-ins in ``quadfl/builtin_scenarios/``);
* :mod:`~quadfl.scenario.realism`: the ``[realism]`` toggles (rotor limits and lag, noise, control
  rate, wind and gusts, latency, ground effect);
* :mod:`~quadfl.scenario.sensors`: the ``[realism.imu]``, ``[realism.fix]`` and
  ``[realism.estimator]`` tables;
* :mod:`~quadfl.scenario.memory`: the memory a run's log may take, refused before anything is allocated.

What a run records is :mod:`quadfl.log`. The package sits between :mod:`quadfl.sim`, which runs
scenarios, and :mod:`quadfl.control`, whose controllers and gains a scenario names: it imports no
plant, engine or runner.
"""

from __future__ import annotations

from quadfl._lazy import lazy_exports

_HOMES = {
    "Scenario": "quadfl.scenario.format",
    "load_scenario": "quadfl.scenario.format",
    "parse_scenario": "quadfl.scenario.format",
    "ENGINES": "quadfl.scenario.format",
    "Realism": "quadfl.scenario.realism",
    "ImuSpec": "quadfl.scenario.sensors",
    "FixSpec": "quadfl.scenario.sensors",
    "EstimatorSpec": "quadfl.scenario.sensors",
}
__all__ = list(_HOMES)
__getattr__, __dir__ = lazy_exports(__name__, globals(), _HOMES)
