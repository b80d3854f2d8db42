"""Readers of recorded flights: PX4 ULog (through pyulog) and CSV with a column map (TOML).

:func:`read_flight` is the entry point; both readers return a :class:`~quadfl.flight.log.FlightLog`
in quadfl's frames. A log is data, like a scenario file: CSV cells are parsed as JSON or numbers
(never ``eval``), a map's value expressions use the reference expression language
(:mod:`quadfl.trajectory.expr`, the variable ``x`` standing for the cell's value), and every error
is one :class:`~quadfl.flight.log.FlightLogError` line naming the file and the field. A file that
would not fit in the memory at hand is refused before it is parsed.
"""

from __future__ import annotations

import csv
import gzip
import hashlib
import io
import json
import math
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from quadfl.flight.frames import canonical_quaternion, euler_state, interpolate, px4_to_quadfl, slerp
from quadfl.flight.log import FLIGHT_ARRAYS, MAX_MOTORS, FlightLog, FlightLogError

__all__ = [
    "read_flight",
    "read_ulog",
    "read_csv",
    "ColumnMap",
    "load_map",
    "BUILTIN_MAPS",
    "ULOG_TOPICS",
    "MAX_FLIGHT_ROWS",
    "ULOG_MEMORY_FACTOR",
    "CSV_MEMORY_FACTOR",
]

ULOG_MAGIC = b"ULog\x01\x12\x35"
"""The first 7 bytes of every ULog file (the ULog file format's header)."""

ULOG_REQUIRED = ("vehicle_local_position", "vehicle_attitude", "vehicle_angular_velocity")
ULOG_OPTIONAL = (
    "vehicle_acceleration",
    "actuator_motors",
    "vehicle_attitude_setpoint",
    "vehicle_rates_setpoint",
    "vehicle_thrust_setpoint",
    "vehicle_torque_setpoint",
    "trajectory_setpoint",
)
ULOG_TOPICS = ULOG_REQUIRED + ULOG_OPTIONAL
"""The topics read from a ULog (only these are parsed)."""
ULOG_DEFAULT_BASE = "vehicle_angular_velocity"
"""The topic whose samples set a ULog's time base by default: the fastest state topic (~286 Hz on
the shared logs, the rate of actuator_motors), so rates and motor commands keep their own samples;
position (~100 Hz) is interpolated and the attitude (~200 Hz) slerped onto it."""

MAX_FLIGHT_ROWS = 10_000_000
"""Rows of an imported flight (a day at 100 Hz)."""
ULOG_MEMORY_FACTOR = 10
"""Bytes of memory a ULog import may take per byte of file (the file's bytes, pyulog's arrays of the
topics read, the resampled arrays): the file is refused before parsing where size x this exceeds the
memory available. Measured peak (tracemalloc) on the shared 1.4 MB log: 3.3x; 10 leaves margin."""
CSV_MEMORY_FACTOR = 30
"""The same for a CSV (Python's lists of parsed cells, then float arrays): measured peak 8.6x the gzip
file on a shared Neural-Fly log; 30 leaves margin (an uncompressed CSV needs less per byte)."""
MAX_MAP_CHARS = 100_000
"""Characters of a column map file."""

BUILTIN_MAPS = ("neural-fly",)
"""Names of the column maps shipped in :mod:`quadfl.flight.maps` (``--map neural-fly``)."""


# ---------------------------------------------------------------------------------------------------
# shared helpers
# ---------------------------------------------------------------------------------------------------


def _err(path: Path | str, msg: str) -> FlightLogError:
    return FlightLogError(f"{str(path)!r}: {' '.join(str(msg).split())}")


def _available_bytes() -> int | None:
    from quadfl.log import available_bytes as avail

    return avail()


def _check_memory(path: Path, factor: int, what: str) -> int:
    """The file's size [B]; refused (one line) where size x ``factor`` exceeds the memory available."""
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise _err(path, f"cannot read the {what}: {exc.strerror or exc}") from None
    avail = _available_bytes()
    if avail is not None and size * factor > avail:
        raise _err(
            path,
            f"the {what} of {size / 2**20:.1f} MiB would need about {size * factor / 2**30:.1f} GiB to import, "
            f"more than the {avail / 2**30:.1f} GiB of memory available",
        )
    return size


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _finite_rows(*arrays: np.ndarray) -> np.ndarray:
    keep = np.ones(arrays[0].shape[0], dtype=bool)
    for a in arrays:
        keep &= np.all(np.isfinite(a.reshape(a.shape[0], -1)), axis=1)
    return keep


