"""Reference trajectories: four sympy expressions in ``t`` with exact derivatives.

Position derivatives up to the 4th order (needed by eq. 14) and yaw derivatives up to the 2nd
(needed by v_psi) are computed symbolically once and compiled to numpy functions. The expressions are
parsed by :mod:`quadfl.trajectory.expr`, a whitelisted language with bounds: text from a file is never run.
The compiled functions are kept across processes (:mod:`quadfl.trajectory.cache`): a reference seen
before is sampled without importing sympy, bit for bit as a fresh derivation samples it.
:func:`check_horizon` checks that the reference and every derivative the law uses are finite at
every time a run samples them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from quadfl.errors import ReferenceError_

__all__ = ["ReferenceSample", "Trajectory", "AXES", "POSITION_ORDER", "YAW_ORDER", "check_horizon"]

AXES = ("x", "y", "z", "yaw")
POSITION_ORDER = 4
YAW_ORDER = 2

HORIZON_CHUNK = 262_144
"""Times sampled at once by :func:`check_horizon` (bounds its memory on long horizons)."""
CACHE_POINTS = 100_001
"""Horizons up to this many samples keep the checked samples for the run (no second evaluation)."""

_OUTPUTS = {"position": 3 * (POSITION_ORDER + 1), "yaw": YAW_ORDER + 1}
"""Values each compiled part returns: x, y, z and their derivatives order-major; yaw and its derivatives."""


def _non_smooth() -> tuple:
    """Functions whose derivatives are not smooth (or are distributions); a reference that brings any of
    them in, directly or through differentiation, is rejected."""
    import sympy as sp

    return (
        sp.Abs,
        sp.sign,
        sp.Heaviside,
        sp.Piecewise,
        sp.DiracDelta,
        sp.floor,
        sp.ceiling,
        sp.frac,
        sp.Min,
        sp.Max,
        sp.Mod,
        sp.re,
        sp.im,
        sp.arg,
    )


@dataclass(frozen=True)
class ReferenceSample:
    """The reference at time(s) t.

    Attributes
    ----------
    position : np.ndarray
        (..., 5, 3): p_r, p_r', p_r'', p_r''', p_r'''' in the world frame [m, m/s, ...].
    yaw : np.ndarray
        (..., 3): psi_r, psi_r', psi_r'' [rad, rad/s, rad/s^2].
    """

    position: np.ndarray
    yaw: np.ndarray


def _text(axis: str, value: object) -> str:
    """The expression text of one axis: a string, or a finite number written as one."""
    if not isinstance(value, str | int | float) or isinstance(value, bool):
        shown = repr(value)
        shown = shown if len(shown) <= 60 else shown[:56] + "..."
        raise ReferenceError_(f"reference.{axis}: expected an expression string, got {type(value).__name__} {shown}")
    if isinstance(value, float) and not math.isfinite(value):
        raise ReferenceError_(f"reference.{axis}: must be finite, got {value!r}")
    return str(value)


def _check_smooth(axis: str, text: str, exprs: list) -> None:
    import sympy as sp

    non_smooth = _non_smooth()
    for order, e in enumerate(exprs):
        bad = sorted(
            {type(a).__name__ for a in e.atoms(*non_smooth)}
            | {f.func.__name__ for f in e.atoms(sp.Function) if isinstance(f, non_smooth)}
        )
        if bad:
            where = "itself" if order == 0 else f"its derivative of order {order}"
            raise ReferenceError_(
                f"reference.{axis}: {text!r} is not smooth ({', '.join(bad)} in {where}); "
                "the controller needs continuous derivatives"
            )
        if e.has(sp.zoo, sp.nan, sp.oo, -sp.oo):
            raise ReferenceError_(f"reference.{axis}: {text!r} has an infinite or undefined derivative")


def _derive(values: Mapping[str, object]) -> dict[str, list]:
    """{axis: [expr, expr', ...]}: each axis checked, parsed and differentiated (sympy), checked smooth,
    axis after axis (the first bad axis is the one named)."""
    from quadfl.trajectory import expr as _expr

    derivs: dict[str, list] = {}
    for axis, value in values.items():
        text = _text(axis, value)
        expr = _expr.parse(text, f"reference.{axis}")
        order = YAW_ORDER if axis == "yaw" else POSITION_ORDER
        # sympy.diff order by order, each bounded in size and time. No simplify(): it costs
        # seconds on long expressions and changes nothing numerically; common subexpressions are
        # shared when compiling (lambdify cse=True).
        chain = _expr.derivatives(expr, order, f"reference.{axis}")
        _check_smooth(axis, text, chain)
        derivs[axis] = chain
    return derivs


def _compile(exprs: list, where: str):
    """(the numpy function of ``exprs``, its source): ``sympy.lambdify`` with shared subexpressions."""
    import inspect

    import sympy as sp

    from quadfl.trajectory.expr import T

    try:
        fn = sp.lambdify(T, exprs, modules="numpy", cse=True)
    except Exception as exc:  # RecursionError, MemoryError, SyntaxError of a huge generated function...
        raise ReferenceError_(f"{where}: too complex to compile ({type(exc).__name__})") from None
    try:
        source = inspect.getsource(fn)
    except (OSError, TypeError):  # pragma: no cover - lambdify registers its source with linecache
        source = ""
    return fn, source


def _evaluator(fn, outputs: int):
    """``fn(t)`` as an array (..., outputs) of floats; NaN where Python's numbers overflow."""

    def evaluate(t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        try:
            with np.errstate(all="ignore"):
                values = fn(t)
            return np.stack([np.broadcast_to(np.asarray(v, dtype=float), t.shape) for v in values], axis=-1)
        except (OverflowError, ValueError, TypeError, ZeroDivisionError, FloatingPointError):
            # e.g. an exact integer beyond the float range: not finite, as check_horizon reports
            return np.full(t.shape + (outputs,), np.nan)

    return evaluate


@dataclass(frozen=True)
class Trajectory:
    """A reference trajectory p_r(t) = (x(t), y(t), z(t)), psi_r(t) from expression strings.

    Construct with :meth:`from_strings`. Calling :meth:`sample` with an array of times evaluates all
    derivatives at once, vectorised.
    """

    expressions: dict[str, str]
    _position: Callable[[np.ndarray], np.ndarray] = field(repr=False, compare=False)
    _yaw: Callable[[np.ndarray], np.ndarray] = field(repr=False, compare=False)
    _symbolic: dict[str, list] = field(repr=False, compare=False, default_factory=dict)
    _checked: dict = field(repr=False, compare=False, default_factory=dict)  # check_horizon's samples

    @classmethod
    def from_strings(cls, x: str, y: str, z: str, yaw: str, *, cache: bool = True) -> Trajectory:
        """The reference of four expressions in ``t`` (see :mod:`quadfl.trajectory.expr`).

        ``cache``: use and fill the cross-process cache of derived references
        (:mod:`quadfl.trajectory.cache`); False derives afresh with sympy and stores nothing.
        """
        values = dict(zip(AXES, (x, y, z, yaw)))
        try:
            texts = {axis: _text(axis, value) for axis, value in values.items()}
        except ReferenceError_:
            _derive(values)  # raises for the first bad axis, as a derivation axis by axis does
            raise
        if cache:
            from quadfl.trajectory import cache as _cache

            stored = _cache.load(texts, _OUTPUTS)
            if stored is not None:
                return cls(
                    expressions=texts,
                    _position=_evaluator(stored["position"], _OUTPUTS["position"]),
                    _yaw=_evaluator(stored["yaw"], _OUTPUTS["yaw"]),
                )
        derivs = _derive(texts)
        # position: order-major list [x, y, z, x', y', z', ...]
        pos_exprs = [derivs[a][k] for k in range(POSITION_ORDER + 1) for a in ("x", "y", "z")]
        pos_fn, pos_src = _compile(pos_exprs, "reference.x, y, z")
        yaw_fn, yaw_src = _compile(derivs["yaw"], "reference.yaw")
        if cache:
            _cache.store(texts, {"position": pos_src, "yaw": yaw_src}, _OUTPUTS)
        return cls(
            expressions=texts,
            _position=_evaluator(pos_fn, _OUTPUTS["position"]),
            _yaw=_evaluator(yaw_fn, _OUTPUTS["yaw"]),
            _symbolic=derivs,
        )

    @property
    def symbolic(self) -> dict[str, list]:
        """{axis: [expr, expr', ...]}, the sympy derivatives (derived on first use after a cache hit)."""
        if not self._symbolic:
            self._symbolic.update(_derive(dict(self.expressions)))
        return self._symbolic

    def sample(self, t: np.ndarray | float) -> ReferenceSample:
        """Evaluate the reference and its derivatives at time(s) t [s]."""
        t = np.asarray(t, dtype=float)
        for grid, sample in self._checked.values():  # the samples check_horizon took on a run's grid
            if grid.shape == t.shape and np.array_equal(grid, t):
                return ReferenceSample(position=sample.position.copy(), yaw=sample.yaw.copy())
        pos = self._position(t).reshape(t.shape + (POSITION_ORDER + 1, 3))
        return ReferenceSample(position=pos, yaw=self._yaw(t))

    def check_finite(self, t: np.ndarray) -> None:
        """Raise naming the axis and the first time at which a value or derivative is not finite."""
        s = self.sample(t)
        for i, axis in enumerate(("x", "y", "z")):
            bad = ~np.isfinite(s.position[..., i]).all(axis=-1)
            if bad.any():
                raise ReferenceError_(
                    f"reference.{axis}: {self.expressions[axis]!r} or a derivative is not finite at t = {t[bad][0]:g} s"
                )
        bad = ~np.isfinite(s.yaw).all(axis=-1)
        if bad.any():
            raise ReferenceError_(
                f"reference.yaw: {self.expressions['yaw']!r} or a derivative is not finite at t = {t[bad][0]:g} s"
            )


def _first_bad(s: ReferenceSample, t: np.ndarray) -> tuple[float, str] | None:
    """(first time, axis) at which a value or derivative in the sample ``s`` at ``t`` is not finite."""
    first = None
    columns = [(axis, s.position[..., i]) for i, axis in enumerate(("x", "y", "z"))] + [("yaw", s.yaw)]
    for axis, values in columns:
        bad = ~np.isfinite(values).all(axis=-1)
        if bad.any():
            tb = float(t[np.argmax(bad)])
            if first is None or tb < first[0]:
                first = (tb, axis)
    return first


def check_horizon(traj, dt: float, n: int) -> None:
    """Raise :class:`ReferenceError_` (naming the axis and the first bad time) unless the reference
    and every derivative the law uses are finite at every time a run of n steps of dt samples them:
    t_k = k dt (k = 0..n, as ``np.arange(n + 1) * dt``) and the RK4 half steps t_k + dt / 2.

    Long horizons are checked in chunks of :data:`HORIZON_CHUNK` times; for short ones (up to
    :data:`CACHE_POINTS` samples) a :class:`Trajectory` keeps the samples for the run, so it does
    not evaluate them again (the same call on the same times: the same numbers)."""
    keep = isinstance(traj, Trajectory) and n + 1 <= CACHE_POINTS
    if isinstance(traj, Trajectory):
        traj._checked.clear()
    worst, kept = None, {}
    for start in range(0, n + 1, HORIZON_CHUNK):
        if start == 0 and n + 1 <= HORIZON_CHUNK:
            grid = np.arange(n + 1) * dt  # exactly the runners' grids
            half = grid[:-1] + 0.5 * dt
        else:
            k = np.arange(start, min(n + 1, start + HORIZON_CHUNK))
            grid = k * dt
            half = k[k < n] * dt + 0.5 * dt
        for name, times in (("grid", grid), ("half", half)):
            if not len(times):
                continue
            sample = traj.sample(times)
            bad = _first_bad(sample, times)
            if bad is not None and (worst is None or bad[0] < worst[0]):
                worst = bad
            if keep:
                kept[name] = (times, sample)
        if worst is not None:
            break
    if worst is not None:
        t_bad, axis = worst
        exprs = getattr(traj, "expressions", None)
        text = exprs.get(axis) if isinstance(exprs, dict) else None
        what = f"{_show(text)} or a derivative" if isinstance(text, str) else "the reference or a derivative"
        raise ReferenceError_(
            f"reference.{axis}: {what} is not finite at t = {t_bad:.6g} s "
            f"(checked at every step and RK4 half step of dt = {dt:g} s)"
        )
    if keep:
        traj._checked.update(kept)


def _show(text: str, limit: int = 60) -> str:
    """``repr(text)``, cut to ``limit`` characters (as :mod:`quadfl.trajectory.expr` shows texts)."""
    r = repr(text)
    return r if len(r) <= limit else r[: limit - 4] + "..." + r[0]
