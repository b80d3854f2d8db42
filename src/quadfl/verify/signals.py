"""The signals a requirement may name, with their units, computed from a run's log or a batch's rows.

Every signal is a float array over the samples of a run, in SI units (angles in rad). They are
computed from log arrays of any leading shape: a :class:`~quadfl.log.SimLog`'s ``(n, ...)`` arrays
give ``(n,)`` signals, a batch's ``(N, n, ...)`` arrays (:attr:`quadfl.sim.run.batch.results.BatchResult.arrays`)
give ``(N, n)`` signals, in one vectorised pass. Only the signals a formula names are computed.

=================  ======  ===========================================================================
name               unit    meaning
=================  ======  ===========================================================================
``t``              s       time
``e_p``            m       position error norm ‖p − p_r‖
``e_x e_y e_z``    m       position error components (p − p_r)_x,y,z, world frame
``e_psi``          rad     heading error, wrapped to (−π, π] (:attr:`SimLog.heading_error`)
``e_yaw``          rad     Euler yaw error ψ − ψ_r (not wrapped; :attr:`SimLog.yaw_error`)
``tilt``           rad     angle between body z and world z (:func:`quadfl.sim.metrics.tilt_angle`)
``omega``          rad/s   body rate norm ‖ω_B‖
``speed``          m/s     speed ‖p'‖
``z``              m       altitude p_z
``f1 .. f4``       N       commanded rotor forces (the vehicle's rotor order)
``f1_applied ..``  N       applied rotor forces (``applied_forces``; the commanded ones without limits)
``f_min f_max``    N       min / max of the four commanded rotor forces
``u``              N       commanded collective thrust
``saturated``      −       1 where the row's command was clipped to the rotor limits, else 0
``sat_time``       s       cumulative saturation time, cumsum(saturated) · dt
=================  ======  ===========================================================================

A recorded flight (:mod:`quadfl.flight`) holds the state and, where its source has one, the position
and yaw reference, but no commanded thrust, rotor forces or saturation flags in newtons:
:func:`flight_arrays` gives the arrays it holds and :func:`missing_array` the array a signal would
need that they lack (:data:`SIGNAL_ARRAYS`), so that a requirement naming ``u`` on a flight is refused
by name instead of judged on NaN.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from quadfl.errors import ScenarioError, did_you_mean
from quadfl.log import SimLog, attitude_arrays, heading, wrap_pi
from quadfl.sim.metrics import tilt_angle

__all__ = [
    "Signal",
    "SIGNALS",
    "SIGNAL_ARRAYS",
    "ARRAY_MEANINGS",
    "signal_names",
    "check_signal",
    "compute_signals",
    "log_signals",
    "missing_array",
    "flight_arrays",
]


@dataclass(frozen=True)
class Signal:
    """A signal requirements may name.

    Attributes
    ----------
    name : the name formulas use (``"e_z"``).
    unit : its SI unit (``"m"``, ``"rad"``, ``"-"`` for 0/1).
    description : one line, for documentation and reports.
    """

    name: str
    unit: str
    description: str


_Arrays = Mapping[str, np.ndarray]
_Compute = Callable[[_Arrays, float], np.ndarray]


def _norm(v: np.ndarray) -> np.ndarray:
    return np.sqrt(np.sum(np.asarray(v, dtype=float) ** 2, axis=-1))


def _body_rate(a: _Arrays) -> np.ndarray:
    if "body_rate" in a:
        return np.asarray(a["body_rate"], dtype=float)
    return attitude_arrays(a["attitude"], a["attitude_rate"])["body_rate"]


def _saturated(a: _Arrays) -> np.ndarray:
    if "saturated" in a:
        return np.asarray(a["saturated"], dtype=float)
    return np.zeros(np.shape(a["t"]))


def _commanded(i: int) -> _Compute:
    def force(a: _Arrays, dt: float) -> np.ndarray:
        return np.asarray(a["rotor_forces"][..., i], dtype=float)

    return force


def _applied(i: int) -> _Compute:
    def force(a: _Arrays, dt: float) -> np.ndarray:
        forces = a["applied_forces"] if "applied_forces" in a else a["rotor_forces"]
        return np.asarray(forces[..., i], dtype=float)

    return force


def _error(a: _Arrays, i: int) -> np.ndarray:
    return np.asarray(a["position"][..., i] - a["ref_position"][..., i], dtype=float)


_TABLE: dict[str, tuple[str, str, _Compute]] = {
    "t": ("s", "time", lambda a, dt: np.asarray(a["t"], dtype=float)),
    "e_p": ("m", "position error norm |p - p_r|", lambda a, dt: _norm(a["position"] - a["ref_position"])),
    "e_x": ("m", "position error (p - p_r)_x, world frame", lambda a, dt: _error(a, 0)),
    "e_y": ("m", "position error (p - p_r)_y, world frame", lambda a, dt: _error(a, 1)),
    "e_z": ("m", "position error (p - p_r)_z, world frame", lambda a, dt: _error(a, 2)),
    "e_psi": (
        "rad",
        "heading error wrapped to (-pi, pi]",
        lambda a, dt: wrap_pi(heading(a["attitude"]) - a["ref_yaw"]),
    ),
    "e_yaw": ("rad", "Euler yaw error psi - psi_r", lambda a, dt: np.asarray(a["attitude"][..., 2] - a["ref_yaw"])),
    "tilt": ("rad", "angle between body z and world z", lambda a, dt: tilt_angle(a["attitude"])),
    "omega": ("rad/s", "body rate norm |omega_B|", lambda a, dt: _norm(_body_rate(a))),
    "speed": ("m/s", "speed |p'|", lambda a, dt: _norm(a["velocity"])),
    "z": ("m", "altitude p_z", lambda a, dt: np.asarray(a["position"][..., 2], dtype=float)),
    **{f"f{i + 1}": ("N", f"commanded force of rotor {i + 1}", _commanded(i)) for i in range(4)},
    **{f"f{i + 1}_applied": ("N", f"applied force of rotor {i + 1}", _applied(i)) for i in range(4)},
    "f_min": ("N", "min of the commanded rotor forces", lambda a, dt: np.min(a["rotor_forces"], axis=-1)),
    "f_max": ("N", "max of the commanded rotor forces", lambda a, dt: np.max(a["rotor_forces"], axis=-1)),
    "u": ("N", "commanded collective thrust", lambda a, dt: np.asarray(a["thrust"], dtype=float)),
    "saturated": ("-", "1 where the command was clipped to the rotor limits", lambda a, dt: _saturated(a)),
    "sat_time": (
        "s",
        "cumulative saturation time cumsum(saturated) dt",
        lambda a, dt: np.cumsum(_saturated(a), axis=-1) * dt,
    ),
}

SIGNALS: dict[str, Signal] = {name: Signal(name, unit, desc) for name, (unit, desc, _) in _TABLE.items()}
"""The signals a formula may name: name -> :class:`Signal` (unit, description)."""


SIGNAL_ARRAYS: dict[str, tuple[tuple[str, ...], ...]] = {
    "t": (("t",),),
    **{name: (("position",), ("ref_position",)) for name in ("e_p", "e_x", "e_y", "e_z")},
    "e_psi": (("attitude",), ("ref_yaw",)),
    "e_yaw": (("attitude",), ("ref_yaw",)),
    "tilt": (("attitude",),),
    "omega": (("body_rate", "attitude_rate"),),
    "speed": (("velocity",),),
    "z": (("position",),),
    **{f"f{i + 1}": (("rotor_forces",),) for i in range(4)},
    **{f"f{i + 1}_applied": (("applied_forces", "rotor_forces"),) for i in range(4)},
    "f_min": (("rotor_forces",),),
    "f_max": (("rotor_forces",),),
    "u": (("thrust",),),
    "saturated": (("saturated",),),
    "sat_time": (("saturated",),),
}
"""The log arrays each signal reads: a tuple of requirements, each satisfied by any one of its names
(``omega`` reads ``body_rate``, or ``attitude_rate`` with the attitude). A simulated log has them all
(``saturated`` is 0 where a run has no rotor limits); a recorded flight only some (:func:`flight_arrays`)."""

ARRAY_MEANINGS: dict[str, str] = {
    "t": "time",
    "position": "the position",
    "ref_position": "a position reference",
    "attitude": "the attitude",
    "ref_yaw": "a yaw reference",
    "body_rate": "the body rates",
    "attitude_rate": "the attitude rates",
    "velocity": "the velocity",
    "rotor_forces": "rotor forces in newtons",
    "applied_forces": "rotor forces in newtons",
    "thrust": "a collective thrust in newtons",
    "saturated": "rotor saturation flags (its rotor limits and commands in newtons)",
}
"""What each array a signal reads holds, for the line refusing a signal a log lacks."""


def missing_array(name: str, available: Iterable[str]) -> str | None:
    """The first array signal ``name`` reads (:data:`SIGNAL_ARRAYS`) that ``available`` lacks, or None."""
    have = set(available)
    for options in SIGNAL_ARRAYS[check_signal(name).name]:
        if not have.intersection(options):
            return options[0]
    return None


def flight_arrays(flight) -> dict[str, np.ndarray]:
    """The log arrays a recorded flight (:class:`quadfl.flight.FlightLog`) holds, as :func:`compute_signals`
    reads them: time, state, and the position and yaw reference where its source has them. A flight
    holds no commanded thrust, rotor forces or saturation flags in newtons (they are NaN in its saved
    file), so they are left out here: :func:`missing_array` names them."""
    out = {
        name: np.asarray(getattr(flight, name), dtype=float)
        for name in ("t", "position", "velocity", "attitude", "attitude_rate", "body_rate", "quaternion")
    }
    for name in ("ref_position", "ref_yaw"):
        value = getattr(flight, name)
        if value is not None:
            out[name] = np.asarray(value, dtype=float)
    return out


def signal_names() -> list[str]:
    """Names of all signals, in :data:`SIGNALS` order."""
    return list(SIGNALS)


def check_signal(name: str, where: str = "") -> Signal:
    """The :class:`Signal` called ``name``.

    Raises
    ------
    ScenarioError
        One line naming the unknown signal, with the nearest valid names; ``where`` prefixes it
        (``"requirement 'hover': "``).
    """
    if name not in SIGNALS:
        raise ScenarioError(f"{where}unknown signal {name!r}; {did_you_mean(name, SIGNALS, 'signals')}")
    return SIGNALS[name]


def compute_signals(arrays: _Arrays, dt: float, names: Iterable[str]) -> dict[str, np.ndarray]:
    """The signals ``names`` of log arrays ``arrays``, each of the arrays' leading shape.

    Parameters
    ----------
    arrays : log arrays (the core schema of :data:`quadfl.log.LOG_ARRAYS`, plus ``body_rate``,
        ``applied_forces`` and ``saturated`` where present): ``(n, ...)`` for one run, ``(N, n, ...)``
        for a batch.
    dt : the uniform sample step [s] (for ``sat_time``).
    names : the signals wanted (:data:`SIGNALS`).

    Returns
    -------
    dict
        name -> float array of shape ``arrays["t"].shape`` ((n,) or (N, n)), SI units.
    """
    out: dict[str, np.ndarray] = {}
    with np.errstate(invalid="ignore", over="ignore"):  # NaN rows after a batch member's last row
        for name in names:
            if name not in out:
                check_signal(name)
                out[name] = np.asarray(_TABLE[name][2](arrays, float(dt)), dtype=float)
    return out


def log_signals(log: SimLog, names: Iterable[str]) -> dict[str, np.ndarray]:
    """The signals ``names`` of one run's log, each ``(1, n)`` (a batch of one, as the monitor takes).

    The sample step is the log's ``dt`` metadata, else t[1] − t[0].
    """
    t = log.arrays["t"]
    dt = float(log.metadata.get("dt", t[1] - t[0] if len(t) > 1 else 1.0))
    return {k: v[None, :] for k, v in compute_signals(log.arrays, dt, names).items()}