def _assemble(
    path: Path,
    t: np.ndarray,
    position: np.ndarray,
    velocity: np.ndarray,
    quaternion: np.ndarray,
    body_rate: np.ndarray,
    ref_position: np.ndarray | None,
    ref_yaw: np.ndarray | None,
    extras: dict[str, np.ndarray],
    flight: dict[str, Any],
) -> FlightLog:
    """The FlightLog of resampled, converted arrays: Euler state derived, time from 0, metadata filled."""
    if t.shape[0] < 2:
        raise _err(path, f"only {t.shape[0]} sample(s) on the time base {flight.get('time_base')!r}")
    if t.shape[0] > MAX_FLIGHT_ROWS:
        raise _err(path, f"{t.shape[0]} samples exceed the limit of {MAX_FLIGHT_ROWS}")
    if not np.all(np.diff(t) > 0):
        raise _err(path, f"time base {flight.get('time_base')!r} is not strictly increasing")
    q = canonical_quaternion(quaternion)
    attitude, attitude_rate = euler_state(q, body_rate)
    for name, arr in {"attitude_rate": attitude_rate}.items():
        if not np.all(np.isfinite(arr)):  # theta = +-90 deg: J(alpha) is singular there
            raise _err(path, f"{name}: the attitude passes pitch +-90 deg, where the XYZ Euler rates are undefined")
    t0 = float(t[0])
    dt = np.diff(t)
    flight.update(
        {
            "t0": t0,
            "samples": int(t.shape[0]),
            "rate_hz": float(1.0 / np.median(dt)),
            "absent": [],
        }
    )
    md: dict[str, Any] = {
        "scenario": Path(str(flight.get("source", path))).name,
        "description": f"recorded flight imported from {flight.get('format')} ({Path(str(path)).name})",
        "engine": "flight",
        "control": "recorded",
        "controller": "recorded",
        "dt": float(np.median(dt)),
        "duration": float(t[-1] - t0),
        "status": "completed",
        "message": "",
        "flight": flight,
    }
    try:
        from quadfl import __version__

        md["quadfl_version"] = __version__
    except ImportError:  # pragma: no cover
        pass
    return FlightLog(
        t=t - t0,
        position=position,
        velocity=velocity,
        quaternion=q,
        body_rate=body_rate,
        attitude=attitude,
        attitude_rate=attitude_rate,
        ref_position=ref_position,
        ref_yaw=ref_yaw,
        extras=extras,
        metadata=md,
    )


# ---------------------------------------------------------------------------------------------------
# ULog
# ---------------------------------------------------------------------------------------------------


@dataclass
class _Topic:
    name: str
    t: np.ndarray  # [s], the sample time (timestamp_sample where the topic has it)
    data: dict[str, np.ndarray]

    def field(self, path: Path, name: str) -> np.ndarray:
        if name not in self.data:
            raise _err(path, f"topic {self.name!r} has no field {name!r}")
        return np.asarray(self.data[name], dtype=float)

    def vector(self, path: Path, fmt: str, k: int = 3) -> np.ndarray:
        return np.stack([self.field(path, fmt.format(i)) for i in range(k)], axis=-1)


def _ulog_topics(path: Path) -> tuple[dict[str, _Topic], Any]:
    from pyulog import ULog

    with open(path, "rb") as fh:
        head = fh.read(16)
    if len(head) < 16 or head[:7] != ULOG_MAGIC:
        raise _err(path, "not a ULog file (its header is not 'ULog' 0x01 0x12 0x35 and a version)")
    try:
        ulog = ULog(str(path), message_name_filter_list=list(ULOG_TOPICS), disable_str_exceptions=True)
    except MemoryError:
        raise _err(path, "the ULog does not fit in memory") from None
    except RecursionError:
        raise _err(path, "the ULog's message formats nest too deeply") from None
    except Exception as exc:  # pyulog raises many kinds (struct.error, IndexError, KeyError, ...) on a bad file
        raise _err(path, f"cannot parse the ULog ({type(exc).__name__}: {str(exc)[:80]})") from None
    if ulog.file_corruption:
        raise _err(path, "the ULog is corrupt or truncated (pyulog found a damaged message)")
    topics: dict[str, _Topic] = {}
    for d in ulog.data_list:
        if d.name not in ULOG_TOPICS or d.multi_id != 0:
            continue
        data = d.data
        stamp = data.get("timestamp_sample")
        if stamp is None or not np.all(stamp > 0):
            stamp = data["timestamp"]
        t = np.asarray(stamp, dtype=float) * 1e-6
        order = np.argsort(t, kind="stable")
        t = t[order]
        keep = np.concatenate([[True], np.diff(t) > 0])  # duplicate stamps: the first sample
        idx = order[keep]
        topics[d.name] = _Topic(d.name, t[keep], {k: np.asarray(v)[idx] for k, v in data.items()})
    return topics, ulog


def _truncated(path: Path) -> str | None:
    """Where a ULog ends inside a message, why (pyulog stops silently at the last whole message):
    walks the messages' headers (uint16 size, uint8 type) from the 16-byte file header to the end."""
    import struct

    data = path.read_bytes()
    end = len(data)
    off = 16
    while off + 3 <= end:
        (size,) = struct.unpack_from("<H", data, off)
        off += 3 + size
    if off != end:
        return f"the ULog is truncated: its last message ends {off - end} byte(s) past the end of the file"
    return None


