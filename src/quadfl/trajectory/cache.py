"""Derived references kept across processes: a reference that has not changed since the last run is
sampled without sympy.

:class:`~quadfl.trajectory.reference.Trajectory` differentiates its expressions with sympy and compiles
the derivatives into numpy functions (``sympy.lambdify``); importing sympy alone costs about 0.15 s per
process. The generated source of those functions is stored here, one JSON file per reference, keyed by

* the four expression texts,
* the quadfl version, the sympy version (its ``release.py``, read without importing sympy) and a hash
  of the code that derives and prints them (:mod:`quadfl.trajectory.expr`, :mod:`quadfl.trajectory.reference`),

in the folders of :func:`quadfl.paths.cache_folders` (the package's ``__pycache__``, else
``~/.cache/quadfl``, as the compiled kernels), under ``references/``.

A stored function is the very source lambdify generated, compiled again: a hit samples bit for bit
what a fresh derivation samples. It is never run blindly. Before it is stored and again when it is
read, its syntax tree must be one function of ``t`` made only of assignments to local names and one
returned list, built from numeric literals, ``t``, those locals, ``+ - * / **``, unary minus and calls
of :data:`FUNCTIONS` (the numpy twins of the expression language's functions, :mod:`quadfl.trajectory.expr`)
with one argument; constant powers are bounded. It runs with no builtins, in a namespace of those
numpy functions and ``pi`` and ``e``. A file that is unreadable, foreign (another key), corrupt or
outside that whitelist is ignored (the reference is derived afresh and the file replaced).
"""

from __future__ import annotations

import ast
import functools
import hashlib
import json
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

__all__ = ["FORMAT", "FUNCTIONS", "CONSTANTS", "FOLDERS", "MAX_ENTRIES", "load", "store", "validate", "entry_path"]

FORMAT = "quadfl-reference-1"
"""Format tag of a stored entry."""
FUNCTIONS = (
    "sin",
    "cos",
    "tan",
    "exp",
    "log",
    "sqrt",
    "sinh",
    "cosh",
    "tanh",
    "arcsin",
    "arccos",
    "arctan",
)
"""The numpy functions a stored function may call: lambdify's names of :data:`quadfl.trajectory.expr.FUNCTIONS`."""
CONSTANTS = ("pi", "e")
"""The numpy constants a stored function may name."""
FOLDERS: list[Path] | None = None
"""Where entries are read and written; None: :func:`quadfl.paths.cache_folders` of this package (tests
point it at a temporary folder)."""
MAX_ENTRIES = 512
"""Entries kept per folder; past it the older half (by modification time) is removed when storing."""
MAX_BYTES = 16 * 2**20
"""Largest entry file read [bytes] (a derivative has at most 20 000 nodes, so a real entry is far smaller)."""
MAX_CONSTANT_EXPONENT = 10_000
"""Largest magnitude of a power's exponent where base and exponent are both constants."""
MAX_INT_BITS = 16_384
"""Largest integer literal [bits] (the expression language bounds exact numbers to 4096 bits)."""
_SUBFOLDER = "references"
_FUNCTION_NAME = "_lambdifygenerated"


def _folders() -> list[Path]:
    if FOLDERS is not None:
        return list(FOLDERS)
    from quadfl.paths import cache_folders

    return cache_folders(Path(__file__).parent)


@functools.cache
def _code_tag() -> str:
    """Hash of what a derivation depends on besides the texts: the deriving code, sympy and quadfl."""
    from quadfl import __version__

    here = Path(__file__).parent
    h = hashlib.sha256(f"{FORMAT} {__version__}".encode())
    for name in ("expr.py", "reference.py", "cache.py"):
        h.update((here / name).read_bytes())
    try:
        import importlib.util

        spec = importlib.util.find_spec("sympy")
        release = Path(spec.origin).parent / "release.py" if spec and spec.origin else None
        h.update(release.read_bytes() if release is not None else b"no sympy")
    except (OSError, ImportError, ValueError):
        h.update(b"sympy ?")
    return h.hexdigest()


