"""TOML files read from users (scenarios, campaigns, sweep specs, vehicle files, column maps, ...): their
size bounded before reading and their nesting before parsing, every failure one line.

:func:`read_toml` reads a file, :func:`loads_toml` parses a text; both raise
:class:`~quadfl.errors.ScenarioError` with the kind of file (``what``) and the file first. A base module:
it imports the standard library and :mod:`quadfl.errors` only (numpy where a text's nesting is measured),
so that every role (the vehicle model included) reads its files through it.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any

from quadfl.errors import ScenarioError

__all__ = ["MAX_TOML_BYTES", "MAX_TOML_DEPTH", "loads_toml", "read_toml"]

MAX_TOML_BYTES = 64 * 2**20
"""Largest TOML file read (64 MiB: a waypoint course of quadfl.trajectory.waypoints.MAX_WAYPOINTS rows takes about 6 MiB)."""
MAX_TOML_DEPTH = 64
"""Deepest nesting of arrays and inline tables in a TOML file (tomllib recurses once per level)."""

_TOML_SKIP = re.compile(r'"""[\s\S]*?"""|\'\'\'[\s\S]*?\'\'\'|"(?:[^"\\\n]|\\.)*"|\'[^\'\n]*\'|#[^\n]*')
"""Strings and comments of a TOML text: their brackets do not nest."""


def _toml_depth(text: str) -> int:
    """Deepest nesting of ``[`` / ``{`` outside strings and comments (a table header counts 1 or 2)."""
    import numpy as np

    stripped = _TOML_SKIP.sub("", text).encode("utf-8", "replace")
    arr = np.frombuffer(stripped, dtype=np.uint8)
    step = np.isin(arr, (ord("["), ord("{"))).astype(np.int64) - np.isin(arr, (ord("]"), ord("}")))
    return int(np.cumsum(step).max(initial=0))


def loads_toml(text: str, source: str, what: str = "scenario") -> dict[str, Any]:
    """Parse TOML ``text`` (from ``source``, for the message) with bounded size and nesting.

    Raises
    ------
    ScenarioError
        ``"{what}: {source} ..."``: larger than :data:`MAX_TOML_BYTES`, nested deeper than
        :data:`MAX_TOML_DEPTH`, or not valid TOML (tomllib's reason).
    """
    if len(text) > MAX_TOML_BYTES:
        raise ScenarioError(f"{what}: {source} has {len(text)} characters, more than the limit of {MAX_TOML_BYTES}")
    depth = _toml_depth(text)
    if depth > MAX_TOML_DEPTH:
        raise ScenarioError(
            f"{what}: {source} nests arrays or tables {depth} deep, more than the limit of {MAX_TOML_DEPTH}"
        )
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{what}: {source} is not valid TOML ({' '.join(str(exc).split())})") from None
    except RecursionError:
        raise ScenarioError(f"{what}: {source} nests too deeply to parse") from None


def read_toml(path: str | Path, what: str = "scenario") -> dict[str, Any]:
    """Read and parse the TOML file ``path``: its size bounded before reading, its nesting before parsing.

    Parameters
    ----------
    path : the file.
    what : the kind of file, the message's prefix (``"scenario"``, ``"sweep spec"``, ...).

    Raises
    ------
    ScenarioError
        One line: no such file, unreadable, too large, not UTF-8, too deep, or not valid TOML.
    """
    key = str(path)
    path = Path(path)
    try:
        size = path.stat().st_size
        if not path.is_file():
            raise ScenarioError(f"{what}: {key!r} is not a file")
        if size > MAX_TOML_BYTES:
            raise ScenarioError(f"{what}: {key!r} has {size} bytes, more than the limit of {MAX_TOML_BYTES}")
        with path.open("rb") as fh:
            raw = fh.read(MAX_TOML_BYTES + 1)
    except FileNotFoundError:
        raise ScenarioError(f"{what}: no such file {key!r}") from None
    except OSError as exc:
        raise ScenarioError(f"{what}: cannot read {key!r}: {exc.strerror}") from None
    if len(raw) > MAX_TOML_BYTES:
        raise ScenarioError(f"{what}: {key!r} has more than {MAX_TOML_BYTES} bytes")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{what}: {key!r} is not UTF-8 text (byte {exc.start})") from None
    return loads_toml(text, key, what)