def read_ulog(path: str | Path, time_base: str | None = None) -> FlightLog:
    """A PX4 ULog (pyulog) as a :class:`FlightLog` in quadfl's frames.

    Reads :data:`ULOG_TOPICS` (instance 0): ``vehicle_local_position`` (x, y, z, vx, vy, vz, ax, ay, az;
    NED), ``vehicle_attitude`` (q, FRD -> NED), ``vehicle_angular_velocity`` (FRD), and where present
    ``vehicle_acceleration`` (specific force, FRD), ``actuator_motors`` (the channels in use),
    ``vehicle_attitude_setpoint`` (q_d), ``vehicle_rates_setpoint``, ``vehicle_thrust_setpoint``,
    ``vehicle_torque_setpoint`` and ``trajectory_setpoint`` (as the reference, held between samples),
    and the parameters. The time base is ``time_base``'s samples (default
    :data:`ULOG_DEFAULT_BASE`) inside the span every required topic covers; positions, rates and
    accelerations are interpolated linearly, quaternions slerped, setpoints held (zero-order).
    Every vector goes through :func:`~quadfl.flight.frames.px4_to_quadfl`.
    """
    path = Path(path)
    if not path.is_file():
        raise _err(path, "no such flight log")
    size = _check_memory(path, ULOG_MEMORY_FACTOR, "ULog")
    topics, ulog = _ulog_topics(path)
    why = _truncated(path)
    if why is not None:
        raise _err(path, why)
    for name in ULOG_REQUIRED:
        if name not in topics or topics[name].t.shape[0] < 2:
            raise _err(path, f"topic {name!r} is missing (a ULog must hold {', '.join(ULOG_REQUIRED)})")
    base_name = time_base or ULOG_DEFAULT_BASE
    if base_name not in topics:
        raise _err(path, f"time base topic {base_name!r} is not in the log (topics: {', '.join(sorted(topics))})")

    lp, att, av = (topics[n] for n in ULOG_REQUIRED)
    pos = np.stack([lp.field(path, k) for k in ("x", "y", "z")], axis=-1)
    vel = np.stack([lp.field(path, k) for k in ("vx", "vy", "vz")], axis=-1)
    keep = _finite_rows(pos, vel)
    lp_t, pos, vel = lp.t[keep], pos[keep], vel[keep]
    estimator = {
        k: float(np.mean(np.asarray(lp.data[k], dtype=float)[keep]))
        for k in ("xy_valid", "z_valid", "v_xy_valid", "v_z_valid", "dead_reckoning")
        if k in lp.data
    }
    acc = np.stack([lp.field(path, k) for k in ("ax", "ay", "az")], axis=-1)[keep] if "ax" in lp.data else None
    q = att.vector(path, "q[{}]", 4)
    keep_q = _finite_rows(q) & (np.linalg.norm(q, axis=1) > 0.5)
    att_t, q = att.t[keep_q], q[keep_q]
    om = av.vector(path, "xyz[{}]")
    keep_w = _finite_rows(om)
    av_t, om = av.t[keep_w], om[keep_w]
    for name, tt in (("vehicle_local_position", lp_t), ("vehicle_attitude", att_t), ("vehicle_angular_velocity", av_t)):
        if tt.shape[0] < 2:
            raise _err(path, f"topic {name!r} has fewer than 2 finite samples")
    lo = max(lp_t[0], att_t[0], av_t[0])
    hi = min(lp_t[-1], att_t[-1], av_t[-1])
    tb = topics[base_name].t
    t = tb[(tb >= lo) & (tb <= hi)]
    if t.shape[0] < 2:
        raise _err(path, "the required topics do not overlap in time")

    position = px4_to_quadfl(interpolate(lp_t, pos, t))
    velocity = px4_to_quadfl(interpolate(lp_t, vel, t))
    quaternion = px4_to_quadfl(quaternion_wxyz=slerp(att_t, q, t))
    body_rate = px4_to_quadfl(interpolate(av_t, om, t))
    extras: dict[str, np.ndarray] = {}
    skipped: dict[str, str] = {}
    if acc is not None and np.all(np.isfinite(acc)):
        extras["acceleration"] = px4_to_quadfl(interpolate(lp_t, acc, t))

    def covers(top: _Topic, hold: bool) -> bool:
        # within one and a half of the topic's own sample intervals of the base's ends: np.interp
        # holds the end values there (a topic starting or ending a sample after the base's span)
        gap = 1.5 * float(np.median(np.diff(top.t))) if top.t.shape[0] > 1 else 0.0
        return bool(top.t[0] <= t[0] + gap and (hold or top.t[-1] >= t[-1] - gap))

    def held(top: _Topic, values: np.ndarray) -> np.ndarray:
        idx = np.clip(np.searchsorted(top.t, t, side="right") - 1, 0, top.t.shape[0] - 1)
        return values[idx]

    def optional(name: str, hold: bool, build) -> np.ndarray | None:
        top = topics.get(name)
        if top is None:
            return None
        try:
            values = build(top)
        except FlightLogError as exc:
            skipped[name] = str(exc).split(": ", 1)[-1]
            return None
        keep = _finite_rows(values)
        if not np.any(keep):
            skipped[name] = "no finite samples"
            return None
        sub = _Topic(top.name, top.t[keep], {})
        if not covers(sub, hold):
            skipped[name] = f"covers {sub.t[0]:.3f}..{sub.t[-1]:.3f} s, not the time base {t[0]:.3f}..{t[-1]:.3f} s"
            return None
        vals = values[keep]
        return held(sub, vals) if hold else interpolate(sub.t, vals, t)

    r = optional("vehicle_acceleration", False, lambda tp: tp.vector(path, "xyz[{}]"))
    if r is not None:
        extras["specific_force"] = px4_to_quadfl(r)
    top = topics.get("actuator_motors")
    if top is not None:
        ctl = np.stack([top.field(path, f"control[{i}]") for i in range(MAX_MOTORS) if f"control[{i}]" in top.data], -1)
        used = [i for i in range(ctl.shape[1]) if np.any(np.isfinite(ctl[:, i]))]
        count = ulog.initial_parameters.get("CA_ROTOR_COUNT")
        if isinstance(count, int | float) and 1 <= int(count) <= ctl.shape[1]:
            used = list(range(int(count)))
        if used:
            r = optional("actuator_motors", True, lambda tp: ctl[:, used])
            if r is not None:
                extras["motor_commands"] = r
    r = optional("vehicle_thrust_setpoint", True, lambda tp: tp.vector(path, "xyz[{}]"))
    if r is not None:
        extras["thrust_setpoint"] = px4_to_quadfl(r)[:, 2]
    r = optional("vehicle_torque_setpoint", True, lambda tp: tp.vector(path, "xyz[{}]"))
    if r is not None:
        extras["torque_setpoint"] = px4_to_quadfl(r)
    r = optional(
        "vehicle_rates_setpoint",
        True,
        lambda tp: np.stack([tp.field(path, k) for k in ("roll", "pitch", "yaw")], -1),
    )
    if r is not None:
        extras["rate_setpoint"] = px4_to_quadfl(r)
    r = optional("vehicle_attitude_setpoint", True, lambda tp: tp.vector(path, "q_d[{}]", 4))
    if r is not None and np.all(np.linalg.norm(r, axis=1) > 0.5):
        extras["attitude_setpoint"] = px4_to_quadfl(quaternion_wxyz=r)
    ref_position = ref_yaw = None
    r = optional("trajectory_setpoint", True, lambda tp: tp.vector(path, "position[{}]"))
    if r is not None:
        ref_position = px4_to_quadfl(r)
        ry = optional("trajectory_setpoint", True, lambda tp: tp.field(path, "yaw")[:, None])
        if ry is not None:
            ref_yaw = np.unwrap(-ry[:, 0])  # NED yaw about z down -> about z up
        rv = optional("trajectory_setpoint", True, lambda tp: tp.vector(path, "velocity[{}]"))
        if rv is not None:
            extras["ref_velocity"] = px4_to_quadfl(rv)

    def rate(tp: _Topic) -> float:
        return float((tp.t.shape[0] - 1) / (tp.t[-1] - tp.t[0])) if tp.t.shape[0] > 1 and tp.t[-1] > tp.t[0] else 0.0

    params = {k: v for k, v in ulog.initial_parameters.items() if isinstance(v, int | float) and math.isfinite(v)}
    info = {
        k: v
        for k, v in ulog.msg_info_dict.items()
        if isinstance(v, str | int | float) and k.startswith(("ver_", "sys_"))
    }
    flight = {
        "source": str(path),
        "sha256": _sha256(path),
        "bytes": size,
        "format": "ulog",
        "map": None,
        "time_base": base_name,
        "topics": {n: {"samples": int(tp.t.shape[0]), "rate_hz": rate(tp)} for n, tp in sorted(topics.items())},
        "skipped": skipped,
        "estimator": estimator,
        "frames": {
            "source": "PX4: world NED, body FRD",
            "conversion": "F = Rx(pi) = diag(1, -1, -1) on world and body vectors; q -> F q F^T",
            "world": "x north, y west, z up",
            "body": "x forward, y left, z up (FLU)",
        },
        "resampling": "positions, velocities, rates, accelerations: linear; quaternions: slerp; setpoints and "
        "motor commands: held (zero-order)",
        "motor_order": "PX4 actuator_motors channels 0..k-1 (CA_ROTOR<i>_PX/PY in parameters give their positions)",
        "parameters": params,
        "info": info,
    }
    return _assemble(path, t, position, velocity, quaternion, body_rate, ref_position, ref_yaw, extras, flight)


