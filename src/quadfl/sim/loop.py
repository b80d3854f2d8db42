"""The stages of the Python closed loop that its drivers share (:mod:`quadfl.sim.simulate`'s held and
continuous loops and :mod:`quadfl.sim.effects`' loop): the reference sample of step k, the check of a
controller's command before it reaches the plant, and the check of the plant's state after a step.

The compiled engine runs the same checks in :mod:`quadfl.sim.engine.record` (same limit, same order,
same messages; ``tests/test_engine.py`` checks they agree).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from quadfl.errors import DivergenceError
from quadfl.sim.plants import MujocoPlant
from quadfl.trajectory.reference import ReferenceSample

__all__ = ["DIVERGENCE_LIMIT", "check_command", "check_plant"]

DIVERGENCE_LIMIT = 1e6
"""A state component beyond this magnitude (m, m/s, rad, rad/s) counts as divergence."""


def _ref_at(ref: ReferenceSample, k: int) -> ReferenceSample:
    return ReferenceSample(position=ref.position[k], yaw=ref.yaw[k])


def _check_finite(t: float, x: np.ndarray) -> None:
    # NaN fails the comparison, so one reduction catches NaN, inf and runaway values.
    if not np.abs(x).max() <= DIVERGENCE_LIMIT:
        raise DivergenceError(
            f"diverged at t = {t:.4f} s: state left the finite range (|x| > {DIVERGENCE_LIMIT:g} or non-finite)", t=t
        )


def check_command(controller, t: float, forces) -> None:
    """Raise :class:`DivergenceError` if a command is not finite: it ends the run (as in the compiled
    engine) and never reaches the plant (MuJoCo would zero the controls and fly on)."""
    try:  # one scalar test per step; NaN and inf propagate through the sum
        if math.isfinite(forces[0] + forces[1] + forces[2] + forces[3]):
            return
    except (TypeError, IndexError, ValueError):
        pass
    if np.all(np.isfinite(np.asarray(forces, dtype=float))):
        return  # finite, only large enough for the sum to overflow (MuJoCo's BADCTRL check catches it)
    label = getattr(controller, "label", None) or getattr(controller, "name", type(controller).__name__)
    raise DivergenceError(f"controller {label} commanded non-finite rotor forces at t = {t:.4f} s", t=t)


def check_plant(plant, t: float) -> None:
    """Raise :class:`DivergenceError` if the plant's state after a step (ending at t) is not sane."""
    if isinstance(plant, MujocoPlant):
        if plant.data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number:
            raise DivergenceError(f"diverged at t = {t:.4f} s: MuJoCo reported a bad acceleration", t=t)
        if plant.data.warning[mujoco.mjtWarning.mjWARN_BADCTRL].number:  # it zeroed the controls
            raise DivergenceError(
                f"diverged at t = {t:.4f} s: MuJoCo reported a bad control (NaN, inf or huge ctrl)", t=t
            )
        w = plant.data.warning
        if w[mujoco.mjtWarning.mjWARN_BADQPOS].number or w[mujoco.mjtWarning.mjWARN_BADQVEL].number:
            # MuJoCo reset the simulation (it would go on from rest)
            raise DivergenceError(f"diverged at t = {t:.4f} s: MuJoCo reported a bad position or velocity", t=t)
        _check_finite(t, plant.data.qvel)
        _check_finite(t, plant.data.qpos)
    else:
        _check_finite(t, plant.x)
