"""Reference trajectories: four sympy expressions in ``t`` with exact derivatives.

Position derivatives up to the 4th order (needed by eq. 14) and yaw derivatives up to the 2nd
(needed by v_psi) are computed symbolically once and compiled to numpy functions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import sympy as sp
from sympy.parsing.sympy_parser import (
    convert_xor,
    parse_expr,
    standard_transformations,
)

from .errors import ReferenceError_

__all__ = ["ReferenceSample", "Trajectory", "AXES", "POSITION_ORDER", "YAW_ORDER"]

AXES = ("x", "y", "z", "yaw")
POSITION_ORDER = 4
YAW_ORDER = 2

T = sp.Symbol("t", real=True)

# Functions whose derivatives are not smooth (or are distributions); a reference that brings any of
# them in, directly or through differentiation, is rejected.
_NON_SMOOTH = (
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

_TRANSFORMS = standard_transformations + (convert_xor,)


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


def _parse(axis: str, text: str) -> sp.Expr:
    if not isinstance(text, str | int | float) or isinstance(text, bool):
        raise ReferenceError_(f"reference.{axis}: expected an expression string, got {text!r}")
    try:
        expr = parse_expr(str(text), local_dict={"t": T, "pi": sp.pi, "e": sp.E}, transformations=_TRANSFORMS)
    except Exception as exc:  # sympy raises many types (SyntaxError, TokenError, TypeError...)
        raise ReferenceError_(f"reference.{axis}: cannot parse {text!r} ({type(exc).__name__})") from None
    if not isinstance(expr, sp.Expr):
        raise ReferenceError_(f"reference.{axis}: {text!r} is not a scalar expression")
    extra = expr.free_symbols - {T}
    if extra:
        names = ", ".join(sorted(str(s) for s in extra))
        raise ReferenceError_(f"reference.{axis}: unknown symbol(s) {names} in {text!r}; only t is allowed")
    return expr


def _check_smooth(axis: str, text: str, exprs: list[sp.Expr]) -> None:
    for order, e in enumerate(exprs):
        bad = sorted({type(a).__name__ for a in e.atoms(*_NON_SMOOTH)} | {f.func.__name__ for f in e.atoms(sp.Function) if isinstance(f, _NON_SMOOTH)})
        if bad:
            where = "itself" if order == 0 else f"its derivative of order {order}"
            raise ReferenceError_(
                f"reference.{axis}: {text!r} is not smooth ({', '.join(bad)} in {where}); "
                "the controller needs continuous derivatives"
            )
        if e.has(sp.zoo, sp.nan, sp.oo, -sp.oo):
            raise ReferenceError_(f"reference.{axis}: {text!r} has an infinite or undefined derivative")


def _compile(exprs: list[sp.Expr]):
    fn = sp.lambdify(T, exprs, modules="numpy", cse=True)

    def evaluate(t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        with np.errstate(all="ignore"):
            values = fn(t)
        return np.stack([np.broadcast_to(np.asarray(v, dtype=float), t.shape) for v in values], axis=-1)

    return evaluate


@dataclass(frozen=True)
class Trajectory:
    """A reference trajectory p_r(t) = (x(t), y(t), z(t)), psi_r(t) from expression strings.

    Construct with :meth:`from_strings`. Calling :meth:`sample` with an array of times evaluates all
    derivatives at once, vectorised.
    """

    expressions: dict[str, str]
    _position: object = field(repr=False, compare=False)
    _yaw: object = field(repr=False, compare=False)
    symbolic: dict[str, list] = field(repr=False, compare=False, default_factory=dict)

    @classmethod
    def from_strings(cls, x: str, y: str, z: str, yaw: str) -> "Trajectory":
        texts = {"x": x, "y": y, "z": z, "yaw": yaw}
        derivs: dict[str, list[sp.Expr]] = {}
        for axis, text in texts.items():
            expr = _parse(axis, text)
            order = YAW_ORDER if axis == "yaw" else POSITION_ORDER
            chain = [expr]
            for _ in range(order):
                # No simplify(): it costs seconds on long expressions and changes nothing numerically;
                # common subexpressions are shared when compiling (lambdify cse=True).
                chain.append(sp.diff(chain[-1], T))
            _check_smooth(axis, str(text), chain)
            derivs[axis] = chain
        # position: order-major list [x, y, z, x', y', z', ...]
        pos_exprs = [derivs[a][k] for k in range(POSITION_ORDER + 1) for a in ("x", "y", "z")]
        return cls(
            expressions={k: str(v) for k, v in texts.items()},
            _position=_compile(pos_exprs),
            _yaw=_compile(derivs["yaw"]),
            symbolic=derivs,
        )

    def sample(self, t: np.ndarray | float) -> ReferenceSample:
        """Evaluate the reference and its derivatives at time(s) t [s]."""
        t = np.asarray(t, dtype=float)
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
