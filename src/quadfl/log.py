"""The simulation log: named arrays, metadata and exit status; saved as ``.npz`` (and CSV).

The ``.npz`` holds the arrays of :data:`LOG_ARRAYS` (every log), those of :data:`OPTIONAL_ARRAYS`
that the run has, and ``metadata``, a JSON string, so ``np.load(path, allow_pickle=False)`` reads
everything. :data:`ATTITUDE_ARRAYS` (``quaternion``, ``body_rate``) are derived from ``attitude``
and ``attitude_rate`` by :func:`attitude_arrays` whenever a log is built or loaded without them
(logs written before they existed), so every :class:`SimLog` has them.
"""

from __future__ import annotations

import csv
import enum
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quadfl.errors import LogError

__all__ = [
    "ExitStatus",
    "SimLog",
    "LOG_ARRAYS",
    "OPTIONAL_ARRAYS",
    "ATTITUDE_ARRAYS",
    "LIMIT_ARRAYS",
    "EFFECT_ARRAYS",
    "load_log",
    "check_log_memory",
    "available_memory",
    "available_bytes",
    "attitude_arrays",
    "heading",
    "wrap_pi",
]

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
"""The arrays of every log: name -> (trailing shape, unit/description). Rotors are in the vehicle's
order (columns of its allocation B; the paper's layout of eq. (1) is one case)."""

ATTITUDE_ARRAYS: dict[str, tuple[tuple[int, ...], str]] = {
    "quaternion": ((4,), "q_WB (w, x, y, z), body -> world, w >= 0 [-]"),
    "body_rate": ((3,), "omega_B = J(alpha) alpha', body frame [rad/s]"),
}
"""Derived from ``attitude`` and ``attitude_rate`` (:func:`attitude_arrays`); in every saved log."""

LIMIT_ARRAYS: dict[str, tuple[tuple[int, ...], str]] = {
    "applied_forces": ((4,), "f_1..f_4 the rotors produce: the clipped command, or the lag's state [N]"),
    "saturated": ((), "row k's command was clipped to the rotor limits [bool]"),
}
"""Runs with realism toggles or a plant mismatch (rotor limits, lag, ...): what the rotors really did."""

EFFECT_ARRAYS: dict[str, tuple[tuple[int, ...], str]] = {
    "rotor_speeds": ((4,), "omega_1..omega_4, the rotors' spin rates (a [vehicle.rotor] plant) [rad/s]"),
    "estimate_position": ((3,), "the estimator's p_W (a [realism.estimator] run) [m]"),
    "estimate_velocity": ((3,), "the estimator's p_W' [m/s]"),
    "estimate_attitude": ((3,), "the estimator's phi, theta, psi [rad]"),
    "estimate_attitude_rate": ((3,), "the estimator's alpha' [rad/s]"),
}
"""Runs with the plant effects: the rotor speeds and the estimate beside the true state
(``position`` ... ``attitude_rate`` stay the truth)."""

OPTIONAL_ARRAYS: dict[str, tuple[tuple[int, ...], str]] = {**ATTITUDE_ARRAYS, **LIMIT_ARRAYS, **EFFECT_ARRAYS}
"""Arrays a log may hold besides :data:`LOG_ARRAYS`; :func:`load_log` reads logs with or without them."""

_BOOL_ARRAYS = frozenset({"saturated"})
_CSV_BLOCK = 4096  # rows per block written by SimLog.save_csv

_CSV_SUFFIXES = {
    "position": "xyz",
    "velocity": "xyz",
    "ref_position": "xyz",
    "torque": "xyz",
    "attitude": ("phi", "theta", "psi"),
    "attitude_rate": ("phi", "theta", "psi"),
    "quaternion": "wxyz",
    "body_rate": "xyz",
    "estimate_position": "xyz",
    "estimate_velocity": "xyz",
    "estimate_attitude": ("phi", "theta", "psi"),
    "estimate_attitude_rate": ("phi", "theta", "psi"),
}