def _key(texts: Mapping[str, str]) -> dict[str, Any]:
    return {"format": FORMAT, "code": _code_tag(), "expressions": {k: str(texts[k]) for k in sorted(texts)}}


def entry_path(texts: Mapping[str, str], folder: Path) -> Path:
    """The file of the entry for ``texts`` in the cache folder ``folder``."""
    digest = hashlib.sha256(json.dumps(_key(texts), sort_keys=True).encode()).hexdigest()[:32]
    return Path(folder) / _SUBFOLDER / f"{digest}.json"


# ---- the whitelist -------------------------------------------------------------------------------


class _Invalid(Exception):
    """A stored function outside the whitelist."""


_BINOPS = (ast.Add, ast.Sub, ast.Mult, ast.Div, ast.Pow)


def _constant(node: ast.expr) -> bool:
    """True if ``node`` names nothing (its value is computed from literals alone)."""
    return not any(isinstance(n, ast.Name) for n in ast.walk(node))


def _check_power(node: ast.BinOp) -> None:
    """A power of two constants is computed exactly by Python: a bounded literal exponent, no nesting."""
    if not (_constant(node.left) and _constant(node.right)):
        return
    if any(isinstance(n, ast.BinOp) and isinstance(n.op, ast.Pow) for n in ast.walk(node.left)):
        raise _Invalid("nested constant power")
    exponent = node.right
    while isinstance(exponent, ast.UnaryOp):
        exponent = exponent.operand
    if isinstance(exponent, ast.BinOp) and isinstance(exponent.op, ast.Div):  # (3/2)
        if not all(isinstance(side, ast.Constant) for side in (exponent.left, exponent.right)):
            raise _Invalid("constant exponent")
        return
    value = exponent.value if isinstance(exponent, ast.Constant) else None
    if not isinstance(value, int | float) or not abs(value) <= MAX_CONSTANT_EXPONENT:
        raise _Invalid("constant exponent")


def _check_expr(node: ast.expr, names: set[str]) -> None:
    """Raise :class:`_Invalid` unless ``node`` is built only of what the module docstring allows."""
    stack = [node]
    while stack:
        n = stack.pop()
        if isinstance(n, ast.Constant):
            v = n.value
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise _Invalid(f"literal {v!r}")
            if isinstance(v, int) and v.bit_length() > MAX_INT_BITS:
                raise _Invalid("integer literal too large")
        elif isinstance(n, ast.Name):
            if not isinstance(n.ctx, ast.Load) or n.id not in names:
                raise _Invalid(f"name {n.id!r}")
        elif isinstance(n, ast.BinOp):
            if not isinstance(n.op, _BINOPS):
                raise _Invalid(f"operator {type(n.op).__name__}")
            if isinstance(n.op, ast.Pow):
                _check_power(n)
            stack += [n.left, n.right]
        elif isinstance(n, ast.UnaryOp):
            if not isinstance(n.op, ast.USub | ast.UAdd):
                raise _Invalid(f"operator {type(n.op).__name__}")
            stack.append(n.operand)
        elif isinstance(n, ast.Call):
            if not (isinstance(n.func, ast.Name) and n.func.id in FUNCTIONS) or n.keywords or len(n.args) != 1:
                raise _Invalid("call")
            stack.append(n.args[0])
        else:
            raise _Invalid(type(n).__name__)


