"""The controller interface: what any controller (the paper's, a baseline, a user's) must provide.

Each control step the runner calls ``controller.step(t, state, ref, dt)`` with

* ``t`` [s], the time of the sample;
* ``state``: :class:`~quadfl.model.state.QuadState` measured at t — p_W [m], p_W' [m/s], XYZ Euler angles
  alpha [rad] (yaw continuous), alpha' [rad/s] (omega_B = J(alpha) alpha');
* ``ref``: :class:`~quadfl.trajectory.reference.ReferenceSample` at t — p_r and its derivatives up to the 4th
  (``position``, shape (5, 3)), psi_r and its first two derivatives (``yaw``, shape (3,));
* ``dt`` [s], how long the returned command will be held (the controller advances its internal
  state over it).

and applies the returned :class:`Command` (rotor forces f_1..f_4 [N]) over [t, t + dt).
``reset()`` restores the initial internal state; the runner calls it before every run.

**Batched controllers.** A controller that declares ``batched = True`` implements the same ``step``
on N vehicles at once, on arrays with a leading N axis; ``quadfl sweep`` and ``quadfl compare``
(through :func:`quadfl.sim.run.batch.simulate_batch`) then run it on one ``mujoco.batch`` Batch in a
Python-driven loop, one ``step`` call per control step for all N simulations:

* ``state``: a :class:`~quadfl.model.state.QuadState` whose fields are ``position``, ``velocity``,
  ``attitude``, ``attitude_rate``, ``body_rate`` (N, 3), ``quaternion`` (N, 4), ``rotation`` (N, 3, 3);
* ``ref``: ``position`` (N, 5, 3), ``yaw`` (N, 3) (read-only views: one trajectory for all);
* ``t``, ``dt``: floats, the same for every simulation;
* the :class:`Command`: ``rotor_forces`` (N, 4); ``thrust`` (N,), ``torque`` (N, 3) and
  ``thrust_rate`` (N,) or anything that broadcasts to those shapes (a scalar NaN, say).

``reset()`` is called once before a batch (size internal state from the first ``step``: a scalar
``0.0`` that the first update turns into an (N,) array is enough). Every step passes all N rows: the
rows of simulations that have ended keep their last state (it may be non-finite) and their commands
are ignored. A row of non-finite forces ends that simulation as diverged ("commanded non-finite
rotor forces"); raising :class:`~quadfl.errors.SingularityError` or
:class:`~quadfl.errors.DivergenceError` ends every simulation still running, with that status and
message; any other exception, or forces of the wrong shape, stop the batch with one line. ``quadfl
run`` and :func:`quadfl.sim.run.simulate.simulate` step such a controller as a batch of one (N = 1). Written
element by element (numpy ufuncs; no matrix products, whose summation order may depend on N), each
simulation of a batch equals its single run bit for bit. A controller without ``batched`` also runs
in sweeps and comparisons, one :func:`~quadfl.sim.run.simulate.simulate` after another (slower: the output
says so). ``scripts/example_controller.py`` has both forms of one law.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from quadfl.model.params import QuadParams
from quadfl.model.state import QuadState
from quadfl.trajectory.reference import ReferenceSample

__all__ = ["Command", "CommandLike", "Controller", "command_from_wrench"]


@dataclass(frozen=True)
class Command:
    """A controller's output for one step.

    rotor_forces : (4,) f_1..f_4 [N], applied by the plant.
    thrust : u = sum f_i [N].
    torque : (3,) tau_B [N m], body frame (eq. 1).
    thrust_rate : u' [N/s] where the controller has it (NaN otherwise); logged only.
    """

    rotor_forces: np.ndarray
    thrust: float | np.ndarray
    torque: np.ndarray
    thrust_rate: float | np.ndarray = float("nan")


def command_from_wrench(thrust: float | np.ndarray, torque_body: npt.ArrayLike, params: QuadParams) -> Command:
    """A command from total thrust u [N] and body torque [N m], mapped through the inverse of eq. (1)."""
    return Command(
        rotor_forces=params.rotor_forces(thrust, torque_body), thrust=thrust, torque=np.asarray(torque_body, float)
    )


class CommandLike(Protocol):
    """What the runner reads from ``step``'s result: the four fields of :class:`Command`, read-only.

    A :class:`Command` has them; so has the paper's richer
    :class:`~quadfl.control.paper.ControlOutput`, which its controller returns.
    """

    @property
    def rotor_forces(self) -> np.ndarray: ...

    @property
    def thrust(self) -> float | np.ndarray: ...

    @property
    def torque(self) -> np.ndarray: ...

    @property
    def thrust_rate(self) -> float | np.ndarray: ...


@runtime_checkable
class Controller(Protocol):
    """A trajectory-tracking controller. See the module docstring for the contract (and for
    ``batched = True``, the optional class attribute of controllers whose ``step`` takes N vehicles)."""

    name: str

    def reset(self) -> None: ...

    def step(self, t: float, state: QuadState, ref: ReferenceSample, dt: float) -> CommandLike: ...
