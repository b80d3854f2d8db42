"""A recorded flight in quadfl's conventions: :class:`FlightLog`, saved as a quadfl log (``.npz``).

Frames and units are quadfl's (docs/logs.md): world frame z up, gravity (0, 0, -9.81) m/s²; body
frame x forward, y left, z up along the thrust (FLU); quaternions (w, x, y, z) body -> world with
w >= 0; XYZ Euler angles alpha = (phi, theta, psi), R = Rx(phi) Ry(theta) Rz(psi), psi continuous.
A PX4 log (world NED, body FRD) is turned by pi about x into this (world x north, y west, z up).

Every array shares the time base ``t``. A signal the source does not hold is absent from
:attr:`FlightLog.extras` (never NaN-filled). The saved file holds the arrays of every simulated log
(:data:`quadfl.log.LOG_ARRAYS`), so :func:`quadfl.log.load_log` and ``quadfl render`` read it;
those a flight cannot give (the commanded thrust, torque and rotor forces, the reference where the
source has none) are NaN there and listed in ``metadata["flight"]["absent"]``. The flight's own arrays
(:data:`FLIGHT_ARRAYS`) are further members of the same ``.npz``, read back by :func:`load_flight`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quadfl.errors import LogError

__all__ = [
    "FlightLog",
    "FlightLogError",
    "FLIGHT_ARRAYS",
    "STATE_ARRAYS",
    "MAX_MOTORS",
    "load_flight",
]

MAX_MOTORS = 12
"""Most motor channels a flight's ``motor_commands`` or ``pwm`` may hold (PX4's actuator_motors has 12)."""


class FlightLogError(LogError):
    """A flight log or column map cannot be read: one line naming the file and the field."""


STATE_ARRAYS: dict[str, tuple[tuple[int, ...], str]] = {
    "t": ((), "time since the first sample of the time base [s]"),
    "position": ((3,), "p_W, world frame z up [m]"),
    "velocity": ((3,), "p_W', world frame [m/s]"),
    "quaternion": ((4,), "q_WB (w, x, y, z), body (FLU) -> world (z up), w >= 0 [-]"),
    "body_rate": ((3,), "omega_B, body frame FLU [rad/s]"),
    "attitude": ((3,), "alpha = (phi, theta, psi), XYZ Euler of q_WB, psi continuous [rad]"),
    "attitude_rate": ((3,), "alpha' = J(alpha)^-1 omega_B [rad/s]"),
}
"""The state every flight has: name -> (trailing shape, meaning [unit])."""

FLIGHT_ARRAYS: dict[str, tuple[tuple[int, ...] | str, str]] = {
    "specific_force": ((3,), "accelerometer: (a_W - g) in the body frame FLU, +9.81 z at hover [m/s^2]"),
    "acceleration": ((3,), "p_W'', world frame, as the source estimated it [m/s^2]"),
    "motor_commands": ("k", "normalised motor commands in the source's motor order (PX4 actuator_motors) [-]"),
    "pwm": ("k", "motor PWM pulse widths in the source's motor order [us]"),
    "thrust_setpoint": ((), "normalised collective thrust setpoint along body +z [-]"),
    "torque_setpoint": ((3,), "normalised torque setpoint, body frame FLU [-]"),
    "rate_setpoint": ((3,), "body rate setpoint, body frame FLU [rad/s]"),
    "attitude_setpoint": ((4,), "attitude setpoint q_WB (w, x, y, z), w >= 0 [-]"),
    "ref_velocity": ((3,), "reference velocity p_r', world frame [m/s]"),
    "residual_force": ((3,), "residual (aerodynamic) force f_a, world frame [N], as the source computed it"),
    "hover_throttle": ((), "the flight controller's hover throttle estimate [-]"),
}
"""The optional arrays of a flight (name -> (trailing shape, meaning [unit])); ``"k"``: one column per
motor, 1..:data:`MAX_MOTORS`. Present only where the source holds the signal."""

_NO_FLIGHT = ("thrust", "thrust_rate", "torque", "rotor_forces")
"""Arrays of every simulated log a recorded flight does not hold (commanded in newtons): NaN when saved."""


@dataclass
class FlightLog:
    """A recorded flight on one time base, in quadfl's frames (see the module docstring).

    Attributes
    ----------
    t : (n,) [s], strictly increasing, 0 at the first sample of the time base.
    position : (n, 3) p_W [m], world frame z up.
    velocity : (n, 3) p_W' [m/s], world frame.
    quaternion : (n, 4) q_WB (w, x, y, z), body FLU -> world, w >= 0.
    body_rate : (n, 3) omega_B [rad/s], body frame FLU.
    attitude : (n, 3) XYZ Euler angles (phi, theta, psi) of ``quaternion`` [rad], psi unwrapped.
    attitude_rate : (n, 3) alpha' = J(alpha)^-1 omega_B [rad/s].
    ref_position : (n, 3) p_r [m], world frame, or None where the source has no reference.
    ref_yaw : (n,) psi_r [rad], or None.
    extras : the :data:`FLIGHT_ARRAYS` the source holds, each (n, ...) on ``t``.
    metadata : provenance: ``flight`` = {source, sha256, format, map, time_base, t0, topics, frames,
        absent, parameters (PX4), ...}; saved as the log's JSON metadata.
    """

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    quaternion: np.ndarray
    body_rate: np.ndarray
    attitude: np.ndarray
    attitude_rate: np.ndarray
    ref_position: np.ndarray | None = None
    ref_yaw: np.ndarray | None = None
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = self.t.shape[0]
        for name, (trailing, _) in STATE_ARRAYS.items():
            arr = getattr(self, name)
            if arr.shape != (n, *trailing):
                raise FlightLogError(f"flight array {name!r} has shape {arr.shape}, expected {(n, *trailing)}")
        for name, arr in self.extras.items():
            if name not in FLIGHT_ARRAYS:
                raise FlightLogError(f"unknown flight array {name!r}")
            if arr.shape[0] != n:
                raise FlightLogError(f"flight array {name!r} has {arr.shape[0]} rows, 't' has {n}")

    @property
    def n(self) -> int:
        return int(self.t.shape[0])

    @property
    def flight(self) -> dict[str, Any]:
        """The provenance table ``metadata["flight"]``."""
        return self.metadata.setdefault("flight", {})

    def __getitem__(self, name: str) -> np.ndarray:
        """A state array, ``ref_position``/``ref_yaw`` or an extra, by name (KeyError if absent)."""
        if name in STATE_ARRAYS:
            return getattr(self, name)
        if name in ("ref_position", "ref_yaw"):
            arr = getattr(self, name)
            if arr is None:
                raise KeyError(name)
            return arr
        return self.extras[name]

    def has(self, name: str) -> bool:
        try:
            self[name]
        except KeyError:
            return False
        return True

    def to_simlog(self):
        """The flight as a :class:`quadfl.log.SimLog` (the schema of a simulated log): arrays a
        flight does not hold are NaN and listed in ``metadata["flight"]["absent"]``."""
        from quadfl.log import SimLog

        n = self.n
        nan = np.full(n, np.nan)
        absent = list(_NO_FLIGHT)
        ref_position = self.ref_position
        ref_yaw = self.ref_yaw
        if ref_position is None:
            ref_position = np.full((n, 3), np.nan)
            absent.append("ref_position")
        if ref_yaw is None:
            ref_yaw = nan.copy()
            absent.append("ref_yaw")
        arrays = {
            "t": self.t,
            "position": self.position,
            "velocity": self.velocity,
            "attitude": self.attitude,
            "attitude_rate": self.attitude_rate,
            "thrust": nan.copy(),
            "thrust_rate": nan.copy(),
            "torque": np.full((n, 3), np.nan),
            "rotor_forces": np.full((n, 4), np.nan),
            "ref_position": ref_position,
            "ref_yaw": ref_yaw,
            "quaternion": self.quaternion,
            "body_rate": self.body_rate,
        }
        md = json.loads(json.dumps(self.metadata))  # a copy
        md.setdefault("flight", {})["absent"] = absent
        md["flight"]["arrays"] = sorted(self.extras)
        return SimLog(arrays=arrays, metadata=md)

    def save(self, path: str | Path) -> Path:
        """Write the flight as a quadfl log ``.npz`` (the simulated log's arrays, then
        :data:`FLIGHT_ARRAYS`); ``np.load(path, allow_pickle=False)`` reads all of it."""
        log = self.to_simlog()
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(path.suffix + ".npz") if path.suffix else path.with_suffix(".npz")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            arrays: dict[str, Any] = {k: log.arrays[k] for k in log.saved_arrays()}
            arrays.update({k: np.asarray(v, dtype=float) for k, v in self.extras.items()})
            with open(path, "wb") as fh:
                np.savez(fh, metadata=np.array(json.dumps(log.metadata)), **arrays)
        except OSError as exc:
            raise FlightLogError(f"cannot write flight log {str(path)!r}: {exc.strerror or exc}") from None
        return path


def load_flight(path: str | Path) -> FlightLog:
    """Read a flight saved by :meth:`FlightLog.save` (through :func:`quadfl.log.load_log`, which
    checks the core arrays, then the flight's arrays with the same header checks); one line on error."""
    import zipfile

    from quadfl.log import _header, load_log

    path = Path(path)
    log = load_log(path)
    md = log.metadata
    if not isinstance(md.get("flight"), dict):
        raise FlightLogError(f"{str(path)!r} is a quadfl log but not a recorded flight (no metadata 'flight')")
    absent = set(md["flight"].get("absent", []) or [])
    n = log.n
    extras: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(path) as zf:
            infos = {i.filename: i for i in zf.infolist()}
            for name, (trailing, _) in FLIGHT_ARRAYS.items():
                info = infos.get(f"{name}.npy")
                if info is None:
                    continue
                shape, dtype = _header(zf, info, path)
                if dtype.kind != "f" or dtype.hasobject:
                    raise FlightLogError(f"{str(path)!r}: flight array {name!r} has dtype {dtype}, not float")
                want_ok = (
                    len(shape) == 2 and 1 <= shape[1] <= MAX_MOTORS
                    if trailing == "k"
                    else tuple(shape[1:]) == trailing and len(shape) == 1 + len(trailing)
                )
                if not want_ok or shape[0] != n:
                    raise FlightLogError(f"{str(path)!r}: flight array {name!r} has shape {shape} (log has {n} rows)")
                with zf.open(info) as fh:
                    extras[name] = np.asarray(np.lib.format.read_array(fh, allow_pickle=False), dtype=float)
    except FlightLogError:
        raise
    except Exception as exc:  # zip and npy errors of every kind
        raise FlightLogError(f"{str(path)!r}: cannot read its flight arrays ({type(exc).__name__})") from None
    a = log.arrays
    return FlightLog(
        t=a["t"],
        position=a["position"],
        velocity=a["velocity"],
        quaternion=a["quaternion"],
        body_rate=a["body_rate"],
        attitude=a["attitude"],
        attitude_rate=a["attitude_rate"],
        ref_position=None if "ref_position" in absent else a["ref_position"],
        ref_yaw=None if "ref_yaw" in absent else a["ref_yaw"],
        extras=extras,
        metadata=md,
    )
