"""Load a user's controller class from a Python file: ``--controller path/to/file.py:ClassName``.

The class is instantiated as ``ClassName(params=params, gains=gains, **options)`` (keyword arguments,
so the order in the user's ``__init__`` does not matter) with the vehicle's
:class:`~quadfl.model.params.QuadParams`, the scenario's :class:`~quadfl.control.gains.Gains` (each only if the
constructor takes it) and the options of the scenario's ``[controller]`` table and of
``--controller-option KEY=VALUE`` (an option the constructor does not take is refused, naming the
nearest one it does); the instance must satisfy
:class:`~quadfl.control.api.Controller` (a ``name``, ``reset()`` and ``step(t, state, ref, dt)``
returning a :class:`~quadfl.control.api.Command`). Every problem is a one-line
:class:`ControllerError`.
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from quadfl.control.api import Controller
from quadfl.control.gains import Gains
from quadfl.errors import DivergenceError, QuadflError, SingularityError, did_you_mean
from quadfl.model.params import QuadParams
from quadfl.model.state import QuadState

__all__ = [
    "ControllerError",
    "load_controller_class",
    "instantiate",
    "constructor_arguments",
    "CheckedController",
    "check_controller",
    "SingleFromBatched",
    "is_batched",
    "batched_core",
]


class ControllerError(QuadflError):
    """A controller cannot be loaded or built, breaks the protocol, or raised while running."""


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def load_controller_class(spec: str, option: str = "--controller") -> type:
    """Import ``FILE.py:CLASS`` and return the class (not instantiated)."""
    path_text, sep, cls_name = spec.rpartition(":")
    if not sep or not path_text or not cls_name:
        raise ControllerError(f"{option}: expected FILE.py:CLASS, got {spec!r}")
    path = Path(path_text)
    if not path.is_file():
        raise ControllerError(f"{option}: no such file {path_text!r}")
    if path.suffix != ".py":
        raise ControllerError(f"{option}: {path_text!r} is not a Python file (.py)")
    resolved = path.resolve()
    mod_name = "quadfl_user_" + hashlib.sha1(str(resolved).encode()).hexdigest()[:12]
    module = sys.modules.get(mod_name)
    if module is None:
        try:
            mspec = importlib.util.spec_from_file_location(mod_name, resolved)
            if mspec is None or mspec.loader is None:  # not for a .py path; typed Optional
                raise ImportError(f"no module loader for {str(resolved)!r}")
            module = importlib.util.module_from_spec(mspec)
            sys.modules[mod_name] = module
            mspec.loader.exec_module(module)
        except Exception as exc:
            sys.modules.pop(mod_name, None)
            raise ControllerError(
                f"{option}: importing {path_text!r} failed: {type(exc).__name__}: {_one_line(exc)}"
            ) from None
    cls = getattr(module, cls_name, None)
    if cls is None:
        found = sorted(n for n, v in vars(module).items() if inspect.isclass(v) and v.__module__ == mod_name)
        hint = f" (classes defined there: {', '.join(found)})" if found else " (it defines no classes)"
        raise ControllerError(f"{option}: {path_text!r} has no class {cls_name!r}{hint}")
    if not inspect.isclass(cls):
        raise ControllerError(f"{option}: {cls_name!r} in {path_text!r} is not a class")
    return cls


def check_controller(obj, label: str) -> None:
    """Raise :class:`ControllerError` unless ``obj`` satisfies the Controller protocol."""
    problems = []
    if not isinstance(getattr(obj, "name", None), str):
        problems.append("a str attribute 'name'")
    if not callable(getattr(obj, "reset", None)):
        problems.append("a method reset()")
    step = getattr(obj, "step", None)
    if not callable(step):
        problems.append("a method step(t, state, ref, dt)")
    else:
        try:
            inspect.signature(step).bind(0.0, None, None, 0.0)
        except TypeError:
            problems.append("step(t, state, ref, dt) accepting those 4 arguments")
        except ValueError:  # no signature available (builtin): accept
            pass
    if problems:
        raise ControllerError(f"{label} does not satisfy the Controller protocol: it needs {', '.join(problems)}")
    assert isinstance(obj, Controller)


def _signature(cls: type) -> inspect.Signature | None:
    try:
        return inspect.signature(cls)
    except (TypeError, ValueError):  # no signature available (a builtin or C extension type)
        return None


def constructor_arguments(
    cls: type,
    params: QuadParams,
    gains: Gains,
    label: str,
    options: Mapping[str, Any] | None = None,
    *,
    gains_given: bool = True,
    sources: Mapping[str, str] | None = None,
) -> dict[str, Any]:
    """The keyword arguments ``cls`` is built with: ``params`` and ``gains`` where its constructor takes
    them, and ``options``, each checked against the constructor's signature.

    Parameters
    ----------
    cls : the controller class.
    params, gains : the vehicle's parameters and the scenario's gains.
    label : names the controller in messages.
    options : keyword arguments (``[controller] options``, ``--controller-option``).
    gains_given : whether the scenario gave gains; if not, a constructor that requires ``gains`` is refused
        (one that has a default for it gets none passed).
    sources : per option, the key or flag that gave it (``controller.options.k``, ``--controller-option k``),
        for the messages.

    Raises
    ------
    ControllerError
        An option the constructor does not take (with the nearest names it does take), or gains missing.
    """
    options = dict(options or {})
    sources = dict(sources or {})
    sig = _signature(cls)
    if sig is None:
        return {"params": params, "gains": gains, **options}
    accepted = {
        n: p
        for n, p in sig.parameters.items()
        if p.kind in (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    }
    var_kw = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in sig.parameters.values())
    kwargs: dict[str, Any] = {}
    if "params" in accepted or var_kw:
        kwargs["params"] = params
    if "gains" in accepted:
        if gains_given:
            kwargs["gains"] = gains
        elif accepted["gains"].default is inspect.Parameter.empty:
            raise ControllerError(
                f"gains: missing key in the scenario; {label}: {cls.__name__}() requires gains "
                '(give gains = "CG1", "CG2" or a [gains] table)'
            )
    elif var_kw and gains_given:
        kwargs["gains"] = gains
    choices = sorted(n for n in accepted if n not in ("params", "gains", "self"))
    for key, value in options.items():
        where = sources.get(key, f"option {key}")
        if key in ("params", "gains"):
            raise ControllerError(
                f"{where}: {key} is passed by quadfl itself (the vehicle's params, the scenario's gains)"
            )
        if key not in accepted and not var_kw:
            hint = did_you_mean(key, choices, "options") if choices else "it takes no options"
            raise ControllerError(f"{where}: {cls.__name__}() takes no option {key!r}; {hint}")
        kwargs[key] = value
    return kwargs


def instantiate(
    cls: type,
    params: QuadParams,
    gains: Gains,
    label: str,
    options: Mapping[str, Any] | None = None,
    *,
    gains_given: bool = True,
    sources: Mapping[str, str] | None = None,
) -> Controller:
    """``cls(params=params, gains=gains, **options)`` (see :func:`constructor_arguments`), checked
    against the protocol."""
    kwargs = constructor_arguments(cls, params, gains, label, options, gains_given=gains_given, sources=sources)
    shown = ", ".join(f"{k}=..." for k in kwargs)
    try:
        obj = cls(**kwargs)
    except QuadflError:
        raise
    except Exception as exc:
        raise ControllerError(
            f"{label}: {cls.__name__}({shown}) failed: {type(exc).__name__}: {_one_line(exc)}"
        ) from None
    check_controller(obj, label)
    return obj


def _field(out, name: str, shape: tuple[int, ...], label: str, t: float, allow_nan: bool = False) -> np.ndarray:
    """A Command field as a float array of ``shape`` (a scalar may be a 1-element array)."""
    try:
        a = np.asarray(getattr(out, name), dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise ControllerError(
            f"controller {label}: {name} must be numbers, got {_one_line(repr(getattr(out, name)))[:60]} "
            f"at t = {t:.4f} s"
        ) from None
    if a.shape != shape and not (shape == () and a.shape == (1,)):
        raise ControllerError(f"controller {label}: {name} must have shape {shape}, got {a.shape} at t = {t:.4f} s")
    return a


class CheckedController:
    """Wraps a controller: checks each command's shape and finiteness, turns an exception raised by
    the controller into a one-line :class:`ControllerError`, and optionally stops a run that lost
    track (|p - p_r| > ``max_position_error`` [m]) as diverged.

    SingularityError and DivergenceError raised by the controller pass through (they are run
    outcomes, recorded in the log's status).
    """

    def __init__(self, inner: Controller, label: str | None = None, max_position_error: float | None = None):
        # A batched controller (``batched = True``) is stepped here as a batch of one; the batch runner
        # takes it out again (:func:`batched_core`).
        self.inner = SingleFromBatched(inner) if is_batched(inner) else inner
        self.name = getattr(inner, "name", type(inner).__name__)
        self.label = label or self.name
        self.max_position_error = max_position_error
        self.gains = getattr(inner, "gains", None)
        self.params = getattr(inner, "params", None)

    def reset(self) -> None:
        try:
            self.inner.reset()
        except QuadflError:
            raise
        except Exception as exc:
            raise ControllerError(
                f"controller {self.label}: reset() raised {type(exc).__name__}: {_one_line(exc)}"
            ) from None

    def step(self, t, state, ref, dt):
        lim = self.max_position_error
        if lim is not None:
            e = np.asarray(state.position) - np.asarray(ref.position)[0]
            err = float(np.sqrt(e @ e))
            if not err <= lim:
                raise DivergenceError(f"lost track at t = {t:.4f} s: |p - p_r| = {err:.3g} m > {lim:g} m", t=t)
        try:
            out = self.inner.step(t, state, ref, dt)
        except (SingularityError, DivergenceError):
            raise
        except Exception as exc:
            raise ControllerError(
                f"controller {self.label} raised {type(exc).__name__} at t = {t:.4f} s: {_one_line(exc)}"
            ) from None
        forces = getattr(out, "rotor_forces", None)
        if forces is None or not hasattr(out, "thrust") or not hasattr(out, "torque"):
            raise ControllerError(
                f"controller {self.label}: step() must return a Command (rotor_forces, thrust, torque), got {type(out).__name__}"
            )
        if not (isinstance(forces, np.ndarray) and forces.dtype == np.float64 and forces.shape == (4,)):
            forces = _field(out, "rotor_forces", (4,), self.label, t)
        if not np.all(np.isfinite(forces)):
            raise DivergenceError(f"controller {self.label} commanded non-finite rotor forces at t = {t:.4f} s", t=t)
        # Every field is logged: a finite rotor_forces with thrust = nan or torque = inf would fill the
        # log with NaN while the run "completes". thrust_rate may be NaN ("not available"), not inf.
        thrust, torque, rate = out.thrust, out.torque, getattr(out, "thrust_rate", 0.0)
        if (
            isinstance(thrust, float)
            and isinstance(torque, np.ndarray)
            and torque.shape == (3,)
            and isinstance(rate, float)
            and math.isfinite(thrust)
            and math.isfinite(torque[0])
            and math.isfinite(torque[1])
            and math.isfinite(torque[2])
            and not math.isinf(rate)
        ):
            return out  # the common case, checked with scalar arithmetic (a few hundred ns)
        label = self.label
        for name, shape in (("thrust", ()), ("torque", (3,))):
            a = _field(out, name, shape, label, t)
            if not np.all(np.isfinite(a)):
                raise DivergenceError(
                    f"controller {label} returned non-finite {name} ({_one_line(a.tolist())}) at t = {t:.4f} s", t=t
                )
        if hasattr(out, "thrust_rate"):
            a = _field(out, "thrust_rate", (), label, t)
            if np.any(np.isinf(a)):
                raise DivergenceError(
                    f"controller {label} returned an infinite thrust_rate at t = {t:.4f} s (NaN means 'not available')",
                    t=t,
                )
        return out


# ---- batched controllers (control_api: ``batched = True``) --------------------------------------


def is_batched(controller) -> bool:
    """Whether ``controller`` declares ``batched = True`` (its step works on arrays with a leading N axis)."""
    return getattr(controller, "batched", False) is True


class _Rows(QuadState):
    """A (1, ...) view of one vehicle's state for a batched controller: every field, the sensor-side
    ones too (taken from the single state on first use), gains a leading axis of length 1."""

    def __getattr__(self, name: str):
        if name not in ("rotation", "quaternion", "body_rate"):
            raise AttributeError(name)
        value = np.asarray(getattr(self.__dict__["_one"], name))[None]
        object.__setattr__(self, name, value)
        return value


def _rows(state: QuadState) -> QuadState:
    view = _Rows(*(np.asarray(getattr(state, f))[None] for f in ("position", "velocity", "attitude", "attitude_rate")))
    object.__setattr__(view, "_one", state)
    return view


class SingleFromBatched:
    """A batched controller run on one vehicle (``quadfl run``, :func:`quadfl.sim.run.simulate.simulate`): every
    step is a batch of one (state fields (1, 3), rotation (1, 3, 3), ref (1, 5, 3) and (1, 3)), the
    command's row 0 is returned. With elementwise arithmetic each simulation of a batch then equals its
    single run bit for bit (numpy evaluates an element the same way whatever the array's length)."""

    def __init__(self, inner):
        self.inner = inner
        self.name = getattr(inner, "name", type(inner).__name__)
        self.gains = getattr(inner, "gains", None)
        self.params = getattr(inner, "params", None)

    def reset(self) -> None:
        self.inner.reset()

    def step(self, t, state, ref, dt):
        from quadfl.control.api import Command
        from quadfl.trajectory.reference import ReferenceSample

        out = self.inner.step(
            t, _rows(state), ReferenceSample(np.asarray(ref.position)[None], np.asarray(ref.yaw)[None]), dt
        )
        forces = getattr(out, "rotor_forces", None)
        if forces is None or not hasattr(out, "thrust") or not hasattr(out, "torque"):
            return out  # CheckedController names the problem
        if np.shape(forces) != (1, 4):
            raise ControllerError(
                f"controller {self.name}: a batched step() must return rotor_forces of shape (N, 4), "
                f"here (1, 4); got {np.shape(forces)} at t = {t:.4f} s"
            )

        def row(x, shape):
            a = np.asarray(x, float)
            return np.broadcast_to(a, (1, *shape))[0].copy() if a.ndim else a

        return Command(
            rotor_forces=np.asarray(forces, float)[0].copy(),
            thrust=row(out.thrust, ()),
            torque=row(out.torque, (3,)),
            thrust_rate=row(getattr(out, "thrust_rate", np.nan), ()),
        )


def batched_core(controller):
    """(the batched controller, lost-track limit [m] or None, label) if ``controller`` is a batched
    controller, possibly inside :class:`CheckedController` s (the outermost label and the tightest
    limit count), else None."""
    lost, label = None, None
    c = controller
    while isinstance(c, (CheckedController, SingleFromBatched)):
        if isinstance(c, CheckedController):
            label = label or c.label
            if c.max_position_error is not None:
                lost = c.max_position_error if lost is None else min(lost, c.max_position_error)
        c = c.inner
    if not is_batched(c):
        return None
    return c, lost, label or getattr(c, "name", type(c).__name__)
