"""How the kernels become compiled code: the :func:`kernel` marker, numba's options, and :func:`jit`.

Every kernel module (:data:`quadfl.sim.engine.kernels.KERNEL_MODULES`) marks its kernels with
:func:`kernel`; they stay plain Python (``NUMBA_DISABLE_JIT=1``, and the source that ``numba.pycc``
compiles ahead of time) until :func:`jit` rebinds each one, in every module that holds it, to its numba
dispatcher. Kernels call each other through their modules' globals, so after :func:`jit` the compiled
kernels call the compiled ones, across modules.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

__all__ = ["NJIT_OPTIONS", "kernel", "jit", "kernels", "cache_dir_set"]

NJIT_OPTIONS: dict[str, Any] = {"cache": True, "_nrt": False}
"""numba options of every kernel: cached, fastmath off (numba's default), and no reference-counted
runtime: the kernels allocate no arrays, so the runtime would only count references of array views
(an atomic increment and decrement per view: 38 % of a batch step's kernel time was those)."""

_KERNELS: list[Callable[..., Any]] = []  # every marked kernel, as plain Python, in definition order
_DISPATCHERS: dict[int, Any] = {}  # id(plain kernel) -> its numba dispatcher, once jit() has run


def kernel(fn: F) -> F:
    """Mark ``fn`` as a kernel: plain Python until :func:`jit` compiles the kernels."""
    _KERNELS.append(fn)
    return fn


def kernels() -> list[str]:
    """Names of every marked kernel, in definition order."""
    return [fn.__name__ for fn in _KERNELS]


def jit(modules: Iterable[ModuleType], cache_dir: Path | None = None) -> None:
    """Rebind every kernel held by a global of ``modules`` to its numba dispatcher (:data:`NJIT_OPTIONS`).

    Dispatchers are made once per kernel (lazily compiled, on first call or by ``numba.pycc``), and
    every module that holds a kernel -- the one that defines it, those that import it, the
    :mod:`quadfl.sim.engine.kernels` facade -- gets the same dispatcher. numba is imported here, not at
    module import (it costs about 0.8 s at start-up), and not at all where
    :mod:`quadfl.sim.engine.cache` finds the ahead-of-time built module.

    ``cache_dir``: where numba caches the compiled kernels (``cache=True``), a folder named for the
    source of every kernel module. numba's cache checks only the file that defines a function, not
    those of the kernels it calls (and compiles into itself), which now live in other modules: a
    folder per source keeps an edited callee from leaving a stale caller in the cache. Where it
    cannot be written, numba falls back to its own places. None: numba's default.
    """
    if not _DISPATCHERS:
        from numba import njit

        with cache_dir_set(cache_dir):  # each dispatcher finds its cache folder here, at decoration
            for fn in _KERNELS:
                _DISPATCHERS[id(fn)] = njit(**NJIT_OPTIONS)(fn)
    plain = {id(fn) for fn in _KERNELS}
    for module in modules:
        namespace = vars(module)
        for name, value in list(namespace.items()):
            if id(value) in plain:
                namespace[name] = _DISPATCHERS[id(value)]


@contextmanager
def cache_dir_set(cache_dir: Path | None) -> Iterator[None]:
    """numba's cache folder set to ``cache_dir`` (inside the user's ``NUMBA_CACHE_DIR`` if they set
    one) while the functions decorated in the block find theirs (at decoration); None: numba's
    default. The engine's folder is named for the source of every kernel module
    (:func:`quadfl.sim.engine.kernels.cache_dir`), so a function compiled against the kernels there is
    recompiled when any of them changes, not only when its own file does."""
    from numba.core import config as numba_config

    config: Any = numba_config  # a module of settings read from the environment (untyped)
    previous = config.CACHE_DIR
    if cache_dir is not None:
        config.CACHE_DIR = str(Path(previous) / cache_dir.name if previous else cache_dir)
    try:
        yield
    finally:
        config.CACHE_DIR = previous
