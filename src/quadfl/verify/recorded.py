"""Requirements judged on recorded flights: the campaign's ``flights``, one verdict row per requirement x flight.

A flight (:mod:`quadfl.flight`: a saved quadfl flight ``.npz``, a PX4 ULog or a CSV with its column
map) is read into quadfl's frames, and its signals are computed from its arrays by the functions that
compute a simulation's (:func:`quadfl.verify.signals.compute_signals` on
:func:`~quadfl.verify.signals.flight_arrays`): ``e_p`` is ‖position − ref_position‖ of the recorded
position and reference. A requirement naming a signal the flight cannot give (``u`` or ``f1``: a flight
records no thrust or rotor forces in newtons; ``e_p`` on a log without a reference) is refused before
any simulation, in one line naming the requirement, the signal, what it needs and the flight.

**Time.** The formulas' windows apply to the flight's own time base, 0 at its first sample (the
reader's). The monitor judges uniform samples: a time base within :data:`UNIFORM_TOLERANCE` of a
step of the uniform grid from its first to its last sample is judged as it is, at that grid's step
(a ULog's microsecond timestamps jitter by 1 µs); any other (a ULog topic with dropped samples) is
resampled onto the uniform grid at its median step, every array interpolated linearly (the Euler
angles are continuous), and the verdict says so.

A flight's verdict row: method ``recorded``, one flight, the robustness in the formula's units as for
a simulation, and the flight's file and SHA-256 (``verdict.json`` ``flight``). There is no
counterexample file (a recorded flight cannot be rerun); the row points at the flight's file.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quadfl.errors import ScenarioError
from quadfl.flight.flightset import FlightEntry
from quadfl.log import LOG_ARRAYS, SimLog
from quadfl.verify.finding import Finding
from quadfl.verify.monitor import Witness, check_windows, explain, passes, robustness, violates
from quadfl.verify.signals import ARRAY_MEANINGS, SIGNALS, compute_signals, flight_arrays, missing_array
from quadfl.verify.stl import Requirement, signals_of

__all__ = [
    "RECORDED",
    "UNIFORM_TOLERANCE",
    "RecordedFlight",
    "read_campaign_flights",
    "read_recorded",
    "check_flight",
    "judge_flight",
    "judge_flights",
]

RECORDED = "recorded"
"""The method (and controller column) of a recorded flight's verdict rows."""

UNIFORM_TOLERANCE = 1e-3
"""Most distance of a sample from the uniform grid, in steps, for a time base to be judged as it is
(a window's edge then moves by at most a thousandth of a step); beyond it the flight is resampled."""


@dataclass
class RecordedFlight:
    """A flight ready to judge.

    Attributes
    ----------
    label : its name in the verdict.
    entry : the campaign's flight (file, format, map).
    arrays : the log arrays it holds (:func:`quadfl.verify.signals.flight_arrays`), on the uniform
        time base ``t`` = k dt.
    dt : the step [s] of that time base.
    info : provenance for ``verdict.json``: source (the file judged), sha256, bytes, format, samples,
        duration_s, dt_s, time_base (uniform, or resampled from what), recorded_from (a saved
        flight's own source and SHA-256), and the reader's time base and rate.
    """

    label: str
    entry: FlightEntry
    arrays: dict[str, np.ndarray]
    dt: float
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def duration(self) -> float:
        """The time base's last time [s] (0 at the first sample)."""
        return float(self.arrays["t"][-1])

    def log(self) -> SimLog:
        """The flight as a :class:`~quadfl.log.SimLog` on its judged time base (a verdict's figures
        read it): the arrays it lacks are NaN."""
        n = len(self.arrays["t"])
        arrays = dict(self.arrays)
        for name, (trailing, _) in LOG_ARRAYS.items():
            arrays.setdefault(name, np.full((n, *trailing), np.nan))
        return SimLog(arrays=arrays, metadata={"dt": self.dt, "engine": "flight", "status": "completed"})


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _read_log(entry: FlightEntry):
    """The :class:`~quadfl.flight.FlightLog` of a campaign's flight: a saved flight (``.npz``) through
    :func:`~quadfl.flight.load_flight`, a ULog or CSV through :func:`~quadfl.flight.read_flight`."""
    from quadfl.flight import load_flight, read_flight

    if entry.file.suffix.lower() == ".npz" and entry.format is None and entry.map is None:
        return load_flight(entry.file)
    return read_flight(entry.file, format=entry.format, map=entry.map)


