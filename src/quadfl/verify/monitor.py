"""Quantitative robustness of a formula (Donzé & Maler 2010) on sampled traces, vectorised over
(N simulations x n samples).

Semantics, discrete time on the samples k = 0 .. n−1 of uniform step dt [s]; ρ(φ, k) in the units of
the predicate (m, rad, N, ...):

- ``a < b``, ``a <= b``: b − a; ``a > b``, ``a >= b``: a − b (per sample);
- ``not φ``: −ρ(φ); ``φ and ψ``: min; ``φ or ψ``: max; ``φ implies ψ``: max(−ρ(φ), ρ(ψ));
- ``always[a, b] φ`` at k: min of ρ(φ, m) over m in [k + A, k + B], A = ⌈a/dt⌉, B = ⌊b/dt⌋ (to
  1e−9 of a whole sample, so 10 s at 0.01 s is 1000 samples); ``end`` is B = n − 1;
- ``eventually[a, b] φ``: the max over the same window;
- ``φ until[a, b] ψ`` at k: max over m in [k + A, k + B] of min(ρ(ψ, m), min of ρ(φ, l) over
  l in [k, m − 1]) (φ need not hold at m itself);
- **the end of the trace**: a window is cut at the last sample, n − 1 (or a simulation's last
  recorded row, ``lengths``); an empty window gives +inf for ``always`` (nothing to violate) and −inf
  for ``eventually`` and ``until`` (nothing to satisfy). This is RTAMT's offline discrete-time
  semantics (``rtamt.StlDiscreteTimeOfflineSpecification``, 0.4), against which the tests check it.

The robustness of a requirement is ρ(φ, 0). ``always``/``eventually`` are sliding-window min/max,
O(n) per operator whatever the window (:func:`scipy.ndimage.minimum_filter1d`; a suffix
accumulate when the window reaches the end). ``until[a, b]`` is the linear-time decomposition of
Donzé, Ferrère & Maler (CAV 2013): ρ(φ U[a,b] ψ, k) = min(□[0, a) φ (k), ◇[0, b−a] ψ (k+A),
(φ U ψ)(k+A)), with the unbounded until by the backward recursion
W(k) = max(ρ(ψ, k), min(ρ(φ, k), W(k+1))), one pass over n vectorised over N. (The middle step,
until[0, D] = min(◇[0, D] ψ, φ U ψ), holds for robustness: ≤ as each side maximises over more m;
≥ since, when the unbounded until's best m lies beyond D, the best ψ within D has a φ-prefix no
shorter than it.) All operations are min, max, negation and the arithmetic of the predicates, so
the values are exactly those of a direct evaluation of the definitions.

**Undefined values.** A predicate whose value is not finite on a sample (a term divided by zero, as
``e_p / (t - t)``, or one that overflows) is NaN there, whatever the sign of the infinity. A NaN on
a recorded sample makes that simulation's robustness through any temporal operator NaN for the whole
trace (min/max elsewhere propagate it), and a NaN robustness is a violation (:func:`passes`), so the
verdict, this monitor and ``quadfl run`` of a counterexample all give the same NaN. Samples past
``lengths`` may be NaN (they are outside the trace). Constants are finite by construction
(:func:`quadfl.verify.stl.parse_formula` refuses ``1 / 0``), and :func:`check_windows` refuses a
window that holds no sample, so +inf arises only where a nested window runs past the trace's end; a
requirement whose robustness is +inf is not a pass either (nothing decided it).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import maximum_filter1d, minimum_filter1d

from quadfl.errors import ScenarioError
from quadfl.verify.stl import (
    Abs,
    Always,
    And,
    Compare,
    Const,
    Eventually,
    Formula,
    Implies,
    Interval,
    Neg,
    Not,
    Or,
    Signal,
    Term,
    Until,
    predicates_of,
    signals_of,
    to_text,
)

__all__ = [
    "window_samples",
    "check_windows",
    "passes",
    "violates",
    "robustness_trace",
    "robustness",
    "Witness",
    "explain",
]

_INF = math.inf
_TOL = 1e-9  # a bound within 1e-9 of a whole number of samples is that number (10 s / 0.01 s)


def window_samples(interval: Interval, dt: float, n: int) -> tuple[int, int]:
    """Sample offsets (A, B) of ``interval`` [s] at step ``dt`` [s] on a trace of ``n`` samples:
    A = ⌈lo/dt⌉, B = ⌊hi/dt⌋ (a bound within 1e−9 of a whole sample count is that count), ``end``
    (inf) is n − 1, and B is cut at n − 1 (which changes no window: windows end at the trace's end).
    A > B is an empty window."""

    def count(v: float, up: bool) -> int:
        if v == _INF:
            return max(n - 1, 0)
        x = min(v / dt, float(n))  # a bound past the trace's end is its end (1e308 s: no overflow)
        r = round(x)
        if abs(x - r) <= _TOL * max(1.0, abs(x)):
            return int(r)
        return int(math.ceil(x) if up else math.floor(x))

    lo, hi = count(interval.lo, True), count(interval.hi, False)
    return lo, min(hi, max(n - 1, 0))


def check_windows(formula: Formula, dt: float, name: str = "formula") -> None:
    """Refuse a temporal operator whose window holds no sample at step ``dt`` [s] (``always[1 ms, 2 ms]``
    at dt = 10 ms: A = ⌈lo/dt⌉ > B = ⌊hi/dt⌋ wherever it stands), which would judge nothing and give
    ±inf.

    Raises
    ------
    RequirementError
        One line naming the requirement, the operator, its window and the step.
    """
    from quadfl.verify.stl import RequirementError

    stack: list[Formula | Term] = [formula]
    while stack:
        node = stack.pop()
        if isinstance(node, Always | Eventually | Until):
            big = 2**53  # any trace: the window's offsets without the cut at the end
            a, b = window_samples(node.interval, dt, big)
            if node.interval.hi != _INF and a > b:
                word = {Always: "always", Eventually: "eventually", Until: "until"}[type(node)]
                bounds = node.interval.text or f"[{node.interval.lo:g}, {node.interval.hi:g}]"
                raise RequirementError(
                    f"requirement {name!r}: the window {word}{bounds} holds no sample at dt = {dt:g} s "
                    f"(one every {dt:g} s); widen it to hold at least one"
                )
        for attr in ("arg", "left", "right"):
            child = getattr(node, attr, None)
            if child is not None and not isinstance(node, Compare):
                stack.append(child)


def passes(value: float) -> bool:
    """Whether a requirement's robustness is a pass: finite and >= 0 (0 passes: ``abs(e_z) <= 5 cm``
    holds at 5 cm). A NaN (a term undefined on a sample), −inf (a failed simulation) and +inf (no sample
    decided it) are not passes."""
    return math.isfinite(value) and value >= 0.0


def violates(value: float) -> bool:
    """Whether a robustness is a violation: negative or NaN (+inf is not a pass, but no violation)."""
    return not value >= 0.0


def _shift(x: np.ndarray, a: int, fill: float) -> np.ndarray:
    """y[:, k] = x[:, k + a], ``fill`` where k + a is past the end."""
    n = x.shape[1]
    if a == 0:
        return x
    out = np.full_like(x, fill)
    if a < n:
        out[:, : n - a] = x[:, a:]
    return out


def _window(x: np.ndarray, a: int, b: int, is_min: bool) -> np.ndarray:
    """out[:, k] = min (max) of x[:, k+a .. k+b] cut at the end; +inf (−inf) where empty."""
    n = x.shape[1]
    neutral = _INF if is_min else -_INF
    if a > b or a > n - 1:
        return np.full_like(x, neutral)
    if b >= n - 1:  # the window runs to the end: a suffix accumulate
        op = np.minimum if is_min else np.maximum
        if x.shape[0] == 1:  # 1-D accumulates are faster
            forward = op.accumulate(x[0, ::-1])[None, ::-1]
        else:
            forward = op.accumulate(x[:, ::-1], axis=1)[:, ::-1]
    else:
        w = b - a + 1
        padded = np.concatenate([x, np.full((x.shape[0], w), neutral)], axis=1)
        filt = minimum_filter1d if is_min else maximum_filter1d
        forward = filt(padded, w, axis=1, mode="constant", cval=neutral)[:, w // 2 : w // 2 + n]
    return _shift(forward, a, neutral)


def _until_unbounded(phi: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """W[:, k] = max over m >= k of min(psi[m], min phi[k .. m-1]): the backward recursion."""
    n_sim, n = phi.shape
    if n_sim == 1:  # one trace: Python floats are faster than numpy per sample
        p, q = phi[0].tolist(), psi[0].tolist()
        w = [0.0] * n
        nxt = -_INF
        for k in range(n - 1, -1, -1):
            v = p[k] if p[k] < nxt else nxt
            nxt = q[k] if q[k] > v else v
            w[k] = nxt
        return np.array([w])
    phi_t, psi_t = np.ascontiguousarray(phi.T), np.ascontiguousarray(psi.T)  # (n, N): rows contiguous
    out = np.empty_like(phi_t)
    prev, tmp = np.full(n_sim, -_INF), np.empty(n_sim)
    for k in range(n - 1, -1, -1):
        np.minimum(phi_t[k], prev, out=tmp)
        np.maximum(psi_t[k], tmp, out=out[k])
        prev = out[k]
    return np.ascontiguousarray(out.T)


def _until(phi: np.ndarray, psi: np.ndarray, a: int, b: int) -> np.ndarray:
    """ρ(φ until[A, B] ψ) on samples (Donzé, Ferrère & Maler 2013, discrete time)."""
    n = phi.shape[1]
    if a > b or a > n - 1:
        return np.full_like(phi, -_INF)
    # V(j) = min(max psi[j .. j + B - A], W(j)): until over [0, B - A] (the module docstring's identity)
    v = np.minimum(_window(psi, 0, b - a, False), _until_unbounded(phi, psi))
    out = _shift(v, a, -_INF)
    if a > 0:
        out = np.minimum(out, _window(phi, 0, a - 1, True))
    return out


def _term(x: Term, sig: Mapping[str, np.ndarray], shape: tuple[int, int]) -> np.ndarray | float:
    if isinstance(x, Const):
        return x.value
    if isinstance(x, Signal):
        if x.name not in sig:
            raise ScenarioError(f"signal {x.name!r} was not computed (have: {', '.join(sorted(sig)) or 'none'})")
        return sig[x.name]
    if isinstance(x, Neg):
        return -_term(x.arg, sig, shape)
    if isinstance(x, Abs):
        return np.abs(_term(x.arg, sig, shape))
    left, right = _term(x.left, sig, shape), _term(x.right, sig, shape)
    if x.op == "+":
        return left + right
    if x.op == "-":
        return left - right
    if x.op == "*":
        return left * right
    return np.divide(left, right)


def _mask(x: np.ndarray, valid: np.ndarray | None, fill: float) -> np.ndarray:
    return x if valid is None else np.where(valid, x, fill)


class _Eval:
    """One evaluation: the signals as (N, n), the step, the valid samples; ``keep`` stores every
    node's robustness (for :func:`explain`)."""

    def __init__(self, sig: Mapping[str, np.ndarray], dt: float, valid: np.ndarray | None, keep: bool):
        self.sig = sig
        self.dt = dt
        self.valid = valid
        first = next(iter(sig.values()), np.zeros((1, 1)))  # _prepare made them all one shape
        self.shape: tuple[int, int] = (int(first.shape[0]), int(first.shape[1]))
        self.keep: dict[int, np.ndarray] | None = {} if keep else None

    def samples(self, interval: Interval) -> tuple[int, int]:
        return window_samples(interval, self.dt, self.shape[1])

    def rho(self, f: Formula) -> np.ndarray:
        out = self._rho(f)
        if self.keep is not None:
            self.keep[id(f)] = out
        return out

    def _rho(self, f: Formula) -> np.ndarray:
        if isinstance(f, Compare):
            left, right = _term(f.left, self.sig, self.shape), _term(f.right, self.sig, self.shape)
            diff = np.asarray((right - left) if f.op in ("<", "<=") else (left - right), dtype=float)
            finite = np.isfinite(diff)
            if not finite.all():  # a term not finite here (x / 0, an overflow): undefined, NaN
                diff = np.where(finite, diff, np.nan)
            return diff if diff.shape == self.shape else np.broadcast_to(diff, self.shape).copy()
        if isinstance(f, Not):
            return -self.rho(f.arg)
        if isinstance(f, And):
            return np.minimum(self.rho(f.left), self.rho(f.right))
        if isinstance(f, Or):
            return np.maximum(self.rho(f.left), self.rho(f.right))
        if isinstance(f, Implies):
            return np.maximum(-self.rho(f.left), self.rho(f.right))
        if isinstance(f, Always | Eventually):
            is_min = isinstance(f, Always)
            a, b = self.samples(f.interval)
            child = _mask(self.rho(f.arg), self.valid, _INF if is_min else -_INF)
            return _nan_rows(_window(child, a, b, is_min), child)
        assert isinstance(f, Until)
        a, b = self.samples(f.interval)
        phi = _mask(self.rho(f.left), self.valid, _INF)
        psi = _mask(self.rho(f.right), self.valid, -_INF)
        return _nan_rows(_nan_rows(_until(phi, psi, a, b), phi), psi)


