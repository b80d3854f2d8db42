"""Running the closed loop: the MuJoCo and analytic plants, the runner (:mod:`~quadfl.sim.simulate`), realism
toggles, logs, metrics, scenario files, batches (:mod:`quadfl.sim.batch`) and the compiled engine
(:mod:`quadfl.sim.engine`).

Imports :mod:`quadfl.control`, :mod:`quadfl.trajectory`, :mod:`quadfl.model` and the base modules; never
viz, studies, verify or cli.
"""