def attitude_arrays(attitude: np.ndarray, attitude_rate: np.ndarray) -> dict[str, np.ndarray]:
    """``quaternion`` (..., 4) (w, x, y, z) of R_WB with w >= 0 and ``body_rate`` omega_B (..., 3)
    [rad/s] = J(alpha) alpha' of XYZ Euler angles ``attitude`` (..., 3) [rad] and their rates
    ``attitude_rate`` (..., 3) [rad/s], by :mod:`quadfl.model.kinematics` (the one home of both formulas).
    Every log (single runs of both engines, batch logs, loaded logs) gets them from here."""
    from quadfl.model.kinematics import Trig, euler_jacobian_rows, matvec, quat_from_euler

    att = np.asarray(attitude, dtype=float)
    rate = np.asarray(attitude_rate, dtype=float)
    with np.errstate(invalid="ignore", over="ignore"):  # a diverged or hostile row derives to NaN, silently
        # J(alpha) holds no function of phi: Trig gets 0.0 in its place (theta's and psi's sines and cosines only).
        jac = euler_jacobian_rows(Trig(0.0, att[..., 1], att[..., 2]))
        omega = matvec(jac, (rate[..., 0], rate[..., 1], rate[..., 2]))
        return {"quaternion": quat_from_euler(att), "body_rate": np.stack(omega, axis=-1)}


def heading(attitude: np.ndarray) -> np.ndarray:
    """Heading [rad] in (-pi, pi]: the angle about world z of the body x axis projected on the
    horizontal plane, atan2(R_10, R_00) of R_WB(alpha) (``attitude`` (..., 3), XYZ Euler [rad]).

    Equals psi at zero tilt; at tilt the two differ (R_00 = cos psi cos theta,
    R_10 = sin psi cos phi + cos psi sin theta sin phi). SE(3)-style controllers track it.
    """
    from quadfl.model.kinematics import rotation_rows, trig

    rows = rotation_rows(trig(np.asarray(attitude, dtype=float)))
    return np.arctan2(rows[1][0], rows[0][0])