def _nan_rows(out: np.ndarray, operand: np.ndarray) -> np.ndarray:
    """``out`` with the rows NaN where ``operand`` has a NaN (the filters would skip it silently)."""
    bad = np.isnan(operand).any(axis=1)
    if bad.any():
        out[bad] = np.nan
    return out


def _prepare(
    signals: Mapping[str, np.ndarray], lengths: np.ndarray | None
) -> tuple[dict[str, np.ndarray], np.ndarray | None]:
    """The signals as (N, n) float arrays, all of one shape, and the valid-sample mask of ``lengths``."""
    sig: dict[str, np.ndarray] = {}
    shape: tuple[int, ...] | None = None
    for name, value in signals.items():
        arr = np.asarray(value, dtype=float)
        arr = arr[None, :] if arr.ndim == 1 else arr
        if arr.ndim != 2 or (shape is not None and arr.shape != shape):
            raise ValueError(f"signal {name!r} has shape {arr.shape}, expected (N, n) like the others {shape}")
        shape = arr.shape
        sig[name] = arr
    if shape is None:  # no signals: a formula of constants on one sample
        shape = (1, 1)
    valid = None
    if lengths is not None:
        lengths = np.asarray(lengths).reshape(-1)
        valid = np.arange(shape[1])[None, :] < lengths[:, None]
    return sig, valid