# ---------------------------------------------------------------------------------------------------
# CSV with a column map
# ---------------------------------------------------------------------------------------------------

_SIGNALS: dict[str, int] = {
    "t": 1,
    "position": 3,
    "velocity": 3,
    "quaternion": 4,
    "rotation_matrix": 9,
    "body_rate": 3,
    "ref_position": 3,
    "ref_yaw": 1,
    **{k: (MAX_MOTORS if s == "k" else int(np.prod(s))) for k, (s, _) in FLIGHT_ARRAYS.items()},  # type: ignore[arg-type]
}
"""Signals a map may name -> components (``"k"`` arrays: 1..MAX_MOTORS)."""
_REQUIRED = ("t", "position", "velocity", "body_rate")
_VARIABLE_SIGNALS = frozenset(k for k, (s, _) in FLIGHT_ARRAYS.items() if s == "k")
_MAP_KEYS = ("name", "description", "compression", "quaternion_order", "frames", "columns")
_FRAME_KEYS = ("world", "body", "body_rate", "residual_force")
_FRAME_VALUES = {
    "world": ("z-up", "ned"),
    "body": ("flu", "frd"),
    "body_rate": ("body", "world"),
    "residual_force": ("world", "body"),
}


@dataclass
class _Column:
    column: str
    value: str | None = None  # expression in x
    fn: Any = None