def wrap_pi(angle):
    """Angles [rad] wrapped to (-pi, pi] (:func:`quadfl.model.kinematics.wrap_angle` wraps to [-pi, pi))."""
    from quadfl.model.kinematics import wrap_angle

    return -wrap_angle(-np.asarray(angle, dtype=float)) + 0.0  # + 0.0: no -0.0 in a summary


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
    row k (and, for held control, applied over [t_k, t_k + dt)); ``applied_forces`` and
    ``saturated`` (runs with rotor limits, lag or other realism) what the rotors produced over it.
    ``quaternion`` and ``body_rate`` are derived from the Euler angles when not given
    (:func:`attitude_arrays`).
    """

    arrays: dict[str, np.ndarray]
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        missing = set(LOG_ARRAYS) - set(self.arrays)
        if missing:
            raise LogError(f"log lacks arrays: {', '.join(sorted(missing))}")
        if not set(ATTITUDE_ARRAYS) <= set(self.arrays):
            for name, arr in attitude_arrays(self.arrays["attitude"], self.arrays["attitude_rate"]).items():
                self.arrays.setdefault(name, arr)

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
        """psi - psi_r [rad], (n,): the XYZ-Euler yaw error (not wrapped; psi is continuous)."""
        return self.arrays["attitude"][:, 2] - self.arrays["ref_yaw"]

    @property
    def heading_error(self) -> np.ndarray:
        """Heading error [rad] in (-pi, pi], (n,): :func:`heading` of the attitude minus psi_r, wrapped.

        Equal to the wrapped :attr:`yaw_error` at zero tilt; SE(3)-style controllers are judged on it.
        """
        return wrap_pi(heading(self.arrays["attitude"]) - self.arrays["ref_yaw"])

    def saved_arrays(self) -> list[str]:
        """Names of the arrays :meth:`save` and :meth:`save_csv` write: the core schema, then the
        optional arrays this log has, in :data:`OPTIONAL_ARRAYS` order."""
        return list(LOG_ARRAYS) + [k for k in OPTIONAL_ARRAYS if k in self.arrays]

    # --- I/O ------------------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(path.suffix + ".npz") if path.suffix else path.with_suffix(".npz")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(path, "wb") as fh:
                arrays: dict[str, Any] = {k: self.arrays[k] for k in self.saved_arrays()}
                np.savez(fh, metadata=np.array(json.dumps(self.metadata)), **arrays)
        except OSError as exc:
            raise LogError(f"cannot write log {str(path)!r}: {exc.strerror or exc}") from None
        return path

    def save_csv(self, path: str | Path) -> Path:
        """One row per sample, one column per scalar (e.g. position_x, quaternion_w, applied_forces_1),
        metadata in a comment line; ``saturated`` is written as 1.0 / 0.0. Written in blocks of rows
        (no table of the whole log in memory)."""
        path = Path(path)
        columns: list[str] = []
        data: list[np.ndarray] = []
        schema = {**LOG_ARRAYS, **OPTIONAL_ARRAYS}
        for name in self.saved_arrays():
            shape = schema[name][0]
            arr = self.arrays[name]
            if shape == ():
                columns.append(name)
                data.append(arr[:, None])
            else:
                sfx = _CSV_SUFFIXES.get(name, [str(i + 1) for i in range(shape[0])])
                columns += [f"{name}_{s}" for s in sfx]
                data.append(arr)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(path, "w", newline="") as fh:
                fh.write("# " + json.dumps(self.metadata) + "\n")
                writer = csv.writer(fh)
                writer.writerow(columns)
                for start in range(0, self.n, _CSV_BLOCK):
                    block = np.hstack([np.asarray(a[start : start + _CSV_BLOCK], dtype=float) for a in data])
                    writer.writerows(block.tolist())
        except OSError as exc:
            raise LogError(f"cannot write CSV {str(path)!r}: {exc.strerror or exc}") from None
        return path


MAX_LOG_ROWS = 50_000_001
"""Rows of a log (quadfl.scenario.format.MAX_STEPS + 1)."""
MAX_LOG_BYTES = 4 * 2**30
"""Uncompressed bytes of a log's arrays: bounds what loading a (hostile) file can allocate."""
MAX_METADATA_CHARS = 1_000_000
"""Characters of a log's JSON metadata."""
LOG_WORK_FACTOR = 2.0
"""Peak memory of a command that reads a log and draws it (``quadfl render`` with ``--video`` and
``--plot``), per byte of the log's arrays (rows x columns x 8 B): the arrays themselves, the derived
and thinned copies of the renderer and the figures. Measured with ``/usr/bin/time`` (peak RSS less a
0.2 s log's 380 MB): 1.67 for a log of 1e6 rows (0.26 GB), 1.73 for 3e6 rows (0.79 GB); 2 leaves
room above both."""
MAX_LOG_MEMORY_FRACTION = 0.5
"""A log may ask for at most this fraction of the memory available when it is read (the fraction a
run may ask for, :data:`quadfl.scenario.memory.MAX_RUN_BYTES_FRACTION`)."""

_MD_STRINGS = (
    "scenario",
    "description",
    "engine",
    "control",
    "controller",
    "message",
    "quadfl_version",
    "mujoco_version",
)
_MD_TABLES = ("gains", "reference", "initial", "params", "plant_params", "realism", "vehicle", "plant_vehicle")
_MD_NUMBERS = ("dt", "duration", "control_dt")