def robustness_trace(
    formula: Formula, signals: Mapping[str, np.ndarray], dt: float, lengths: np.ndarray | None = None
) -> np.ndarray:
    """ρ(formula, k) at every sample k, shape (N, n).

    Parameters
    ----------
    formula : a parsed formula (:func:`quadfl.verify.stl.parse_formula`).
    signals : name -> (N, n) (or (n,)) float arrays in SI units (:mod:`quadfl.verify.signals`); the
        formula's signals must be there, all of one shape.
    dt : the uniform sample step [s].
    lengths : (N,) samples recorded per simulation (a batch member that stopped early); samples past
        a simulation's length lie past its trace's end. Default: all n.

    Returns
    -------
    np.ndarray
        (N, n) robustness in the units of the formula's predicates; entries past a simulation's length
        are meaningless.
    """
    sig, valid = _prepare(signals, lengths)
    with np.errstate(all="ignore"):
        return _Eval(sig, dt, valid, keep=False).rho(formula)


def robustness(
    formula: Formula, signals: Mapping[str, np.ndarray], dt: float, lengths: np.ndarray | None = None
) -> np.ndarray:
    """ρ(formula, 0) per simulation, shape (N,): the robustness of the requirement (> 0 satisfied,
    < 0 violated, by that margin in the predicates' units). Arguments as :func:`robustness_trace`."""
    return robustness_trace(formula, signals, dt, lengths)[:, 0].copy()


