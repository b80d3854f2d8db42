"""The runner: one closed loop, driven three ways.

The loop is one ordered list of stages: reference, delay line, estimator, controller, allocation and
limits, plant, record (the compiled stages are :mod:`quadfl.sim.engine.stages`, the plants
:mod:`quadfl.sim.plant`). Its drivers:

* :mod:`~quadfl.sim.run.simulate`: :func:`~quadfl.sim.run.simulate.simulate`, a whole scenario to a
  :class:`~quadfl.log.SimLog` (compiled for the built-in laws, the continuous mode of the analytic plant);
* :mod:`~quadfl.sim.run.loop`: the Python held loop for controllers the engine does not compile, with
  latency and the estimator as options;
* :mod:`~quadfl.sim.run.drivers`: the compiled drivers of a single run and of a batch's lanes;
* :mod:`~quadfl.sim.run.simulator`: :class:`~quadfl.sim.run.simulator.Simulator` and
  :class:`~quadfl.sim.run.simulator.BatchSimulator`, stepped from outside (reset, then step with a
  command);
* :mod:`~quadfl.sim.run.effects`: which runs have plant effects and which of them the engine flies.

N simulations at once: :mod:`quadfl.sim.run.batch`.
"""