def available_bytes() -> int | None:
    """Memory available to a new allocation now [B] (Linux MemAvailable; else free pages), or None
    (:func:`available_memory` adds an address-space limit; the run's budget is in :mod:`quadfl.scenario.memory`)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        import os

        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return None


def available_memory() -> int | None:
    """Bytes [B] a new allocation can take now: the memory available (Linux ``MemAvailable``, else
    free pages) and, under an address-space limit (``ulimit -v``), the room left below it; None
    where neither can be read."""
    import resource

    avail = available_bytes()
    try:
        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
        if soft != resource.RLIM_INFINITY:
            with open("/proc/self/status") as fh:
                size = next((int(ln.split()[1]) * 1024 for ln in fh if ln.startswith("VmSize:")), None)
            if size is not None:
                room = max(0, soft - size)
                avail = room if avail is None else min(avail, room)
    except (OSError, ValueError, IndexError):
        pass
    return avail


def check_log_memory(path: Path, array_bytes: int, factor: float = LOG_WORK_FACTOR) -> None:
    """Refuse, before anything is read, a log whose reading and drawing would need more than
    :data:`MAX_LOG_MEMORY_FRACTION` of the memory available: ``array_bytes`` (from the ``.npy``
    headers: rows x columns x 8 B) times ``factor`` (:data:`LOG_WORK_FACTOR`, what a command that
    renders and plots it allocates)."""
    need = array_bytes * factor
    avail = available_memory()
    if avail is not None and need > MAX_LOG_MEMORY_FRACTION * avail:
        raise LogError(
            f"log {str(path)!r} is too large for the memory here: its arrays take {array_bytes / 2**30:.3g} GiB, "
            f"and reading and drawing them needs about {need / 2**30:.3g} GiB, more than "
            f"{MAX_LOG_MEMORY_FRACTION:.0%} of the {avail / 2**30:.3g} GiB available"
        )


def _not_a_log(path: Path, why: str) -> LogError:
    return LogError(f"{str(path)!r} is not a quadfl log ({why})")


def _check_metadata(path: Path, md) -> dict:
    """The metadata's known keys have the types quadfl writes (unknown keys are left alone)."""
    if not isinstance(md, dict):
        raise _not_a_log(path, f"its metadata is a JSON {type(md).__name__}, not an object")
    for key in _MD_STRINGS:
        if key in md and not isinstance(md[key], str):
            raise _not_a_log(path, f"metadata {key!r} must be a string, got {type(md[key]).__name__}")
    for key in _MD_TABLES:
        if key in md and not isinstance(md[key], dict):
            raise _not_a_log(path, f"metadata {key!r} must be a table, got {type(md[key]).__name__}")
    for key in _MD_NUMBERS:
        v = md.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)):
            raise _not_a_log(path, f"metadata {key!r} must be a number, got {type(v).__name__}")
    if "status" in md and md["status"] not in {s.value for s in ExitStatus}:
        raise _not_a_log(
            path, f"metadata 'status' {str(md['status'])[:40]!r} is not one of {', '.join(s.value for s in ExitStatus)}"
        )
    gains = md.get("gains")
    if isinstance(gains, dict) and "name" in gains and not isinstance(gains["name"], str | type(None)):
        raise _not_a_log(path, "metadata 'gains.name' must be a string")
    ref = md.get("reference")
    if isinstance(ref, dict):
        for axis in ("x", "y", "z", "yaw"):
            v = ref.get(axis)
            if v is not None and (isinstance(v, bool) or not isinstance(v, str | int | float)):
                raise _not_a_log(path, f"metadata 'reference.{axis}' must be an expression string")
    return md


def _header(zf, info, path: Path):
    """(shape, dtype) of an .npy member, from its header alone."""
    with zf.open(info) as fh:
        version = np.lib.format.read_magic(fh)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
        else:
            raise _not_a_log(path, f"unsupported .npy version {version}")
    return shape, dtype