@dataclass(frozen=True)
class Witness:
    """Where a simulation's robustness is attained: the sample and the predicate that set it.

    Attributes
    ----------
    value : ρ(formula, 0) [the predicates' units].
    index : the sample k at which the deciding predicate is evaluated (-1 when no predicate decides:
        an empty window).
    time : index · dt [s] from the trace's start (NaN when index is -1).
    predicate : the deciding comparison (None when no predicate decides).
    predicate_value : its robustness at ``index`` (± value, by the negations above it).
    signals : the signals the predicate reads.
    text : the predicate written out (constants in SI units).
    """

    value: float
    index: int
    time: float
    predicate: Compare | None
    predicate_value: float
    signals: tuple[str, ...]
    text: str


def explain(
    formula: Formula,
    signals: Mapping[str, np.ndarray],
    dt: float,
    sim: int = 0,
    lengths: np.ndarray | None = None,
) -> Witness:
    """The :class:`Witness` of simulation ``sim``: which predicate, at which sample, decides ρ(formula, 0).

    Follows the value down the tree: min nodes (and, always, the φ part of until) to the child and
    sample that attain the min, max nodes (or, eventually, until's choice of m) to the max, ties to
    the left and earliest. Arguments as :func:`robustness_trace`.
    """
    sig, valid = _prepare(signals, lengths)
    one = {k: v[sim : sim + 1] for k, v in sig.items()}
    ev = _Eval(one, dt, None if valid is None else valid[sim : sim + 1], keep=True)
    with np.errstate(all="ignore"):
        root = ev.rho(formula)
    assert ev.keep is not None
    rho = {key: arr[0] for key, arr in ev.keep.items()}
    n = ev.shape[1]
    last = n - 1 if valid is None else int(valid[sim].sum()) - 1

    if np.isnan(root[0, 0]):  # undefined: the first predicate and sample where a term is not finite
        for pred in predicates_of(formula):
            bad = np.flatnonzero(np.isnan(rho[id(pred)][: last + 1]))
            if bad.size:
                k = int(bad[0])
                return Witness(math.nan, k, k * dt, pred, math.nan, tuple(signals_of(pred)), to_text(pred))
    node: Formula = formula
    k = 0
    while not isinstance(node, Compare):
        if isinstance(node, Not):
            node = node.arg
        elif isinstance(node, And | Or):
            left, right = rho[id(node.left)][k], rho[id(node.right)][k]
            take_left = left <= right if isinstance(node, And) else left >= right
            node = node.left if take_left else node.right
        elif isinstance(node, Implies):
            node = node.left if -rho[id(node.left)][k] >= rho[id(node.right)][k] else node.right
        elif isinstance(node, Always | Eventually):
            a, b = ev.samples(node.interval)
            lo, hi = k + a, min(k + b, last)
            if lo > hi:
                return _no_witness(root[0, 0])
            seg = rho[id(node.arg)][lo : hi + 1]
            k = lo + int(np.argmin(seg) if isinstance(node, Always) else np.argmax(seg))
            node = node.arg
        else:
            assert isinstance(node, Until)
            a, b = ev.samples(node.interval)
            lo, hi = k + a, min(k + b, last)
            if lo > hi:
                return _no_witness(root[0, 0])
            phi, psi = rho[id(node.left)], rho[id(node.right)]
            prefix = np.concatenate([[_INF], np.minimum.accumulate(phi[k:hi])])  # min phi[k .. m-1], m = k..hi
            cand = np.minimum(psi[lo : hi + 1], prefix[lo - k : hi - k + 1])
            m = lo + int(np.argmax(cand))
            if psi[m] <= prefix[m - k]:
                node, k = node.right, m
            else:
                node, k = node.left, k + int(np.argmin(phi[k:m]))
    value = float(rho[id(node)][k])
    return Witness(
        value=float(root[0, 0]),
        index=k,
        time=k * dt,
        predicate=node,
        predicate_value=value,
        signals=tuple(signals_of(node)),
        text=to_text(node),
    )


def _no_witness(value: float) -> Witness:
    return Witness(float(value), -1, float("nan"), None, float("nan"), (), "")