@dataclass
class ColumnMap:
    """A CSV column map: which column holds each signal, and the source's conventions.

    TOML layout (see docs/flights.md)::

        name = "neural-fly"
        compression = "auto"          # "gzip", "none" or "auto" (gzip magic)
        quaternion_order = "xyzw"     # or "wxyz"
        [frames]
        world = "z-up"                # or "ned"
        body = "flu"                  # or "frd"
        body_rate = "body"            # the frame of the rate column: "body" or "world"
        residual_force = "world"      # or "body"
        [columns]
        t = "t"                       # a column name, or a table {column = "...", value = "x / 1e6"}
        position = "p"
        ...

    A cell holds a number or a JSON list of numbers (a nested list, such as a 3x3 matrix, is
    flattened row by row); ``value`` is an expression in ``x`` (the cell's value, per component) in
    the reference expression language.
    """

    name: str
    source: str
    compression: str = "auto"
    quaternion_order: str = "wxyz"
    frames: dict[str, str] = field(default_factory=dict)
    columns: dict[str, _Column] = field(default_factory=dict)

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "source": self.source,
            "compression": self.compression,
            "quaternion_order": self.quaternion_order,
            "frames": dict(self.frames),
            "columns": {
                k: ({"column": c.column, "value": c.value} if c.value else c.column) for k, c in self.columns.items()
            },
        }


def _value_function(text: str, where: str):
    """The numpy function of a map's value expression in ``x`` (the reference expression language,
    with ``x`` in place of its ``t``)."""
    import tokenize

    import sympy as sp

    from quadfl.errors import ReferenceError_
    from quadfl.trajectory import expr as ex

    if not isinstance(text, str):
        raise FlightLogError(f"{where}: expected an expression string in x, got {type(text).__name__}")
    if len(text) > ex.MAX_LENGTH:
        raise FlightLogError(f"{where}: expression too long ({len(text)} characters; the limit is {ex.MAX_LENGTH})")
    try:
        toks = list(tokenize.generate_tokens(io.StringIO(text).readline))
    except (tokenize.TokenError, SyntaxError, IndentationError) as exc:
        raise FlightLogError(f"{where}: cannot parse {text[:60]!r} ({type(exc).__name__})") from None
    names = {tok.string for tok in toks if tok.type == tokenize.NAME}
    if "t" in names:
        raise FlightLogError(f"{where}: the variable of a map's expression is x (the cell's value), not t")
    swapped = re.sub(r"\bx\b", "t", text)
    try:
        e = ex.parse(swapped, where)
    except ReferenceError_ as exc:
        raise FlightLogError(str(exc).replace("only t and", "only x and")) from None
    fn = sp.lambdify(ex.T, e, modules="numpy")
    return fn


def _map_error(source: str, msg: str) -> FlightLogError:
    return FlightLogError(f"column map {source}: {msg}")


def _parse_map(data: dict[str, Any], source: str) -> ColumnMap:
    from quadfl.errors import did_you_mean

    if not isinstance(data, dict):
        raise _map_error(source, "is not a table")
    for key in data:
        if key not in _MAP_KEYS:
            raise _map_error(source, f"unknown key {key!r} ({did_you_mean(key, _MAP_KEYS, 'keys')})")
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise _map_error(source, "'name' must be a string")
    comp = data.get("compression", "auto")
    if comp not in ("auto", "gzip", "none"):
        raise _map_error(source, f"'compression' must be 'auto', 'gzip' or 'none', got {str(comp)[:40]!r}")
    order = data.get("quaternion_order", "wxyz")
    if order not in ("wxyz", "xyzw"):
        raise _map_error(source, f"'quaternion_order' must be 'wxyz' or 'xyzw', got {str(order)[:40]!r}")
    frames_in = data.get("frames", {})
    if not isinstance(frames_in, dict):
        raise _map_error(source, "'frames' must be a table")
    frames = {"world": "z-up", "body": "flu", "body_rate": "body", "residual_force": "world"}
    for key, value in frames_in.items():
        if key not in _FRAME_KEYS:
            raise _map_error(source, f"unknown key 'frames.{key}' ({did_you_mean(key, _FRAME_KEYS, 'keys')})")
        if value not in _FRAME_VALUES[key]:
            raise _map_error(
                source, f"'frames.{key}' must be one of {', '.join(_FRAME_VALUES[key])}, got {str(value)[:40]!r}"
            )
        frames[key] = value
    cols_in = data.get("columns")
    if not isinstance(cols_in, dict) or not cols_in:
        raise _map_error(source, "needs a [columns] table naming the column of each signal")
    columns: dict[str, _Column] = {}
    for sig, spec in cols_in.items():
        if sig not in _SIGNALS:
            raise _map_error(source, f"unknown signal 'columns.{sig}' ({did_you_mean(sig, _SIGNALS, 'signals')})")
        if isinstance(spec, str):
            col = _Column(spec)
        elif isinstance(spec, dict):
            extra = set(spec) - {"column", "value"}
            if extra:
                raise _map_error(source, f"unknown key 'columns.{sig}.{sorted(extra)[0]}' (valid: column, value)")
            if not isinstance(spec.get("column"), str):
                raise _map_error(source, f"'columns.{sig}.column' must be a column name (a string)")
            col = _Column(spec["column"], spec.get("value"))
            if col.value is not None:
                col.fn = _value_function(col.value, f"column map {source}: 'columns.{sig}.value'")
        else:
            raise _map_error(source, f"'columns.{sig}' must be a column name or a table, got {type(spec).__name__}")
        if not col.column or len(col.column) > 200:
            raise _map_error(source, f"'columns.{sig}' must name a column (1..200 characters)")
        columns[sig] = col
    for sig in _REQUIRED:
        if sig not in columns:
            raise _map_error(source, f"'columns.{sig}' is missing (a map must give {', '.join(_REQUIRED)})")
    if "quaternion" not in columns and "rotation_matrix" not in columns:
        raise _map_error(source, "'columns.quaternion' (or 'columns.rotation_matrix') is missing")
    return ColumnMap(name, source, comp, order, frames, columns)


