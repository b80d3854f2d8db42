"""One verdict row: a :class:`Finding` per requirement x scenario x controller (a simulated campaign's,
:mod:`quadfl.verify.search`) or per requirement x recorded flight (:mod:`quadfl.verify.recorded`).

Its own module below both, so that the search and the recorded flights share it without importing
each other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from quadfl.log import SimLog
from quadfl.verify.monitor import Witness

__all__ = ["Finding"]


@dataclass
class Finding:
    """The verdict material of one requirement x scenario x controller.

    Attributes
    ----------
    requirement, scenario, controller : names (the scenario's campaign label).
    passed : no simulation violated it and its worst robustness is finite and >= 0.
    robustness : the worst robustness found, in the SI units of its predicates (−inf: a simulation
        failed; NaN: the formula is undefined on a sample of it; +inf: no sample decided it).
    witness : where the worst simulation's robustness is attained.
    worst_parameters : the worst simulation's parameters as simulated (``{}`` for nominal): a drawn
        ``realism.latency`` rounded to whole steps dt, as the simulation rounds it.
    simulations : simulations judged against this requirement: all spent on this scenario x
        controller (each is judged against every requirement).
    history : (simulations,) best-so-far worst robustness after each simulation.
    first_violation : simulations spent until the first violation, or None.
    probability : monte-carlo: (violation rate, 95 % Clopper-Pearson lo, hi); else None.
    method, seed : the campaign's search.
    worst_log : the worst simulation's log.
    worst_status, worst_message : that simulation's exit status ("completed", "singular",
        "diverged") and message.
    """

    requirement: str
    scenario: str
    controller: str
    passed: bool
    robustness: float
    witness: Witness
    worst_parameters: dict[str, float]
    simulations: int
    history: np.ndarray
    first_violation: int | None
    probability: tuple[float, float, float] | None
    method: str
    seed: int
    worst_log: SimLog | None = None
    worst_status: str = "completed"
    worst_message: str = ""
    worst_simulation: int | None = None
    """The worst simulation's number, 1-based in the order spent (None: none judged)."""
    search_simulations: int | None = None
    """``falsify``: simulations this requirement's own CMA-ES search spent (0: it was already violated,
    or no budget was left); None for the other methods."""
    flight: dict | None = None
    """A recorded flight's row (method ``recorded``, :mod:`quadfl.verify.recorded`): the flight's file,
    SHA-256, samples and time base; None for a simulation's."""