def validate(source: str, outputs: int) -> ast.Module:
    """The syntax tree of ``source`` if it is a stored reference function returning ``outputs`` values
    (see the module docstring); :class:`ValueError` otherwise."""
    try:
        tree = ast.parse(source, mode="exec")
        (fn,) = tree.body
        if not isinstance(fn, ast.FunctionDef) or fn.name != _FUNCTION_NAME or fn.decorator_list or fn.returns:
            raise _Invalid("not the function")
        a = fn.args
        if a.posonlyargs or a.vararg or a.kwonlyargs or a.kwarg or a.defaults or [x.arg for x in a.args] != ["t"]:
            raise _Invalid("arguments")
        if any(x.annotation for x in a.args):
            raise _Invalid("annotation")
        names = {"t", *CONSTANTS}
        *body, last = fn.body
        for stmt in body:
            if not (isinstance(stmt, ast.Assign) and len(stmt.targets) == 1 and isinstance(stmt.targets[0], ast.Name)):
                raise _Invalid("statement")
            target = stmt.targets[0].id
            if target in names or target in FUNCTIONS or target.startswith("__"):
                raise _Invalid(f"assignment to {target!r}")
            _check_expr(stmt.value, names)
            names.add(target)
        if not (isinstance(last, ast.Return) and isinstance(last.value, ast.List) and len(last.value.elts) == outputs):
            raise _Invalid("return")
        for elt in last.value.elts:
            _check_expr(elt, names)
    except (_Invalid, SyntaxError, ValueError, TypeError, RecursionError, MemoryError) as exc:
        raise ValueError(f"not a stored reference function ({type(exc).__name__}: {exc})") from None
    return tree


def _function(source: str, outputs: int):
    """The function of a validated ``source``, run with no builtins and numpy's functions only."""
    import numpy as np

    tree = validate(source, outputs)
    namespace: dict[str, Any] = {"__builtins__": {}}
    namespace.update({name: getattr(np, name) for name in FUNCTIONS + CONSTANTS})
    exec(compile(tree, f"<quadfl reference {_FUNCTION_NAME}>", "exec"), namespace)  # noqa: S102 - whitelisted
    return namespace[_FUNCTION_NAME]


# ---- load and store ------------------------------------------------------------------------------


def load(texts: Mapping[str, str], outputs: Mapping[str, int]):
    """The stored functions of the reference ``texts`` ({part: function}, one per key of ``outputs``,
    which gives each part's number of returned values), or None when no valid entry is stored."""
    key = _key(texts)
    for folder in _folders():
        path = entry_path(texts, folder)
        try:
            if path.stat().st_size > MAX_BYTES:
                continue
            entry = json.loads(path.read_text(encoding="utf-8"))
            if not isinstance(entry, dict) or entry.get("key") != key:
                continue
            sources = entry.get("sources")
            if not isinstance(sources, dict) or not all(isinstance(sources.get(p), str) for p in outputs):
                continue
            return {part: _function(sources[part], n) for part, n in outputs.items()}
        except (OSError, ValueError, UnicodeError, RecursionError, MemoryError, KeyError, TypeError):
            continue  # missing, unreadable, corrupt or foreign: derive afresh
    return None


def store(texts: Mapping[str, str], sources: Mapping[str, str], outputs: Mapping[str, int]) -> Path | None:
    """Keep the generated ``sources`` ({part: source}) of the reference ``texts`` in the first writable
    cache folder; returns the file, or None if none could be written or a source is outside the whitelist."""
    try:
        for part, n in outputs.items():
            validate(sources[part], n)
    except (KeyError, ValueError):
        return None
    text = json.dumps({"key": _key(texts), "sources": {p: sources[p] for p in outputs}}, sort_keys=True)
    for folder in _folders():
        path = entry_path(texts, folder)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            _prune(path.parent)
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".json")
            try:
                with os.fdopen(fd, "w", encoding="utf-8") as f:
                    f.write(text)
                os.replace(tmp, path)  # atomic: a concurrent reader sees the old file or the new one
            except BaseException:
                Path(tmp).unlink(missing_ok=True)
                raise
            return path
        except OSError:
            continue
    return None


def _prune(folder: Path) -> None:
    """Past :data:`MAX_ENTRIES` entries, remove the older half (another process may be pruning too)."""
    try:
        entries = [(p.stat().st_mtime, p) for p in folder.glob("*.json")]
        if len(entries) < MAX_ENTRIES:
            return
        for _, path in sorted(entries)[: len(entries) // 2]:
            path.unlink(missing_ok=True)
    except OSError:
        pass