def load_map(spec: str | Path) -> ColumnMap:
    """A built-in map by name (:data:`BUILTIN_MAPS`) or a TOML file; one line on any error."""
    from quadfl.errors import ScenarioError
    from quadfl.scenario.format import loads_toml, read_toml

    text_spec = str(spec)
    if text_spec in BUILTIN_MAPS:
        text = resources.files("quadfl.flight.maps").joinpath(f"{text_spec}.toml").read_text(encoding="utf-8")
        try:
            data = loads_toml(text, text_spec, what="column map")
        except ScenarioError as exc:  # pragma: no cover - the shipped maps parse
            raise FlightLogError(str(exc)) from None
        return _parse_map(data, text_spec)
    path = Path(text_spec)
    if not path.is_file():
        raise FlightLogError(
            f"column map {text_spec!r} is neither a file nor a built-in map ({', '.join(BUILTIN_MAPS)})"
        )
    try:
        if path.stat().st_size > MAX_MAP_CHARS * 4:
            raise FlightLogError(f"column map {text_spec!r} is larger than {MAX_MAP_CHARS} characters")
        data = read_toml(path, what="column map")
    except ScenarioError as exc:
        raise FlightLogError(str(exc)) from None
    return _parse_map(data, repr(text_spec))


def _open_text(path: Path, compression: str):
    with open(path, "rb") as fh:
        magic = fh.read(2)
    gz = compression == "gzip" or (compression == "auto" and magic == b"\x1f\x8b")
    if gz:
        return gzip.open(path, "rt", encoding="utf-8", newline=""), True
    return open(path, encoding="utf-8", newline=""), False


def _cell_values(path: Path, text: str, row: int, column: str) -> list[float]:
    """A cell's numbers: a number, or a JSON list (nested lists flattened row by row)."""
    s = text.strip()
    if not s:
        raise _err(path, f"row {row}, column {column!r}: empty cell")
    if s[0] == "[":
        if len(s) > 10_000:
            raise _err(path, f"row {row}, column {column!r}: cell longer than 10000 characters")
        try:
            v = json.loads(s)
        except (ValueError, RecursionError):
            raise _err(path, f"row {row}, column {column!r}: {s[:40]!r} is not a JSON list of numbers") from None
        out: list[float] = []

        def flat(x, depth: int) -> None:
            if depth > 3:
                raise _err(path, f"row {row}, column {column!r}: list nested more than 3 deep")
            if isinstance(x, list):
                for y in x:
                    flat(y, depth + 1)
            elif isinstance(x, int | float) and not isinstance(x, bool):
                out.append(float(x))
            else:
                raise _err(path, f"row {row}, column {column!r}: {str(x)[:30]!r} is not a number")

        flat(v, 0)
        return out
    try:
        return [float(s)]
    except ValueError:
        raise _err(path, f"row {row}, column {column!r}: {s[:40]!r} is not a number") from None


