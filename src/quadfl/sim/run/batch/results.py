"""What a batch's loops hand back, and how :func:`quadfl.sim.run.batch.simulate_batch` puts it together:
the result type (:class:`BatchResult`), the buffers of a Python driver (:func:`result_buffers`),
the parts of several lanes merged (:func:`merge_parts`) and the per-simulation figures
(:func:`batch_metrics`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from quadfl.log import LOG_ARRAYS, ExitStatus, SimLog
from quadfl.scenario.format import Scenario

__all__ = ["BatchResult", "result_buffers", "merge_parts", "batch_metrics"]


@dataclass
class BatchResult:
    """Outcome of :func:`quadfl.sim.run.batch.simulate_batch`.

    Attributes
    ----------
    status : (N,) str, ExitStatus values ("completed", "singular", "diverged").
    messages : N one-line messages ("" when completed).
    rows : (N,) number of log rows each simulation recorded (n_steps + 1 when completed).
    arrays : full logs, name -> (N, n_steps + 1, ...) (the core schema plus ``applied_forces`` and
        ``saturated``), NaN after a simulation's last row; empty with ``record="metrics"``.
    metrics : name -> (N,) per-simulation figures (see :func:`quadfl.sim.run.batch.simulate_batch`).
    envelope_t, envelope : times (m,) [s] and position-error norms (N, m) [m] (NaN after a failure).
    """

    scenario: Scenario
    status: np.ndarray
    messages: list[str]
    rows: np.ndarray
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    metrics: dict[str, np.ndarray] = field(default_factory=dict)
    envelope_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    envelope: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    metadata: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.status)

    def log(self, i: int) -> SimLog:
        """Simulation i's log in the core schema (needs ``record="full"``)."""
        if not self.arrays:
            raise ValueError("no logs recorded (record='metrics')")
        rows = int(self.rows[i])
        arrays = {k: v[i, :rows].copy() for k, v in self.arrays.items()}
        md = dict(self.metadata, status=str(self.status[i]), message=self.messages[i], simulation=i)
        return SimLog(arrays=arrays, metadata=md)


def result_buffers(n: int, steps: int, full: bool, envelope_points: int):
    """(arrays, acc, env_every, env_rows, envelope) of a Python batch driver: the full logs
    (N, steps + 1, ...) when ``full``, the online metrics and the error envelope, before any row."""
    arrays = {}
    if full:
        arrays = {name: np.full((n, steps + 1, *shape), np.nan) for name, (shape, _) in LOG_ARRAYS.items()}
        arrays["applied_forces"] = np.full((n, steps + 1, 4), np.nan)
        arrays["saturated"] = np.zeros((n, steps + 1), dtype=bool)
    acc = {
        "sumsq": np.zeros(n),
        "max_err": np.zeros(n),
        "final_err": np.full(n, np.nan),
        "final_yaw": np.full(n, np.nan),
        "fmax": np.full(n, -np.inf),
        "fmin": np.full(n, np.inf),
        "amax": np.full(n, -np.inf),
        "amin": np.full(n, np.inf),
        "sat": np.zeros(n, dtype=np.int64),
        "mincos": np.full(n, np.inf),
        "final_t": np.full(n, np.nan),
    }
    env_every = max(1, steps // max(1, envelope_points - 1))
    env_rows = np.arange(0, steps + 1, env_every)
    return arrays, acc, env_every, env_rows, np.full((n, len(env_rows)), np.nan)


def merge_parts(parts: list[dict], record: str):
    """(status, messages, rows, acc, arrays, env_t, envelope) of the whole batch from its parts'
    results dicts (lanes, in simulation order): each array concatenated along the simulations."""
    merged = {
        k: (np.concatenate([pt[k] for pt in parts]) if k not in ("messages", "arrays", "env_t", "acc") else None)
        for k in parts[0]
    }
    status, rows, acc, envelope = merged["status"], merged["rows"], {}, merged["envelope"]
    messages: list[str] = sum((pt["messages"] for pt in parts), [])
    for key in parts[0]["acc"]:
        acc[key] = np.concatenate([pt["acc"][key] for pt in parts])
    arrays = {}
    if record == "full":
        arrays = {k: np.concatenate([pt["arrays"][k] for pt in parts]) for k in parts[0]["arrays"]}
    env_t = parts[0]["env_t"]
    return status, messages, rows, acc, arrays, env_t, envelope


def batch_metrics(
    status: np.ndarray, rows: np.ndarray, acc: dict[str, np.ndarray], dt: float, band: float
) -> dict[str, np.ndarray]:
    """The per-simulation figures of :func:`quadfl.sim.run.batch.simulate_batch` from the online
    accumulators ``acc`` (NaN where a simulation recorded no row)."""
    a = acc
    count = np.maximum(rows, 1)
    completed = status == ExitStatus.COMPLETED.value
    return {
        "final_time": a["final_t"],
        "final_position_error": a["final_err"],
        "rms_position_error": np.where(rows > 0, np.sqrt(a["sumsq"] / count), np.nan),
        "max_position_error": np.where(rows > 0, a["max_err"], np.nan),
        "final_yaw_error": a["final_yaw"],
        "peak_rotor_force": np.where(rows > 0, np.maximum(a["fmax"], -a["fmin"]), np.nan),  # max |f_cmd|
        "min_rotor_force": np.where(rows > 0, a["fmin"], np.nan),
        "peak_applied_force": np.where(rows > 0, a["amax"], np.nan),
        "min_applied_force": np.where(rows > 0, a["amin"], np.nan),
        "time_in_saturation": a["sat"] * dt,
        "max_tilt": np.where(rows > 0, np.arccos(np.clip(a["mincos"], -1.0, 1.0)), np.nan),
        "converged": completed & (a["final_err"] < band),
    }
