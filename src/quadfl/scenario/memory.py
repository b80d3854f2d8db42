"""The memory a run may take: its estimate per step, the size of its log, and the refusal of a run
that would exceed what a log may hold or what the machine has free, before anything is allocated.

Called by :mod:`quadfl.scenario.format` (before it samples a reference over the horizon) and by the
runners (:func:`quadfl.sim.run.simulate.check_run_memory`, the engine's delay lines, sweeps). Imports only
the log's schema (:mod:`quadfl.log`), so the scenario format does not import the runner.
"""

from __future__ import annotations

import numpy as np

from quadfl.errors import ScenarioError
from quadfl.log import EFFECT_ARRAYS, LOG_ARRAYS, MAX_LOG_BYTES, OPTIONAL_ARRAYS, available_bytes

__all__ = [
    "RUN_BYTES_PER_ROW",
    "EFFECT_ROW_BYTES",
    "MAX_RUN_BYTES_FRACTION",
    "available_bytes",
    "estimate_run_bytes",
    "log_bytes",
    "check_steps_memory",
]

RUN_BYTES_PER_ROW = 1100
"""[B] Peak memory of a run per log row (step): the reference samples (p_r^(0..4), psi_r^(0..2):
144 B, again for the continuous mode's half steps), the engine's log buffer (31 floats) and its
named arrays, the derived quaternion and body rate, and the temporaries of the summary and of saving
the log (.npz and CSV). Measured (tracemalloc, 2e5 steps, run + summary + .npz + CSV; see
:func:`estimate_run_bytes`): at most 896 B, and 893 B from the peak RSS of a 2e6-step analytic run
(1.70 GiB above the interpreter's); the constant has ~20 % margin. ``tests/test_output.py`` checks it."""
EFFECT_ROW_BYTES = 2 * 8 * 16
"""[B] More memory per step of a run with the plant effects: the 16 floats of
:data:`~quadfl.log.EFFECT_ARRAYS` (rotor speeds, the estimate), in the log and saved."""
MAX_RUN_BYTES_FRACTION = 0.5
"""A run may ask for at most this fraction of the memory available when it starts
(:func:`~quadfl.log.available_bytes`): refused with its estimate rather than killed for memory halfway."""


def estimate_run_bytes(n_steps: int) -> int:
    """Peak memory [B] of a run of ``n_steps`` steps (n_steps + 1 log rows): rows x
    :data:`RUN_BYTES_PER_ROW`. Measured peak per row with tracemalloc on 2e5 steps (run, summary,
    .npz and CSV): analytic continuous 896 B, analytic held with rotor limits 785 B, MuJoCo 752 B,
    MuJoCo with rotor limits 785 B, a Python controller held 588 B."""
    return (int(n_steps) + 1) * RUN_BYTES_PER_ROW


def log_bytes(n_steps: int, effects: bool = False) -> int:
    """Bytes [B] of the arrays of a log of ``n_steps`` steps with every array of the schema
    (:data:`~quadfl.log.LOG_ARRAYS` and :data:`~quadfl.log.OPTIONAL_ARRAYS`; the
    :data:`~quadfl.log.EFFECT_ARRAYS` only for a run with ``effects``): what ``load_log`` counts
    against :data:`~quadfl.log.MAX_LOG_BYTES`."""
    schema = {k: v for k, v in {**LOG_ARRAYS, **OPTIONAL_ARRAYS}.items() if effects or k not in EFFECT_ARRAYS}
    per_row = sum(8 * int(np.prod(shape)) for shape, _ in schema.values()) - 7  # bool: 1 B
    return (int(n_steps) + 1) * per_row


def check_steps_memory(n: int, duration: float, dt: float, effects: bool = False, extra_bytes: int = 0) -> None:
    """Refuse (one-line :class:`~quadfl.errors.ScenarioError`) a run of ``n`` steps (``duration`` and
    ``dt`` [s] for the message) whose log would exceed :data:`~quadfl.log.MAX_LOG_BYTES` or whose
    estimate exceeds :data:`MAX_RUN_BYTES_FRACTION` of the memory available now. ``effects``: a run of
    :mod:`quadfl.sim.run.effects` (more log arrays); ``extra_bytes`` [B]: more memory the run holds (the
    latency's delay line, added by :func:`quadfl.sim.run.simulate.check_run_memory`).
    Also called by :mod:`quadfl.scenario.format` before it samples the reference over the horizon, which
    for 1e7 steps takes longer than the refusal should."""
    what = f"duration: {duration:g} s at dt = {dt:g} s is {n} steps"
    fix = "shorten the duration or lengthen dt"
    if log_bytes(n, effects) > MAX_LOG_BYTES:
        raise ScenarioError(
            f"{what}, whose log would take {log_bytes(n, effects) / 2**30:.3g} GiB, more than the "
            f"{MAX_LOG_BYTES / 2**30:g} GiB a quadfl log may have; {fix}"
        )
    need = estimate_run_bytes(n) + (n + 1) * (EFFECT_ROW_BYTES if effects else 0)
    need += int(extra_bytes)
    avail = available_bytes()
    if avail is not None and need > MAX_RUN_BYTES_FRACTION * avail:
        raise ScenarioError(
            f"{what}, which needs about {need / 2**30:.3g} GiB of memory ({RUN_BYTES_PER_ROW} B per "
            f"step), more than {MAX_RUN_BYTES_FRACTION:.0%} of the {avail / 2**30:.3g} GiB available; {fix}"
        )
