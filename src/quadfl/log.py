"""The simulation log: named arrays, metadata and exit status; saved as ``.npz`` (and CSV).

The ``.npz`` holds exactly the arrays of :data:`LOG_ARRAYS` plus ``metadata``, a JSON string, so
``np.load(path, allow_pickle=False)`` reads everything.
"""

from __future__ import annotations

import csv
import enum
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import LogError

__all__ = ["ExitStatus", "SimLog", "LOG_ARRAYS", "load_log"]

# name -> (trailing shape, unit/description)
LOG_ARRAYS: dict[str, tuple[tuple[int, ...], str]] = {
    "t": ((), "time [s]"),
    "position": ((3,), "p_W [m]"),
    "velocity": ((3,), "p_W' [m/s]"),
    "attitude": ((3,), "phi, theta, psi [rad]"),
    "attitude_rate": ((3,), "alpha' [rad/s]"),
    "thrust": ((), "u [N]"),
    "thrust_rate": ((), "u' [N/s]"),
    "torque": ((3,), "tau_B [N m]"),
    "rotor_forces": ((4,), "f_1..f_4 [N]"),
    "ref_position": ((3,), "p_r [m]"),
    "ref_yaw": ((), "psi_r [rad]"),
}


class ExitStatus(str, enum.Enum):
    """Why a run stopped."""

    COMPLETED = "completed"
    SINGULAR = "singular"
    DIVERGED = "diverged"
    INTERRUPTED = "interrupted"


@dataclass
class SimLog:
    """A closed-loop run. Row 0 is the initial state; a completed run's last row is t = duration.

    ``rotor_forces``, ``torque`` and ``thrust`` in row k are the commands computed from the state of
    row k (and, for held control, applied over [t_k, t_k + dt)).
    """

    arrays: dict[str, np.ndarray]
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        missing = set(LOG_ARRAYS) - set(self.arrays)
        if missing:
            raise LogError(f"log lacks arrays: {', '.join(sorted(missing))}")

    def __getattr__(self, name: str) -> np.ndarray:
        arrays = self.__dict__.get("arrays", {})
        if name in arrays:
            return arrays[name]
        raise AttributeError(name)

    @property
    def status(self) -> ExitStatus:
        return ExitStatus(self.metadata.get("status", "completed"))

    @property
    def message(self) -> str:
        return self.metadata.get("message", "")

    @property
    def n(self) -> int:
        return int(self.arrays["t"].shape[0])

    # --- derived quantities -------------------------------------------------------------------
    @property
    def position_error(self) -> np.ndarray:
        """p - p_r [m], (n, 3)."""
        return self.arrays["position"] - self.arrays["ref_position"]

    @property
    def yaw_error(self) -> np.ndarray:
        """psi - psi_r [rad], (n,)."""
        return self.arrays["attitude"][:, 2] - self.arrays["ref_yaw"]

    # --- I/O ------------------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(path.suffix + ".npz") if path.suffix else path.with_suffix(".npz")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(path, "wb") as fh:
                np.savez(fh, metadata=np.array(json.dumps(self.metadata)), **{k: self.arrays[k] for k in LOG_ARRAYS})
        except OSError as exc:
            raise LogError(f"cannot write log {str(path)!r}: {exc.strerror or exc}") from None
        return path

    def save_csv(self, path: str | Path) -> Path:
        """One row per sample, one column per scalar (e.g. position_x), metadata in a comment line."""
        path = Path(path)
        columns: list[str] = []
        data: list[np.ndarray] = []
        for name, (shape, _) in LOG_ARRAYS.items():
            arr = self.arrays[name]
            if shape == ():
                columns.append(name)
                data.append(arr[:, None])
            else:
                suffixes = {"position": "xyz", "velocity": "xyz", "ref_position": "xyz", "torque": "xyz",
                            "attitude": ("phi", "theta", "psi"), "attitude_rate": ("phi", "theta", "psi")}
                sfx = suffixes.get(name, [str(i + 1) for i in range(shape[0])])
                columns += [f"{name}_{s}" for s in sfx]
                data.append(arr)
        table = np.hstack(data) if data else np.zeros((0, 0))
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(path, "w", newline="") as fh:
                fh.write("# " + json.dumps(self.metadata) + "\n")
                writer = csv.writer(fh)
                writer.writerow(columns)
                writer.writerows(table.tolist())
        except OSError as exc:
            raise LogError(f"cannot write CSV {str(path)!r}: {exc.strerror or exc}") from None
        return path


def load_log(path: str | Path) -> SimLog:
    """Read a log written by :meth:`SimLog.save`; a clear :class:`LogError` for anything else."""
    path = Path(path)
    if not path.is_file():
        raise LogError(f"log file {str(path)!r} does not exist")
    try:
        with np.load(path, allow_pickle=False) as npz:
            names = set(npz.files)
            if "metadata" not in names or not set(LOG_ARRAYS) <= names:
                raise LogError(f"{str(path)!r} is not a quadfl log (missing {sorted(set(LOG_ARRAYS) - names) or ['metadata']})")
            arrays = {k: npz[k] for k in LOG_ARRAYS}
            metadata = json.loads(str(npz["metadata"]))
    except LogError:
        raise
    except Exception as exc:
        raise LogError(f"{str(path)!r} is not a quadfl log ({type(exc).__name__})") from None
    n = arrays["t"].shape[0]
    for name, (shape, _) in LOG_ARRAYS.items():
        if arrays[name].shape != (n, *shape):
            raise LogError(f"{str(path)!r} is not a quadfl log (array {name!r} has shape {arrays[name].shape})")
    return SimLog(arrays=arrays, metadata=metadata)
