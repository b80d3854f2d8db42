"""Flight sets: several recorded flights and what is known about each, as a TOML file.

    [[flight]]
    file = "neural-fly/custom_figure8_baseline_70p20sint.csv.gz"   # relative to this file
    map = "neural-fly"                  # or format = "ulog" | "csv" (the reader's; optional)
    wind = ["-(8.5 + 2.4*sin(t))", "0", "0"]   # m/s, world frame (z up); numbers or expressions in t
    name = "baseline 70p20sint"         # optional label (default: the file's name)
    motors = [1, 4, 2, 3]               # optional: the log's motor channel (1-based) of each of the
                                        # vehicle's rotors 1..4 (default: from the rotors' positions)

``wind`` is optional: without it the wind is unknown and fitted per flight where a fit needs it. Its
expressions use the reference language of scenario files (:mod:`quadfl.trajectory.expr`: t [s] since
the flight's first sample, pi, sin, cos, exp, ...), never evaluated as code. The same file serves
``quadfl identify`` and ``quadfl replay``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from quadfl.errors import QuadflError, ReferenceError_, ScenarioError, did_you_mean

__all__ = ["Wind", "FlightEntry", "load_flight_set", "flight_entries", "parse_wind", "FLIGHT_KEYS"]

FLIGHT_KEYS = ("file", "format", "map", "wind", "name", "motors")
"""The keys of a ``[[flight]]`` table."""

MAX_FLIGHTS = 1000
"""Most ``[[flight]]`` tables a flight set may hold."""


@dataclass(frozen=True)
class Wind:
    """A wind velocity in the world frame (z up) [m/s]: three numbers, or expressions in t [s].

    Attributes
    ----------
    texts : the three components as written (numbers as their text).
    constant : the constant vector where every component is a number, else None.
    """

    texts: tuple[str, str, str]
    constant: tuple[float, float, float] | None
    _fns: tuple[Any, ...] = ()

    def sample(self, t: np.ndarray) -> np.ndarray:
        """The wind at times t (n,) [s] as (n, 3) [m/s]."""
        t = np.asarray(t, float)
        if self.constant is not None:
            return np.broadcast_to(np.asarray(self.constant, float), t.shape + (3,)).copy()
        with np.errstate(all="ignore"):
            cols = [np.broadcast_to(np.asarray(fn(t), float), t.shape) for fn in self._fns]
        out = np.stack(cols, axis=-1)
        return out

    def mean_speed(self, t: np.ndarray) -> float:
        """The mean of |wind| over times t [m/s] (the table's wind speed)."""
        return float(np.mean(np.linalg.norm(self.sample(t), axis=-1)))


def parse_wind(value: Any, key: str) -> Wind:
    """A ``wind`` value: a list of 3 numbers or expression strings; one line naming ``key`` otherwise."""
    if not isinstance(value, list) or len(value) != 3:
        raise ScenarioError(f"{key}: expected a list of 3 numbers or expressions in t [m/s], got {_show(value)}")
    texts, numbers, fns = [], [], []
    for i, v in enumerate(value):
        where = f"{key}[{i}]"
        if isinstance(v, bool):
            raise ScenarioError(f"{where}: expected a number or an expression in t, got {v!r}")
        if isinstance(v, int | float):
            if not _finite(v) or abs(v) > 1e4:
                raise ScenarioError(f"{where}: expected a finite wind speed (|w| <= 1e4 m/s), got {_show(v)}")
            texts.append(repr(float(v)))
            numbers.append(float(v))
            fns.append(_const_fn(float(v)))
            continue
        if not isinstance(v, str):
            raise ScenarioError(f"{where}: expected a number or an expression in t, got {_show(v)}")
        from quadfl.trajectory.expr import T, parse

        try:
            expr = parse(v, where)
        except ReferenceError_ as exc:
            raise ScenarioError(str(exc)) from None
        import sympy as sp

        texts.append(v)
        if not expr.has(T):
            c = float(expr)
            if not math.isfinite(c):
                raise ScenarioError(f"{where}: {_show(v)} is not finite")
            numbers.append(c)
            fns.append(_const_fn(c))
        else:
            fns.append(sp.lambdify(T, expr, modules="numpy"))
    constant = tuple(numbers) if len(numbers) == 3 else None
    wind = Wind(texts=(texts[0], texts[1], texts[2]), constant=constant, _fns=tuple(fns))  # type: ignore[arg-type]
    probe = wind.sample(np.linspace(0.0, 3600.0, 7))
    if not np.all(np.isfinite(probe)):
        raise ScenarioError(f"{key}: the wind is not finite at every time (e.g. t in [0, 3600] s)")
    return wind


def _const_fn(c: float):
    return lambda t: np.full(np.shape(t), c)


def _finite(v: int | float) -> bool:
    try:
        return math.isfinite(v)
    except OverflowError:
        return False


def _show(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


@dataclass(frozen=True)
class FlightEntry:
    """One flight of a set.

    Attributes
    ----------
    file : the log file (made absolute relative to the set's folder).
    format : ``"ulog"``, ``"csv"`` or None (the reader decides from the file).
    map : a column map name or path (CSV), or None.
    wind : the recorded wind, or None (unknown).
    name : label.
    motors : the log's motor channel (0-based) of each of the vehicle's rotors, or None (from geometry).
    """

    file: Path
    format: str | None = None
    map: str | None = None
    wind: Wind | None = None
    name: str = ""
    motors: tuple[int, ...] | None = None

    @property
    def label(self) -> str:
        return self.name or self.file.name


def _entry(table: Any, i: int, base_dir: Path, source: str) -> FlightEntry:
    key = f"flight[{i}]"
    if not isinstance(table, dict):
        raise ScenarioError(f"{key}: expected a table with file (and format or map, wind) in {source}")
    unknown = sorted(set(table) - set(FLIGHT_KEYS))
    if unknown:
        raise ScenarioError(
            f"{key}.{unknown[0]}: unknown key in {source}; {did_you_mean(unknown[0], FLIGHT_KEYS, 'keys')}"
        )
    file = table.get("file")
    if not isinstance(file, str) or not file:
        raise ScenarioError(f"{key}.file: expected a path string, got {_show(file) if 'file' in table else 'nothing'}")
    path = Path(file) if Path(file).is_absolute() else base_dir / file
    if not path.is_file():
        raise ScenarioError(f"{key}.file: no such file {str(path)!r}")
    fmt = table.get("format")
    if fmt is not None and fmt not in ("ulog", "csv"):
        raise ScenarioError(f'{key}.format: expected "ulog" or "csv", got {_show(fmt)}')
    cmap = table.get("map")
    if cmap is not None:
        if not isinstance(cmap, str) or not cmap:
            raise ScenarioError(f"{key}.map: expected a map name or a TOML path, got {_show(cmap)}")
        if cmap.endswith(".toml") and not Path(cmap).is_absolute():
            cmap = str(base_dir / cmap)
    if fmt == "ulog" and cmap is not None:
        raise ScenarioError(f'{key}.map: a column map is for CSV logs, not format = "ulog"')
    wind = parse_wind(table["wind"], f"{key}.wind") if "wind" in table else None
    name = table.get("name", "")
    if not isinstance(name, str) or len(name) > 80 or not name.isprintable():
        raise ScenarioError(f"{key}.name: expected printable text of at most 80 characters, got {_show(name)}")
    motors = None
    if "motors" in table:
        m = table["motors"]
        if (
            not isinstance(m, list)
            or len(m) != 4
            or any(isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 12 for v in m)
            or len(set(m)) != 4
        ):
            raise ScenarioError(f"{key}.motors: expected 4 distinct motor channels 1..12, got {_show(m)}")
        motors = tuple(int(v) - 1 for v in m)
    return FlightEntry(file=path, format=fmt, map=cmap, wind=wind, name=name, motors=motors)


def load_flight_set(path: str | Path) -> list[FlightEntry]:
    """The ``[[flight]]`` tables of a flight-set TOML (one-line :class:`ScenarioError` naming the key)."""
    from quadfl.scenario.format import read_toml

    path = Path(path)
    data = read_toml(path, "flight set")
    unknown = sorted(set(data) - {"flight"})
    if unknown:
        raise ScenarioError(
            f"{unknown[0]}: unknown key in flight set {str(path)!r}; a flight set holds [[flight]] tables"
        )
    tables = data.get("flight")
    if not isinstance(tables, list) or not tables:
        raise ScenarioError(f"flight: flight set {str(path)!r} has no [[flight]] tables")
    if len(tables) > MAX_FLIGHTS:
        raise ScenarioError(f"flight: {len(tables)} flights in {str(path)!r}, more than the limit of {MAX_FLIGHTS}")
    base_dir = path.resolve().parent
    entries = [_entry(t, i, base_dir, str(path)) for i, t in enumerate(tables)]
    labels = [e.label for e in entries]
    for i, label in enumerate(labels):
        if label in labels[:i]:
            raise ScenarioError(f"flight[{i}].name: {label!r} names two flights; give each a distinct name")
    return entries


def flight_entries(paths: list[str], option: str = "FLIGHTS") -> list[FlightEntry]:
    """The flights of the command line: each argument a log file or a flight-set TOML (``.toml``)."""
    if not paths:
        raise QuadflError(f"{option}: give one or more flight logs or a flight-set TOML")
    out: list[FlightEntry] = []
    for p in paths:
        if p.endswith(".toml"):
            out.extend(load_flight_set(p))
            continue
        path = Path(p)
        if not path.is_file():
            raise QuadflError(f"{option}: no such file {p!r}")
        out.append(FlightEntry(file=path.resolve()))
    labels = [e.label for e in out]
    for i, label in enumerate(labels):
        if label in labels[:i]:
            raise QuadflError(f"{option}: {label!r} is given twice")
    return out