def _uniform(arrays: dict[str, np.ndarray], label: str) -> tuple[dict[str, np.ndarray], float, str]:
    """The arrays on a uniform time base, its step [s] and how it was made (see the module docstring)."""
    t = arrays["t"]
    n = len(t)
    if n < 2 or not np.all(np.isfinite(t)) or not np.all(np.diff(t) > 0):
        raise ScenarioError(f"flight {label!r}: its time base holds {n} samples, not 2 or more strictly increasing")
    span = float(t[-1] - t[0])
    dt = span / (n - 1)
    grid = t[0] + dt * np.arange(n)
    jitter = float(np.max(np.abs(t - grid)))
    if jitter <= UNIFORM_TOLERANCE * dt:
        out = dict(arrays)
        out["t"] = grid - t[0]
        return out, dt, f"uniform (samples within {jitter / dt:.2g} steps of the grid)"
    step = float(np.median(np.diff(t)))
    k = int(math.floor(span / step * (1 + 1e-12)))
    new_t = t[0] + step * np.arange(k + 1)
    out = {"t": new_t - t[0]}
    for name, value in arrays.items():
        if name in ("t", "quaternion"):  # the quaternion is derived again from the Euler angles
            continue
        flat = value.reshape(n, -1)
        cols = [np.interp(new_t, t, flat[:, j]) for j in range(flat.shape[1])]
        out[name] = np.stack(cols, axis=-1).reshape((k + 1, *value.shape[1:]))
    text = (
        f"resampled linearly onto a uniform {step:.6g} s grid (its median step) from {n} samples "
        f"{float(np.min(np.diff(t))):.6g} .. {float(np.max(np.diff(t))):.6g} s apart"
    )
    return out, step, text


def read_recorded(label: str, entry: FlightEntry) -> RecordedFlight:
    """Read one flight and put it on a uniform time base (one line on any reader error)."""
    log = _read_log(entry)
    arrays, dt, how = _uniform(flight_arrays(log), label)
    flight = log.flight
    info: dict[str, Any] = {
        "label": label,
        "source": str(entry.file),
        "sha256": _sha256(entry.file),
        "bytes": int(entry.file.stat().st_size),
        "format": "quadfl flight (.npz)" if entry.file.suffix.lower() == ".npz" else flight.get("format"),
        "map": entry.map,
        "samples": int(len(arrays["t"])),
        "duration_s": float(arrays["t"][-1]),
        "dt_s": float(dt),
        "time_base": how,
        "reader_time_base": flight.get("time_base"),
        "signals": sorted(name for name in SIGNALS if missing_array(name, arrays) is None),
    }
    if entry.file.suffix.lower() == ".npz" and flight.get("source"):
        info["recorded_from"] = {"source": flight.get("source"), "sha256": flight.get("sha256")}
    return RecordedFlight(label=label, entry=entry, arrays=arrays, dt=dt, info=info)


def _earliest(req: Requirement) -> float:
    from quadfl.verify.campaign import _earliest as earliest

    return earliest(req.tree)


def check_flight(flight: RecordedFlight, requirements: tuple[Requirement, ...]) -> None:
    """Refuse, in one line, a requirement the flight cannot decide: a signal it lacks (naming the
    requirement, the signal, what it needs and the flight), a window with no sample at its step, or
    one that looks only past its end."""
    for req in requirements:
        for name in signals_of(req.tree):
            lack = missing_array(name, flight.arrays)
            if lack is not None:
                raise ScenarioError(
                    f"requirement {req.name!r}: signal {name!r} ({SIGNALS[name].description}) needs "
                    f"{ARRAY_MEANINGS.get(lack, lack)}, which flight {flight.label!r} ({flight.entry.file.name}) "
                    "does not record"
                )
        try:
            check_windows(req.tree, flight.dt, req.name)
        except ScenarioError as exc:
            raise ScenarioError(f"{exc} (flight {flight.label!r})") from None
        start = _earliest(req)
        if start > flight.duration * (1 + 1e-12):
            raise ScenarioError(
                f"requirement {req.name!r}: it looks at t >= {start:g} s, past the end {flight.duration:g} s of "
                f"flight {flight.label!r} (vacuously true); move the window"
            )


def read_campaign_flights(campaign) -> list[RecordedFlight]:
    """Every flight of ``campaign``, read and checked against its requirements (:func:`check_flight`)."""
    out = []
    for label, entry in campaign.flights:
        flight = read_recorded(label, entry)
        check_flight(flight, campaign.requirements)
        out.append(flight)
    return out


def judge_flight(flight: RecordedFlight, requirements: tuple[Requirement, ...], seed: int = 0) -> list[Finding]:
    """One :class:`~quadfl.verify.finding.Finding` per requirement on ``flight`` (method ``recorded``)."""
    names = sorted({"t", *(s for r in requirements for s in signals_of(r.tree))})
    sig = {k: v[None, :] for k, v in compute_signals(flight.arrays, flight.dt, names).items()}
    log = flight.log()
    out = []
    for req in requirements:
        rho = float(robustness(req.tree, sig, flight.dt)[0])
        witness: Witness = explain(req.tree, sig, flight.dt)
        out.append(
            Finding(
                requirement=req.name,
                scenario=flight.label,
                controller=RECORDED,
                passed=passes(rho),
                robustness=rho,
                witness=witness,
                worst_parameters={},
                simulations=0,
                history=np.array([rho]),
                first_violation=1 if violates(rho) else None,
                probability=None,
                method=RECORDED,
                seed=int(seed),
                worst_log=log,
                flight=dict(flight.info),
            )
        )
    return out


def judge_flights(campaign, flights: list[RecordedFlight] | None = None) -> list[Finding]:
    """The findings of every flight of ``campaign`` (read here unless given), flight by flight."""
    flights = read_campaign_flights(campaign) if flights is None else flights
    return [f for flight in flights for f in judge_flight(flight, campaign.requirements, campaign.search.seed)]
