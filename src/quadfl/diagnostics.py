"""Warnings from numpy, scipy and MuJoCo, captured so that they never precede quadfl's own line.

MuJoCo prints its warnings to stderr and appends them to ``MUJOCO_LOG.TXT`` in the working
directory; numpy and scipy print ``RuntimeWarning`` lines. Inside :func:`captured` all of them are
collected instead, in order, as plain one-line strings (:attr:`Captured.messages`); the command then
folds them into its one error line or prints them as ``quadfl: warning:`` lines of its own.
"""

from __future__ import annotations

import contextlib
import threading
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from types import ModuleType

__all__ = ["Captured", "captured", "one_line", "mujoco_warnings_routed"]


def one_line(text: object, limit: int = 300) -> str:
    """``text`` on one line (whitespace runs folded), cut to ``limit`` characters with an ellipsis."""
    s = " ".join(str(text).split())
    return s if len(s) <= limit else s[: limit - 1] + "\u2026"


@dataclass
class Captured:
    """Messages caught inside :func:`captured`, oldest first, each on one line, without repeats."""

    messages: list[str] = field(default_factory=list)

    def add(self, source: str, text: object) -> None:
        msg = f"{source}: {one_line(text)}"
        if msg not in self.messages:
            self.messages.append(msg)

    def summary(self, limit: int = 2) -> str:
        """The first ``limit`` messages joined by '; ' (and how many more), '' when none."""
        if not self.messages:
            return ""
        more = len(self.messages) - limit
        return "; ".join(self.messages[:limit]) + (f"; and {more} more" if more > 0 else "")


@contextlib.contextmanager
def captured(mujoco_too: bool = True) -> Iterator[Captured]:
    """Collect Python warnings (all categories) and, if ``mujoco_too``, MuJoCo's warnings.

    MuJoCo's handler is process-global: it is restored on exit, and its log file is switched off
    meanwhile (no ``MUJOCO_LOG.TXT`` in the user's folder).
    """
    cap = Captured()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        old_cb = old_cfg = None
        mj: ModuleType | None = None
        if mujoco_too:
            try:
                import mujoco

                mj = mujoco
            except ImportError:  # pragma: no cover - mujoco is a dependency
                mj = None
        if mj is not None:
            old_cb = mj.get_mju_user_warning()
            mj.set_mju_user_warning(lambda text: cap.add("MuJoCo", text))
            try:
                old_cfg = mj.MjLogConfig.get()
                cfg = mj.MjLogConfig.get()
                cfg.logto_file = False
                cfg.logto_console = False
                cfg.set()
            except Exception:  # pragma: no cover - older bindings without MjLogConfig
                old_cfg = None
        try:
            yield cap
        finally:
            if mj is not None:
                mj.set_mju_user_warning(old_cb)
                if old_cfg is not None:
                    old_cfg.set()
            for w in caught:
                cap.add(w.category.__name__, w.message)
            caught.clear()


_ROUTE_LOCK = threading.Lock()
_ROUTE: dict = {"depth": 0, "owned": False, "config": None, "messages": []}
"""The state of :func:`mujoco_warnings_routed`, shared by the threads that run simulations at once
(MuJoCo's warning handler and log configuration are global to the process)."""


@contextlib.contextmanager
def mujoco_warnings_routed() -> Iterator[None]:
    """Route MuJoCo's warnings away from ``MUJOCO_LOG.TXT`` and stderr while models are compiled and
    stepped from Python (:func:`quadfl.simulate`, a sweep, a comparison): each is re-issued on exit as a
    Python ``RuntimeWarning`` ``"MuJoCo: <text>"``, which the caller sees, filters or records as any
    other warning.

    Where a handler is already installed (the command's :func:`captured`, or a user's own) it is left
    as it is: those warnings are already routed. Nested and concurrent uses (threads of a sweep) share
    one installation, counted under a lock; the last to leave restores MuJoCo's handler and log
    configuration. The messages are re-issued by whichever use leaves next.
    """
    import mujoco

    with _ROUTE_LOCK:
        if _ROUTE["depth"] == 0:
            _ROUTE["owned"] = mujoco.get_mju_user_warning() is None
            if _ROUTE["owned"]:
                messages = _ROUTE["messages"]

                def collect(text: str) -> None:  # called by MuJoCo, from any thread: appending is atomic
                    messages.append(one_line(text))

                mujoco.set_mju_user_warning(collect)
                try:
                    _ROUTE["config"] = mujoco.MjLogConfig.get()
                    cfg = mujoco.MjLogConfig.get()
                    cfg.logto_file = False
                    cfg.logto_console = False
                    cfg.set()
                except Exception:  # pragma: no cover - older bindings without MjLogConfig
                    _ROUTE["config"] = None
        _ROUTE["depth"] += 1
    try:
        yield
    finally:
        with _ROUTE_LOCK:
            _ROUTE["depth"] -= 1
            pending = list(_ROUTE["messages"])
            _ROUTE["messages"].clear()
            if _ROUTE["depth"] == 0 and _ROUTE["owned"]:
                mujoco.set_mju_user_warning(None)
                if _ROUTE["config"] is not None:
                    _ROUTE["config"].set()
                _ROUTE["owned"], _ROUTE["config"] = False, None
        seen: set[str] = set()
        for text in pending:  # after the handler is restored: a warning filter that raises cannot leave it set
            if text not in seen:
                seen.add(text)
                warnings.warn(f"MuJoCo: {text}", RuntimeWarning, stacklevel=3)
