"""Running the closed loop, in four homes:

* :mod:`quadfl.sim.plant`: the one plant interface and its two implementations, MuJoCo and analytic,
  with their effects (rotor speeds, aerodynamics, ground effect, wind), the realism streams
  (:mod:`~quadfl.sim.plant.noise`) and the state estimator (:mod:`~quadfl.sim.plant.estimator`);
* :mod:`quadfl.sim.run`: the one loop and its drivers: ``simulate()``, the Python held loop, the
  compiled drivers, and the stepped ``Simulator`` and ``BatchSimulator``;
* :mod:`quadfl.sim.run.batch`: N simulations at once on ``mujoco.batch``;
* :mod:`quadfl.sim.engine`: the compiled kernels (numba) all of them share.

:mod:`quadfl.sim.metrics` scores a log. The scenario file format is :mod:`quadfl.scenario`, the log
:mod:`quadfl.log`. Imports :mod:`quadfl.scenario`, :mod:`quadfl.control`, :mod:`quadfl.trajectory`,
:mod:`quadfl.model` and the base modules; never viz, studies, verify or cli.
"""
