"""quadfl: physics-backed validation of quadrotor trajectory-tracking controllers.

The first controller is the feedback-linearization design of "Trajectory Tracking Control of a
Quadrotor Using Feedback Linearization"; the analytic model of that paper and the MuJoCo model
``models/quadrotor.xml`` are cross-validated in the tests.

The names a user writes are importable from here (each from its home module, imported on first use,
so ``import quadfl`` stays light)::

    from quadfl import load_scenario, simulate

    log = simulate(load_scenario("sim1").with_overrides(duration=0.5))
    print(log.status, log.position[-1])

A controller of one's own (``quadfl run --controller FILE.py:CLASS``)::

    import numpy as np

    from quadfl import Command, Gains, QuadParams, QuadState, ReferenceSample, command_from_wrench

    class Hover:
        name = "hover"

        def __init__(self, params: QuadParams, gains: Gains):
            self.params = params

        def reset(self) -> None:
            pass

        def step(self, t: float, state: QuadState, ref: ReferenceSample, dt: float) -> Command:
            return command_from_wrench(self.params.mass * self.params.g, np.zeros(3), self.params)

The public names, by role:

* scenarios and runs: :class:`Scenario`, :func:`load_scenario`, :func:`parse_scenario`,
  :func:`simulate`, :func:`simulate_batch`, :class:`SimLog`, :func:`load_log`, :class:`ExitStatus`;
* a plant stepped by the caller's own commands: :class:`Simulator` (one vehicle), :class:`BatchSimulator` (N);
* the controller interface: :class:`Controller`, :class:`Command`, :func:`command_from_wrench`,
  :class:`QuadState`, :class:`ReferenceSample`; the paper's law
  :class:`FeedbackLinearizationController`, :func:`resolve_controller` (a built-in by name or
  ``FILE.py:CLASS``), :class:`Gains`, :data:`CG1`, :data:`CG2`;
* the vehicle: :class:`QuadParams`, :data:`PAPER_PARAMS`, :class:`Vehicle`, :func:`import_mjcf`,
  and the kinematics of the paper's model (:func:`rotation_matrix`, :func:`thrust_direction`,
  :func:`euler_jacobian`, :func:`euler_jacobian_dot`, :func:`euler_rates_from_body_rates`,
  :func:`wrap_angle`);
* references: :class:`Trajectory`, :class:`WaypointTrajectory`;
* errors: :class:`QuadflError`, :class:`ScenarioError`, :class:`SingularityError`, :class:`DivergenceError`.
"""

import os as _os

from quadfl._lazy import lazy_exports as _lazy_exports

_os.environ.setdefault("MUJOCO_GL", "egl")  # off-screen rendering without a display; before any mujoco import

__version__ = "0.1.0"

_HOMES = {
    # scenarios and runs
    "Scenario": "quadfl.scenario.format",
    "load_scenario": "quadfl.scenario.format",
    "parse_scenario": "quadfl.scenario.format",
    "simulate": "quadfl.sim.run.simulate",
    "simulate_batch": "quadfl.sim.run.batch",
    "SimLog": "quadfl.log",
    "load_log": "quadfl.log",
    "ExitStatus": "quadfl.log",
    "Simulator": "quadfl.sim.run.simulator",
    "BatchSimulator": "quadfl.sim.run.simulator",
    # the controller interface
    "Controller": "quadfl.control.api",
    "Command": "quadfl.control.api",
    "command_from_wrench": "quadfl.control.api",
    "QuadState": "quadfl.model.state",
    "ReferenceSample": "quadfl.trajectory.reference",
    "FeedbackLinearizationController": "quadfl.control.paper",
    "resolve_controller": "quadfl.control",
    "Gains": "quadfl.control.gains",
    "CG1": "quadfl.control.gains",
    "CG2": "quadfl.control.gains",
    # the vehicle
    "QuadParams": "quadfl.model.params",
    "PAPER_PARAMS": "quadfl.model.params",
    "Vehicle": "quadfl.model.vehicle",
    "import_mjcf": "quadfl.model.vehicle",
    "rotation_matrix": "quadfl.model.kinematics",
    "thrust_direction": "quadfl.model.kinematics",
    "euler_jacobian": "quadfl.model.kinematics",
    "euler_jacobian_dot": "quadfl.model.kinematics",
    "euler_rates_from_body_rates": "quadfl.model.kinematics",
    "wrap_angle": "quadfl.model.kinematics",
    # references
    "Trajectory": "quadfl.trajectory.reference",
    "WaypointTrajectory": "quadfl.trajectory.waypoints",
    # errors
    "QuadflError": "quadfl.errors",
    "ScenarioError": "quadfl.errors",
    "SingularityError": "quadfl.errors",
    "DivergenceError": "quadfl.errors",
}
"""Each public name and the module it lives in (its one home)."""

__all__ = ["__version__", *_HOMES]


__getattr__, __dir__ = _lazy_exports(__name__, globals(), _HOMES)  # each public name from its home on first use