def load_log(path: str | Path) -> SimLog:
    """Read a log written by :meth:`SimLog.save`; a one-line :class:`LogError` for anything else.

    Nothing of the file is trusted: it must be a zip of ``.npy`` members (no pickles, no object
    arrays), each array's header is checked (float dtype, bool for ``saturated``, the schema's
    shape (:data:`LOG_ARRAYS`, and :data:`OPTIONAL_ARRAYS` where present: older logs lack them), at most
    :data:`MAX_LOG_ROWS` rows and :data:`MAX_LOG_BYTES` in all, and what reading and drawing them
    needs within the memory available, :func:`check_log_memory`) before anything is read, and the
    metadata must be a JSON object of bounded size whose known keys have the right types.
    Reference expressions in it are parsed later, like a scenario's, by :mod:`quadfl.trajectory.expr`.
    """
    import zipfile

    path = Path(path)
    if not path.is_file():
        raise LogError(f"log file {str(path)!r} does not exist")
    try:
        with open(path, "rb") as fh:
            magic = fh.read(4)
        if magic != b"PK\x03\x04":
            raise _not_a_log(path, "not an .npz archive")
        with zipfile.ZipFile(path) as zf:
            infos = {i.filename: i for i in zf.infolist()}
            names = {n[:-4] for n in infos if n.endswith(".npy")}
            if "metadata" not in names or not set(LOG_ARRAYS) <= names:
                raise _not_a_log(path, f"missing {sorted(set(LOG_ARRAYS) - names) or ['metadata']}")
            shape, dtype = _header(zf, infos["metadata.npy"], path)
            if shape != () or dtype.kind != "U" or dtype.itemsize // 4 > MAX_METADATA_CHARS:
                raise _not_a_log(path, f"metadata must be one string of at most {MAX_METADATA_CHARS} characters")
            total, n = 0, None
            present = list(LOG_ARRAYS) + [k for k in OPTIONAL_ARRAYS if k in names]
            schema = {**LOG_ARRAYS, **OPTIONAL_ARRAYS}
            for name in present:
                trailing = schema[name][0]
                info = infos[f"{name}.npy"]
                shape, dtype = _header(zf, info, path)
                kind = "b" if name in _BOOL_ARRAYS else "f"
                if dtype.kind != kind or dtype.hasobject:
                    raise _not_a_log(
                        path, f"array {name!r} has dtype {dtype}, not {'bool' if kind == 'b' else 'float'}"
                    )
                if len(shape) != 1 + len(trailing) or tuple(shape[1:]) != trailing:
                    raise _not_a_log(path, f"array {name!r} has shape {shape}")
                if n is None:
                    n = shape[0]
                if shape[0] != n:
                    raise _not_a_log(path, f"array {name!r} has {shape[0]} rows, 't' has {n}")
                if n > MAX_LOG_ROWS:
                    raise _not_a_log(path, f"{n} rows exceed the limit of {MAX_LOG_ROWS}")
                total += max(info.file_size, int(np.prod(shape)) * dtype.itemsize)
            if total > MAX_LOG_BYTES:
                raise _not_a_log(
                    path, f"its arrays would take {total / 2**30:.1f} GiB (limit {MAX_LOG_BYTES / 2**30:g} GiB)"
                )
            check_log_memory(path, total)
            arrays = {}
            for name in present:
                with zf.open(infos[f"{name}.npy"]) as fh:
                    arrays[name] = np.asarray(
                        np.lib.format.read_array(fh, allow_pickle=False), dtype=bool if name in _BOOL_ARRAYS else float
                    )
            with zf.open(infos["metadata.npy"]) as fh:
                text = str(np.lib.format.read_array(fh, allow_pickle=False))
        metadata = json.loads(text)
    except LogError:
        raise
    except RecursionError:
        raise _not_a_log(path, "its metadata is nested too deeply") from None
    except Exception as exc:  # zip, npy and JSON errors of every kind
        raise _not_a_log(path, type(exc).__name__) from None
    return SimLog(arrays=arrays, metadata=_check_metadata(path, metadata))