def read_csv(path: str | Path, map: str | Path | ColumnMap = "neural-fly") -> FlightLog:
    """A CSV flight (optionally gzip) as a :class:`FlightLog`, its columns named by ``map``.

    The rows' times set the time base (``t`` must increase strictly); rows with a non-finite value
    in a required signal are an error (one line naming the row and the column). Frames are converted
    by the map's ``frames``: a ``ned`` world / ``frd`` body through
    :func:`~quadfl.flight.frames.px4_to_quadfl`, a ``world`` body-rate column rotated into the body.
    """
    from scipy.spatial.transform import Rotation

    path = Path(path)
    cmap = map if isinstance(map, ColumnMap) else load_map(map)
    if not path.is_file():
        raise _err(path, "no such flight log")
    size = _check_memory(path, CSV_MEMORY_FACTOR, "CSV")
    opened, gz = _open_text(path, cmap.compression)
    values: dict[str, list[list[float]]] = {sig: [] for sig in cmap.columns}
    try:
        with opened as fh:
            reader = csv.reader(fh)
            try:
                header = next(reader)
            except StopIteration:
                raise _err(path, "empty file (no header line)") from None
            index = {name.strip(): i for i, name in enumerate(header)}
            where = {}
            for sig, col in cmap.columns.items():
                if col.column not in index:
                    raise _err(path, f"column {col.column!r} (signal {sig!r}) is not in the header")
                where[sig] = index[col.column]
            widths: dict[str, int] = {}
            avail = _available_bytes()
            budget = None if avail is None else avail // 2
            for rownum, row in enumerate(reader, start=2):
                if not row:
                    continue
                if rownum > MAX_FLIGHT_ROWS + 1:
                    raise _err(path, f"more than {MAX_FLIGHT_ROWS} rows")
                # a compressed file can expand without bound: the parsed rows (about 40 B a value in
                # Python lists, then 8 B in arrays) are checked against half the memory as they grow
                if budget is not None and rownum % 4096 == 0 and rownum * sum(widths.values()) * 48 > budget:
                    raise _err(path, f"its rows would take more than half the memory available by row {rownum}")
                for sig, i in where.items():
                    col_name = cmap.columns[sig].column
                    if i >= len(row):
                        raise _err(path, f"row {rownum} has no column {col_name!r} (it has {len(row)} cells)")
                    vals = _cell_values(path, row[i], rownum, col_name)
                    want = _SIGNALS[sig]
                    n_have = widths.setdefault(sig, len(vals))
                    if len(vals) != n_have or (sig not in _VARIABLE_SIGNALS and len(vals) != want) or len(vals) > want:
                        expect = f"1..{want}" if sig in _VARIABLE_SIGNALS else str(want)
                        raise _err(
                            path,
                            f"row {rownum}, column {col_name!r} ({sig}): {len(vals)} values, expected {expect}",
                        )
                    values[sig].append(vals)
    except FlightLogError:
        raise
    except (UnicodeDecodeError, csv.Error, EOFError, OSError, gzip.BadGzipFile) as exc:
        what = "gzip stream" if gz else "CSV"
        msg = str(exc).split("\n")[0][:80]
        if isinstance(exc, EOFError):
            msg = "ends early (truncated)"
        raise _err(path, f"cannot read the {what}: {type(exc).__name__}: {msg}") from None
    except (MemoryError, ValueError) as exc:
        raise _err(path, f"cannot read the CSV ({type(exc).__name__})") from None

    arrays: dict[str, np.ndarray] = {}
    for sig, rows in values.items():
        a = np.asarray(rows, dtype=float)
        fn = cmap.columns[sig].fn
        if fn is not None:
            with np.errstate(all="ignore"):
                a = np.asarray(fn(a), dtype=float) * np.ones_like(a)
        if a.ndim == 2 and a.shape[1] == 1 and _SIGNALS[sig] == 1:
            a = a[:, 0]
        arrays[sig] = a
    t = arrays["t"]
    if t.shape[0] < 2:
        raise _err(path, f"{t.shape[0]} data row(s); a flight needs at least 2")
    for sig, a in arrays.items():
        bad = ~np.all(np.isfinite(a.reshape(a.shape[0], -1)), axis=1)
        if np.any(bad):
            k = int(np.argmax(bad))
            raise _err(path, f"row {k + 2}, column {cmap.columns[sig].column!r} ({sig}): not a finite number")
    dt = np.diff(t)
    if not np.all(dt > 0):
        k = int(np.argmax(~(dt > 0)))
        raise _err(path, f"row {k + 3}, column {cmap.columns['t'].column!r}: time does not increase")

    fr = cmap.frames
    world_conv = (lambda v: px4_to_quadfl(v)) if fr["world"] == "ned" else (lambda v: v)
    body_conv = (lambda v: px4_to_quadfl(v)) if fr["body"] == "frd" else (lambda v: v)
    if "quaternion" in arrays:
        q = arrays["quaternion"]
        if cmap.quaternion_order == "xyzw":
            q = q[:, [3, 0, 1, 2]]
        norm = np.linalg.norm(q, axis=1)
        if np.any(np.abs(norm - 1) > 1e-2):
            k = int(np.argmax(np.abs(norm - 1) > 1e-2))
            raise _err(path, f"row {k + 2}, column {cmap.columns['quaternion'].column!r}: |q| = {norm[k]:.4g}, not 1")
        q = q / norm[:, None]
    else:
        m = arrays["rotation_matrix"].reshape(-1, 3, 3)
        err = np.abs(np.einsum("nij,nkj->nik", m, m) - np.eye(3)).max(axis=(1, 2))
        if np.any(err > 1e-2) or np.any(np.linalg.det(m) < 0):
            k = int(np.argmax((err > 1e-2) | (np.linalg.det(m) < 0)))
            raise _err(path, f"row {k + 2}, column {cmap.columns['rotation_matrix'].column!r}: not a rotation matrix")
        q = Rotation.from_matrix(m).as_quat(scalar_first=True)
    if fr["world"] == "ned" or fr["body"] == "frd":
        if fr["world"] != "ned" or fr["body"] != "frd":
            raise _map_error(cmap.source, "'frames': world 'ned' goes with body 'frd' (and 'z-up' with 'flu')")
        q = px4_to_quadfl(quaternion_wxyz=q)
    q = canonical_quaternion(q)
    omega = arrays["body_rate"]
    if fr["body_rate"] == "world":
        omega = Rotation.from_quat(q, scalar_first=True).inv().apply(world_conv(omega))
    else:
        omega = body_conv(omega)
    extras: dict[str, np.ndarray] = {}
    world_vectors = ("acceleration", "ref_velocity")
    body_vectors = ("specific_force", "torque_setpoint", "rate_setpoint")
    for sig, a in arrays.items():
        if sig not in FLIGHT_ARRAYS:
            continue
        if sig in world_vectors:
            a = world_conv(a)
        elif sig in body_vectors:
            a = body_conv(a)
        elif sig == "residual_force":
            a = (
                world_conv(a)
                if fr["residual_force"] == "world"
                else Rotation.from_quat(q, scalar_first=True).apply(body_conv(a))
            )
        elif sig == "attitude_setpoint":
            qs = a[:, [3, 0, 1, 2]] if cmap.quaternion_order == "xyzw" else a
            qs = qs / np.maximum(np.linalg.norm(qs, axis=1, keepdims=True), 1e-12)
            a = px4_to_quadfl(quaternion_wxyz=qs) if fr["world"] == "ned" else canonical_quaternion(qs)
        extras[sig] = a
    ref_position = world_conv(arrays["ref_position"]) if "ref_position" in arrays else None
    ref_yaw = arrays.get("ref_yaw")
    if ref_yaw is not None and fr["world"] == "ned":
        ref_yaw = -ref_yaw
    flight = {
        "source": str(path),
        "sha256": _sha256(path),
        "bytes": size,
        "format": "csv" + ("+gzip" if gz else ""),
        "map": cmap.describe(),
        "time_base": f"the rows (column {cmap.columns['t'].column!r})",
        "topics": {sig: {"column": cmap.columns[sig].column} for sig in arrays},
        "frames": {
            "source": f"world {fr['world']}, body {fr['body']}, body rate column in the {fr['body_rate']} frame, "
            f"residual force in the {fr['residual_force']} frame, quaternion {cmap.quaternion_order}",
            "world": "z up" + (" (x north, y west)" if fr["world"] == "ned" else ""),
            "body": "x forward, y left, z up (FLU)",
        },
        "resampling": "none (the rows are the time base)",
    }
    return _assemble(
        path,
        t,
        world_conv(arrays["position"]),
        world_conv(arrays["velocity"]),
        q,
        omega,
        ref_position,
        ref_yaw,
        extras,
        flight,
    )


