"""Where the engine's compiled kernels come from: built once, loaded in a millisecond.

:func:`load` returns the entry points of :mod:`quadfl.sim.engine.kernels` (:data:`~quadfl.sim.engine.kernels.ENTRY_POINTS`),
from the kernel modules by role that it gathers (:data:`~quadfl.sim.engine.kernels.KERNEL_MODULES`):

1. an extension module compiled ahead of time from the kernels by ``numba.pycc`` (the same numba
   compiler, fastmath off), kept in the package's ``__pycache__`` under a name that hashes the
   kernels' source and the numba and Python versions (or in ``~/.cache/quadfl`` where the package
   folder is read-only). Importing it needs neither numba nor a JIT warm-up (numba's own start-up
   costs about 0.8 s per process, the module about 1 ms);
2. if it cannot be built (no C compiler, a read-only install): the numba JIT dispatchers
   (``cache=True``: compiled once, then loaded from numba's cache);
3. under ``NUMBA_DISABLE_JIT=1``: the kernels as plain Python (for tests and debugging).

The first run builds the module (about 40 s on 2 cores, a message on stderr says so); concurrent first runs
each build into a private folder and move the result into place atomically.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import os
import sys
import sysconfig
import tempfile
import threading
from pathlib import Path
from types import SimpleNamespace

from quadfl.sim.engine import kernels as K

__all__ = ["load", "module_path"]

_LOADED: SimpleNamespace | None = None
_LOCK = threading.Lock()  # threads that load at once (sweep chunks, compare's batches) build once

BUILD_FLAGS = f"nrt={K.NJIT_OPTIONS['_nrt']}"
"""How the module is built (part of its name's hash): with or without numba's reference-counted
runtime, as :data:`quadfl.sim.engine.kernels.NJIT_OPTIONS` says (without: the kernels allocate nothing, and
each array view they take would otherwise cost an atomic increment and decrement of its parent's
count, measured at 38 % of a batch step's kernel time)."""


def _tag() -> str:
    """Hash of what the built module depends on: the source of every kernel module
    (:data:`quadfl.sim.engine.kernels.KERNEL_MODULES` and the facade), numba and Python."""
    try:
        from importlib.metadata import version

        numba_version = version("numba")
    except Exception:  # pragma: no cover - numba metadata missing
        numba_version = "?"
    h = hashlib.sha256(K.source_digest().encode())  # every module the kernels are built from
    h.update(f"{numba_version} {sys.version} {sys.platform} {BUILD_FLAGS}".encode())
    return h.hexdigest()[:16]


def module_path(folder: Path | None = None) -> Path:
    """Path of the ahead-of-time module for the current kernels (default folder: the package's __pycache__)."""
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    folder = Path(K.__file__).parent / "__pycache__" if folder is None else folder
    return folder / f"quadfl_kernels_{_tag()}{suffix}"


def _candidates() -> list[Path]:
    """Where the module may live: the package's __pycache__, else a per-user cache (read-only installs)."""
    from quadfl.paths import cache_folders

    return [module_path(folder) for folder in cache_folders(Path(K.__file__).parent)]


def _import(path: Path):
    name = path.name.split(".")[0]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"{path}: not an extension module")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _build(path: Path) -> None:
    """Compile the entry points with numba.pycc into ``path`` (atomically)."""
    import warnings

    K.jit()
    print(
        "quadfl: compiling the simulation kernels (once per install, under a minute) ...", file=sys.stderr, flush=True
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from numba.pycc import CC

        name = path.name.split(".")[0]
        cc = CC(name)
        cc.verbose = False
        cc.use_nrt = K.NJIT_OPTIONS["_nrt"]  # as the JIT dispatchers (BUILD_FLAGS)
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=path.parent) as tmp:
            cc.output_dir = tmp
            cc.output_file = path.name
            for entry, sig in K.ENTRY_POINTS.items():
                cc.export(entry, sig)(getattr(K, entry).py_func)
            cc.compile()
            os.replace(Path(tmp) / path.name, path)


def load() -> SimpleNamespace:
    """The entry points (see the module docstring); cached per process."""
    if _LOADED is not None:
        return _LOADED
    with _LOCK:
        return _load()


def _load() -> SimpleNamespace:
    global _LOADED
    if _LOADED is not None:
        return _LOADED
    funcs = None
    if os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0"):
        funcs = {name: getattr(K, name) for name in K.ENTRY_POINTS}
    elif os.environ.get("QUADFL_KERNELS", "") != "jit" and sysconfig.get_config_var("EXT_SUFFIX"):
        found = [p for p in _candidates() if p.exists()]
        errors = []
        for path in found or _candidates():
            try:
                if not path.exists():
                    _build(path)
                mod = _import(path)
                funcs = {name: getattr(mod, name) for name in K.ENTRY_POINTS}
                break
            except Exception as exc:  # no compiler, read-only folder: next place, else the JIT dispatchers
                errors.append(f"{path.parent}: {type(exc).__name__}: {exc}")
        if funcs is None:
            print(
                f"quadfl: ahead-of-time kernels unavailable ({'; '.join(errors)}); using numba's JIT", file=sys.stderr
            )
    if funcs is None:
        K.jit()
        funcs = {name: getattr(K, name) for name in K.ENTRY_POINTS}
    _LOADED = SimpleNamespace(**funcs)
    return _LOADED