# ---------------------------------------------------------------------------------------------------
# the entry point
# ---------------------------------------------------------------------------------------------------


def _guess_format(path: Path) -> str:
    try:
        with open(path, "rb") as fh:
            head = fh.read(7)
    except OSError as exc:
        raise _err(path, f"cannot read the flight log: {exc.strerror or exc}") from None
    if head == ULOG_MAGIC:
        return "ulog"
    name = path.name.lower()
    if name.endswith((".csv", ".csv.gz", ".txt", ".txt.gz")) or head[:2] == b"\x1f\x8b":
        return "csv"
    if name.endswith(".ulg"):
        return "ulog"
    raise _err(path, "unknown flight log format (give --format ulog or --format csv)")


def read_flight(
    path: str | Path, format: str | None = None, map: str | Path | ColumnMap | None = None, time_base: str | None = None
) -> FlightLog:
    """Read a recorded flight: ``format`` ``"ulog"`` or ``"csv"`` (default: from the file's header
    and name); ``map`` the CSV's column map (a built-in name such as ``"neural-fly"``, a TOML path,
    or a :class:`ColumnMap`; default ``"neural-fly"``); ``time_base`` a ULog topic (default
    :data:`ULOG_DEFAULT_BASE`). Returns a :class:`~quadfl.flight.log.FlightLog` in quadfl's frames;
    raises :class:`~quadfl.flight.log.FlightLogError` (one line) on any bad input."""
    path = Path(path)
    if not path.exists():
        raise _err(path, "no such flight log")
    if not path.is_file():
        raise _err(path, "not a file")
    fmt = format or _guess_format(path)
    if fmt == "ulog":
        if map is not None:
            raise _err(path, "a column map applies to CSV logs, not to a ULog")
        return read_ulog(path, time_base=time_base)
    if fmt == "csv":
        if time_base is not None:
            raise _err(path, "a time base topic applies to ULog files; a CSV's rows are its time base")
        return read_csv(path, map if map is not None else "neural-fly")
    raise _err(path, f"format {str(fmt)[:40]!r} is not 'ulog' or 'csv'")
